"""The SDF's staged bypass as a schedule: `BypassSchedule` sets `SDFModule.bypass_share` before every training step.

At the start of training ``share`` of each item's SDF points is read by the SDF MLP on the tri-plane encoder's
planes directly, skipping the 1-D bottleneck; the share falls linearly to 0 over ``epochs`` epochs (by the step's
fraction of an epoch), and from then on every point goes through the bottleneck, so training ends in the paper's
network. Meanwhile the plane auto-encoder learns to reproduce the encoder's planes (``model.plane_weight``).
"""

from __future__ import annotations

import math

import lightning as L

__all__ = ["BypassSchedule"]


class BypassSchedule(L.Callback):
    """Args:
        share: the bypassed share of SDF points at the first step, in [0, 1).
        epochs: the epochs over which it falls to 0 (>= 1).
    """

    def __init__(self, share: float, epochs: int):
        if not 0 <= share < 1:
            raise ValueError(f"callbacks.sdf_bypass.share must be in [0, 1), got {share}")
        if epochs < 1:
            raise ValueError(f"callbacks.sdf_bypass.epochs must be >= 1, got {epochs}")
        self.share, self.epochs = float(share), int(epochs)

    def share_at(self, epoch: float) -> float:
        """The bypassed share after ``epoch`` epochs of training (a fraction of an epoch counts)."""
        return self.share * max(0.0, 1.0 - epoch / self.epochs)

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if not hasattr(pl_module, "bypass_share"):
            raise TypeError(f"callbacks.sdf_bypass schedules an SDFModule's bypass; the model is a "
                            f"{type(pl_module).__name__}")
        batches = trainer.num_training_batches
        per_epoch = 1 if batches == float("inf") else max(math.ceil(batches / trainer.accumulate_grad_batches), 1)
        pl_module.bypass_share = self.share_at(trainer.global_step / per_epoch)
