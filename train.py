"""Train one stage:  python train.py model=sdf|deformation|diffusion dataset=... task=... hardware=...

Run folders go to outputs/<run_name>/<time>/ (checkpoints/, tensorboard/, config.yaml); multiruns (-m, or
hparams_search=...) to outputs/multirun/<run_name>/<time>/<job>/. Resume with ckpt_path=last, ckpt_path=<run
folder> or ckpt_path=<file.ckpt>. Returns the configured metric (optimized_metric), which Hydra sweepers minimise.
"""

import logging
import sys
from typing import Optional

import hydra
from omegaconf import DictConfig

import fourd.config  # noqa: F401  (registers the config schemas)
from fourd.checkpoints import CheckpointError
from fourd.config import ConfigError
from fourd.data.split import DatasetError
from fourd.pipeline.training import ddp_child_argv, isolated_ddp_launch, remember_job_for_ddp_children, train
from fourd.systems.base import NonFiniteLossError


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> Optional[float]:
    remember_job_for_ddp_children()
    try:
        with isolated_ddp_launch():
            result = train(cfg)
    except (NonFiniteLossError, CheckpointError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)  # one line that names the file or key; no traceback
        sys.exit(1)
    except (ConfigError, DatasetError) as exc:
        print(f"configuration error: {exc}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("train").info("done: %s", result)
    return result["optimized_metric"]


if __name__ == "__main__":
    child = ddp_child_argv(sys.argv)  # a DDP rank > 0 that Lightning started: run its parent's job, not the sweep
    if child is not None:
        sys.argv = child
    main()
