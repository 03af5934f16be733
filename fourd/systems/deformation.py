"""`DeformationModule`: trains the neural deformation representation (skinning predictor, motion encoder,
transformation decoder; correspondence loss, Eq. 4)."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import torch

from fourd.nn.deformation import DeformationNet, correspondence_distances
from fourd.ops.augment import apply_linear, check_mirror_yaw, random_mirror_yaw
from fourd.ops.lbs import part_rigid_residual
from fourd.ops.parts import part_rigid_motion
from fourd.systems.base import BaseModule


def part_usage_kl(weights: torch.Tensor) -> torch.Tensor:
    """``log K - H(u)`` averaged over the batch, u (B, K) the mean skinning weight of each part over a shape's
    vertices: 0 when every part carries the same share, log K when one part carries everything.
    weights: (B, N, K) float -> scalar."""
    if weights.ndim != 3:
        raise ValueError(f"weights must have shape (B, N, K), got {tuple(weights.shape)}")
    u = weights.mean(1).clamp_min(1e-12)  # (B, K)
    return (u * (u * weights.shape[-1]).log()).sum(-1).mean()


def articulation_scale(vertices: torch.Tensor) -> torch.Tensor:
    """How much of each sequence's motion no single rigid motion explains: the mean distance of the vertex tracks
    from the whole body moved by its best rigid motion per frame (a one-part weighted Kabsch). A walk's root
    travel and a turn cost nothing here; a waving arm does. No gradient.
    vertices: (B, T, N, 3) float -> (B,) float."""
    if vertices.ndim != 4 or vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (B, T, N, 3), got {tuple(vertices.shape)}")
    with torch.no_grad():
        v = vertices.float()
        b, t = v.shape[:2]
        motion = part_rigid_motion(v, torch.ones_like(v[:, 0, :, :1]))[:, :, 0]  # (B, T, 12)
        rot = motion[..., 3:].reshape(b, t, 3, 3)
        c0 = v[:, :1].mean(2, keepdim=True)  # (B, 1, 1, 3)
        rigid = torch.einsum("btij,bnj->btni", rot, (v[:, 0:1] - c0)[:, 0]) + c0 + motion[..., None, :3]
        return (rigid - v).norm(dim=-1).mean((1, 2)).to(vertices.dtype)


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
        item_scale: how the correspondence loss weighs a batch's sequences: "none" (the paper's Eq. 4, one mean
            over every vertex) or "articulation": each sequence's mean error divided by its `articulation_scale`
            (floored at ``item_scale_floor``), so a sequence that only waves an arm teaches the rig as much as one
            that walks; the logged ``correspondence`` stays the plain mean.
        item_scale_floor: the floor of that divisor (a sequence moving rigidly has scale 0).
        input_key: batch key the motion encoder reads: "vertices", or "input_points" (completion: the motion comes
            from the noisy point tracks; skinning weights and centres still come from the clean frame-0 vertices,
            as at inference they come from the frame-0 mesh).
        augment_mirror: in training, the probability that a sequence is replaced by its left-right mirror image
            (x -> -x in the normalised frame, every frame and the motion points with it). 0 = off, the paper.
        augment_yaw: in training, each sequence turned about the vertical axis by an angle uniform in
            [-augment_yaw, augment_yaw] degrees (0 = off, the paper). `fourd.ops.augment`.
    """

    monitor = "val/correspondence"

    def __init__(self, net: DeformationNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 norm_order: float = 2, usage_weight: float = 0.0, part_rigid_weight: float = 0.0,
                 item_scale: str = "none", item_scale_floor: float = 0.005, input_key: str = "vertices",
                 augment_mirror: float = 0.0, augment_yaw: float = 0.0):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.norm_order = norm_order
        if usage_weight < 0:
            raise ValueError(f"model.usage_weight must be >= 0, got {usage_weight}")
        self.usage_weight = float(usage_weight)
        if part_rigid_weight < 0:
            raise ValueError(f"model.part_rigid_weight must be >= 0, got {part_rigid_weight}")
        self.part_rigid_weight = float(part_rigid_weight)
        if item_scale not in ("none", "articulation"):
            raise ValueError(f"model.item_scale must be 'none' or 'articulation', got {item_scale!r}")
        if not item_scale_floor > 0:
            raise ValueError(f"model.item_scale_floor must be > 0, got {item_scale_floor}")
        self.item_scale, self.item_scale_floor = item_scale, float(item_scale_floor)
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key
        self.augment_mirror, self.augment_yaw = check_mirror_yaw(
            augment_mirror, augment_yaw, names=("model.augment_mirror", "model.augment_yaw"))

    def augmented(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """In training with ``augment_mirror`` / ``augment_yaw``: a copy of the batch whose vertex tracks (and
        motion points) are each moved by the sequence's own random mirror and turn; else the batch itself."""
        if not (self.training and (self.augment_mirror > 0 or self.augment_yaw > 0)):
            return batch
        v = batch["vertices"]
        maps = random_mirror_yaw(v.shape[0], mirror_prob=self.augment_mirror, yaw_degrees=self.augment_yaw,
                                 device=v.device, dtype=v.dtype)
        moved = dict(batch)
        for key in {"vertices", self.input_key}:
            moved[key] = apply_linear(maps, batch[key])
        return moved

    def forward_batch(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """The deformation net on a batch, the motion encoded from ``batch[input_key]`` (the rig always comes from
        the clean frame-0 vertices, as at inference it comes from the frame-0 mesh)."""
        motion_points = None if self.input_key == "vertices" else batch[self.input_key]
        return self.net(batch["vertices"], batch["times"], motion_points=motion_points)

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        batch = self.augmented(batch)
        out = self.forward_batch(batch)
        dist = correspondence_distances(out["vertices"], batch["vertices"], order=self.norm_order)  # (B, T, N)
        if self.item_scale == "articulation":
            scale = articulation_scale(batch["vertices"]).clamp_min(self.item_scale_floor)
            loss = (dist.mean((1, 2)) / scale).mean()
        else:
            loss = dist.mean()  # Eq. 4
        with torch.no_grad():  # mean L2 distance of the predicted vertex tracks, whatever the loss's norm
            err = dist.mean() if self.norm_order == 2 else (out["vertices"] - batch["vertices"]).norm(dim=-1).mean()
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
