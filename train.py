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
from fourd.config import ConfigError
from fourd.data.split import DatasetError
from fourd.pipeline.training import train
from fourd.systems.base import NonFiniteLossError


@hydra.main(config_path="conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> None:
    try:
        result = train(cfg)
    except (NonFiniteLossError, CheckpointError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)  # one line that names the file or key; no traceback
        sys.exit(1)
    except (ConfigError, DatasetError) as exc:
        print(f"configuration error: {exc}", file=sys.stderr)
        sys.exit(2)
    logging.getLogger("train").info("done: %s", result)


if __name__ == "__main__":
    main()
