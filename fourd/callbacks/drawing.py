"""What the validation callbacks share: the trainer's TensorBoard writer, when a pass draws, the validation dataset,
and logging a picture or a mesh."""

from __future__ import annotations

from typing import Optional

import lightning as L
import numpy as np
import torch

__all__ = ["tensorboard", "drawing_epoch", "val_dataset", "log_image", "log_mesh", "FirstValidationBatch"]


def tensorboard(trainer: L.Trainer):
    """The TensorBoard SummaryWriter of the trainer's loggers, or None."""
    from lightning.pytorch.loggers import TensorBoardLogger

    for logger in trainer.loggers:
        if isinstance(logger, TensorBoardLogger):
            return logger.experiment
    return None


def drawing_epoch(trainer: L.Trainer, every: int) -> bool:
    """Whether this validation pass draws (every ``every`` epochs; never in sanity checking; always in fast_dev_run)."""
    return every > 0 and not trainer.sanity_checking and (trainer.current_epoch % every == 0 or bool(trainer.fast_dev_run))


def val_dataset(trainer: L.Trainer, split: str = "val"):
    """The split's dataset when the trainer runs a `FourDDataModule`, else None."""
    dm = getattr(trainer, "datamodule", None)
    return dm.dataset(split) if dm is not None and hasattr(dm, "dataset") else None


def log_image(trainer: L.Trainer, tag: str, image: np.ndarray) -> None:
    tb = tensorboard(trainer)
    if tb is not None:
        tb.add_image(tag, image, trainer.global_step, dataformats="HWC")


def log_mesh(trainer: L.Trainer, tag: str, vertices: np.ndarray, faces: np.ndarray,
             colors: Optional[np.ndarray] = None) -> None:
    tb = tensorboard(trainer)
    if tb is not None and len(faces):
        kw = {}
        if colors is not None:
            kw["colors"] = torch.as_tensor((np.asarray(colors) * 255).astype(np.uint8))[None]
        tb.add_mesh(tag, vertices=torch.as_tensor(vertices)[None], faces=torch.as_tensor(faces.astype(np.int32))[None],
                    global_step=trainer.global_step, **kw)


class FirstValidationBatch(L.Callback):
    """Calls ``draw(trainer, module, batch)`` on the first validation batch of a drawing epoch, with TensorBoard."""

    def __init__(self, every_n_epochs: int):
        if every_n_epochs < 0:
            raise ValueError(f"every_n_epochs must be >= 0, got {every_n_epochs}")
        self.every_n_epochs = int(every_n_epochs)

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if batch_idx == 0 and drawing_epoch(trainer, self.every_n_epochs) and tensorboard(trainer) is not None:
            with torch.no_grad():
                self.draw(trainer, pl_module, batch)

    def draw(self, trainer, module, batch) -> None:
        raise NotImplementedError
