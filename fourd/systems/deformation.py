"""`DeformationModule`: trains the neural deformation representation (skinning predictor, motion encoder,
transformation decoder; correspondence loss, Eq. 4)."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import torch

from fourd.nn.deformation import DeformationNet, correspondence_loss
from fourd.ops.lbs import part_rigid_residual
from fourd.systems.base import BaseModule


def part_usage_kl(weights: torch.Tensor) -> torch.Tensor:
    """``log K - H(u)`` averaged over the batch, u (B, K) the mean skinning weight of each part over a shape's
    vertices: 0 when every part carries the same share, log K when one part carries everything.
    weights: (B, N, K) float -> scalar."""
    if weights.ndim != 3:
        raise ValueError(f"weights must have shape (B, N, K), got {tuple(weights.shape)}")
    u = weights.mean(1).clamp_min(1e-12)  # (B, K)
    return (u * (u * weights.shape[-1]).log()).sum(-1).mean()


class DeformationModule(BaseModule):
    """Args:
        net: the `DeformationNet`.
        optimizer, scheduler: partials (see `BaseModule`).
        norm_order: order l of the norm in the correspondence loss (Eq. 4): 2 (Euclidean) or 1.
        usage_weight: weight of the part-usage term ``log K - H(u)``, u the shape's mean skinning weight per part
            (the KL divergence of u from uniform use): it pulls weight towards parts no vertex uses (0: off, the
            paper's plain Eq. 4).
        part_rigid_weight: weight of `fourd.ops.lbs.part_rigid_residual`, the RMS error of moving every vertex by
            each part's own transform, unblended, weighted by its skinning weights: every part's transform then
            learns from its own vertices, not only through the blend (0: off, the paper's plain Eq. 4).
        input_key: batch key the motion encoder reads: "vertices", or "input_points" (completion: the motion comes
            from the noisy point tracks; skinning weights and centres still come from the clean frame-0 vertices,
            as at inference they come from the frame-0 mesh).
    """

    monitor = "val/correspondence"

    def __init__(self, net: DeformationNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 norm_order: float = 2, usage_weight: float = 0.0, part_rigid_weight: float = 0.0,
                 input_key: str = "vertices"):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.norm_order = norm_order
        if usage_weight < 0:
            raise ValueError(f"model.usage_weight must be >= 0, got {usage_weight}")
        self.usage_weight = float(usage_weight)
        if part_rigid_weight < 0:
            raise ValueError(f"model.part_rigid_weight must be >= 0, got {part_rigid_weight}")
        self.part_rigid_weight = float(part_rigid_weight)
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key

    def forward_batch(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """The deformation net on a batch, the motion encoded from ``batch[input_key]`` (the rig always comes from
        the clean frame-0 vertices, as at inference it comes from the frame-0 mesh)."""
        motion_points = None if self.input_key == "vertices" else batch[self.input_key]
        return self.net(batch["vertices"], batch["times"], motion_points=motion_points)

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        out = self.forward_batch(batch)
        loss = correspondence_loss(out["vertices"], batch["vertices"], order=self.norm_order)
        with torch.no_grad():  # mean L2 distance of the predicted vertex tracks, whatever the loss's norm
            err = (out["vertices"] - batch["vertices"]).norm(dim=-1).mean()
        parts = {"correspondence": err}
        if self.usage_weight > 0:
            parts["usage_kl"] = part_usage_kl(out["weights"])
            loss = loss + self.usage_weight * parts["usage_kl"]
        if self.part_rigid_weight > 0:
            v = batch["vertices"]
            parts["part_rigid"] = part_rigid_residual(v[:, 0], out["weights"], out["centers"], out["transforms"],
                                                      v).mean()
            loss = loss + self.part_rigid_weight * parts["part_rigid"]
        parts["loss"] = loss
        return parts, out

    def training_step(self, batch, batch_idx):
        parts, _ = self.losses(batch)
        self.check_finite(parts["loss"], parts)
        bs = batch["vertices"].shape[0]
        for k, v in parts.items():
            self.log(f"train/{k}", v, prog_bar=k == "loss", on_step=True, on_epoch=True, batch_size=bs, sync_dist=True)
        return parts["loss"]

    def validation_step(self, batch, batch_idx):
        parts, _ = self.losses(batch)
        bs = batch["vertices"].shape[0]
        for k, v in parts.items():
            self.log(f"val/{k}", v, prog_bar=k == "correspondence", on_epoch=True, batch_size=bs, sync_dist=True)
