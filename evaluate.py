"""Evaluate, generate, retarget, encode:  python evaluate.py command=<name> command.<option>=...

Commands live in conf/command/<name>.yaml and fourd/pipeline/commands/<name>.py (a ``run(cfg, run_dir)``);
each writes its results into the run folder outputs/<run_name>/<time>/.
"""

import logging
import sys

import hydra
from omegaconf import DictConfig

import fourd.config  # noqa: F401  (registers the config schemas)
from fourd.checkpoints import CheckpointError
from fourd.config import ConfigError
from fourd.data.split import DatasetError
from fourd.pipeline.commands import run_command


@hydra.main(config_path="conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        result = run_command(cfg)
    except (CheckpointError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)  # one line that names the file or key; no traceback
        sys.exit(1)
    except (ConfigError, DatasetError) as exc:
        print(f"configuration error: {exc}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("evaluate").info("done: %s", result)


if __name__ == "__main__":
    main()
