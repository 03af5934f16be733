"""Evaluate, generate, retarget, encode:  python evaluate.py command=<name> command.<option>=...

Commands live in conf/command/<name>.yaml and fourd/pipeline/commands/<name>.py (a ``run(cfg, run_dir)``);
each writes its results into the run folder <paths.output_dir>/<run_name>/<time>/ (<time>_1, _2, ... when another run
started in the same second), wherever the command is run from. An error of the input is one line on stderr (exit 2: a setting, 1: a file or folder;
fourd.pipeline.cli); HYDRA_FULL_ERROR=1 shows its traceback.
"""

import logging

import hydra
from omegaconf import DictConfig

import fourd.config  # noqa: F401  (registers the config schemas and the run-folder resolver)
from fourd.pipeline.cli import run_entry
from fourd.pipeline.commands import run_command


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    result = run_entry(run_command, cfg)
    logging.getLogger("evaluate").info("done: %s", result)


if __name__ == "__main__":
    fourd.config.load_project_env()  # <project>/.env, before the config is composed
    main()
