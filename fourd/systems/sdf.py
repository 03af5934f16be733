"""`SDFModule`: trains the SDF representation (shape encoder f_p + plane auto-encoder + SDF decoder, Eq. 1).
Validation meshes (val/iou, val/chamfer_l1, pictures) are `fourd.eval.callbacks.SDFMeshes`."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import torch

from fourd.nn.shape import SDFNet
from fourd.systems.base import BaseModule


class SDFModule(BaseModule):
    """Args:
        net: the `SDFNet`.
        optimizer, scheduler: partials (see `BaseModule`).
        clamp: clamp ground-truth and predicted SDF to [-clamp, clamp] in the L1 loss (DeepSDF); null = no clamp.
        kl_weight: weight of the KL term when ``net.variational``.
        eikonal_weight: weight of the eikonal term ``(|grad f| - 1)^2`` on the query points (0 = off, the paper).
        input_key: batch key whose frame 0 the shape encoder reads ("vertices", or "input_points" for completion).
    """

    monitor = "val/sdf_l1"

    def __init__(self, net: SDFNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 clamp: Optional[float] = None, kl_weight: float = 0.0, eikonal_weight: float = 0.0,
                 input_key: str = "vertices"):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.clamp = clamp
        self.kl_weight = kl_weight
        self.eikonal_weight = eikonal_weight
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        v0 = batch[self.input_key][:, 0]  # (B, V, 3)
        query, target = batch["sdf_points"], batch["sdf_values"]  # (B, P, 3), (B, P)
        if query.ndim != 3:
            raise ValueError(f"SDFModule trains on frame-0 SDF samples (B, P, 3); got sdf_points {tuple(query.shape)}")
        need_grad = self.eikonal_weight > 0 and torch.is_grad_enabled()
        if need_grad:
            query = query.clone().requires_grad_(True)
        out = self.net(v0, query)
        pred = out["sdf"]
        if self.clamp is not None:
            pred, target = pred.clamp(-self.clamp, self.clamp), target.clamp(-self.clamp, self.clamp)
        parts = {"sdf_l1": (pred - target).abs().mean()}
        loss = parts["sdf_l1"]
        if "kl" in out and self.kl_weight > 0:
            parts["kl"] = out["kl"]
            loss = loss + self.kl_weight * out["kl"]
        if need_grad:
            (grad,) = torch.autograd.grad(out["sdf"].sum(), query, create_graph=True)
            parts["eikonal"] = ((grad.norm(dim=-1) - 1) ** 2).mean()
            loss = loss + self.eikonal_weight * parts["eikonal"]
        parts["loss"] = loss
        return parts

    def training_step(self, batch, batch_idx):
        parts = self.losses(batch)
        self.check_finite(parts["loss"], parts)
        bs = batch["sdf_points"].shape[0]
        for k, v in parts.items():
            self.log(f"train/{k}", v, prog_bar=k == "loss", on_step=True, on_epoch=True, batch_size=bs, sync_dist=True)
        return parts["loss"]

    def validation_step(self, batch, batch_idx):
        parts = self.losses(batch)
        bs = batch["sdf_points"].shape[0]
        for k, v in parts.items():
            self.log(f"val/{k}", v, prog_bar=k == "sdf_l1", on_epoch=True, batch_size=bs, sync_dist=True)
