"""Train one stage:  python train.py model=sdf|deformation|diffusion dataset=... task=... hardware=...

Run folders go to outputs/<run_name>/<time>/ (checkpoints/, tensorboard/, config.yaml).
Resume with ckpt_path=last, ckpt_path=<run folder> or ckpt_path=<file.ckpt>.
"""

import logging
import sys

import hydra
from omegaconf import DictConfig

import fourd.config  # noqa: F401  (registers the config schemas)
from fourd.checkpoints import CheckpointError
from fourd.pipeline.training import train
from fourd.systems.base import NonFiniteLossError


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        result = train(cfg)
    except (NonFiniteLossError, CheckpointError, FileNotFoundError) as exc:
        logging.getLogger("train").error("%s", exc)  # one line that names the file; no traceback
        sys.exit(1)
    logging.getLogger("train").info("done: %s", result)


if __name__ == "__main__":
    main()
