"""Train one stage:  python train.py model=sdf|deformation|diffusion dataset=... task=... hardware=...

Run folders go to <paths.output_dir>/<run_name>/<time>/ (checkpoints/, tensorboard/, config.yaml; <time>_1, _2, ...
when another run started in the same second), wherever the command is run from; multiruns (-m, or
hparams_search=...) to <paths.output_dir>/multirun/<run_name>/<time>/<job>/. Resume with ckpt_path=last,
ckpt_path=<run folder> or ckpt_path=<file.ckpt>: a run folder's checkpoint resumes in that folder. Returns the
configured metric (optimized_metric), which Hydra sweepers minimise. An error of the input is one line on stderr
(exit 2: a setting, 1: a file or folder; fourd.pipeline.cli); HYDRA_FULL_ERROR=1 shows its traceback.
"""

import logging
import sys
from typing import Optional

import hydra
from omegaconf import DictConfig

import fourd.config  # noqa: F401  (registers the config schemas and the run-folder resolver)
from fourd.pipeline.cli import run_entry
from fourd.pipeline.training import (ddp_child_argv, done_line, isolated_ddp_launch, remember_job_for_ddp_children,
                                     train)


def _train(cfg: DictConfig) -> dict:
    with isolated_ddp_launch():
        return train(cfg)


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> Optional[float]:
    remember_job_for_ddp_children()
    result = run_entry(_train, cfg)
    logging.getLogger("train").info("done: %s", done_line(result))
    return result["optimized_metric"]


if __name__ == "__main__":
    fourd.config.load_project_env()  # <project>/.env, before the config is composed
    child = ddp_child_argv(sys.argv)  # a DDP rank > 0 that Lightning started: run its parent's job, not the sweep
    if child is not None:
        sys.argv = child
    main()
