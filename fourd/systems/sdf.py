"""`SDFModule`: trains the SDF representation (shape encoder f_p + plane auto-encoder + SDF decoder, Eq. 1)."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import numpy as np
import torch

from fourd.data.formats import MeshSequence
from fourd.nn.shape import SDFNet
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface
from fourd.systems.base import BaseModule, val_dataset


class SDFModule(BaseModule):
    """Args:
        net: the `SDFNet`.
        optimizer, scheduler: partials (see `BaseModule`).
        clamp: clamp ground-truth and predicted SDF to [-clamp, clamp] in the L1 loss (DeepSDF); null = no clamp.
        kl_weight: weight of the KL term when ``net.variational``.
        eikonal_weight: weight of the eikonal term ``(|grad f| - 1)^2`` on the query points (0 = off, the paper).
        mesh_every_n_epochs: extract frame-0 meshes of validation items for IoU / Chamfer-L1 and pictures (0: never).
        mesh_resolution: marching-cubes grid samples per axis for validation meshes.
        num_mesh_items: validation items meshed per pass.
        chamfer_points: surface points per mesh for Chamfer-L1.
        input_key: batch key whose frame 0 the shape encoder reads ("vertices", or "input_points" for completion).
    """

    monitor = "val/sdf_l1"

    def __init__(self, net: SDFNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 clamp: Optional[float] = None, kl_weight: float = 0.0, eikonal_weight: float = 0.0,
                 mesh_every_n_epochs: int = 5, mesh_resolution: int = 64, num_mesh_items: int = 2,
                 chamfer_points: int = 10000, input_key: str = "vertices"):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.clamp = clamp
        self.kl_weight = kl_weight
        self.eikonal_weight = eikonal_weight
        self.mesh_every_n_epochs = mesh_every_n_epochs
        self.mesh_resolution = mesh_resolution
        self.num_mesh_items = num_mesh_items
        self.chamfer_points = chamfer_points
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
        if batch_idx == 0 and self.visual_epoch(self.mesh_every_n_epochs):
            self._mesh_metrics(batch)

    def _mesh_metrics(self, batch) -> None:
        from fourd.eval.metrics import chamfer_l1, iou_from_mesh

        latents = self.net.encode(batch[self.input_key][:, 0])
        dataset = val_dataset(self)
        ious, chamfers, images = [], [], []
        rng = np.random.default_rng(0)
        for i in range(min(self.num_mesh_items, latents.shape[0])):
            v, f = self.net.extract_mesh(latents[i], resolution=self.mesh_resolution)
            occ_p = batch["occupancy_points"][i, 0].cpu().numpy()
            occ = batch["occupancy"][i, 0].cpu().numpy() > 0.5
            gt = dataset.get_mesh(int(batch["index"][i])) if dataset is not None else None
            gt_points = (self._surface(gt.vertices[0], gt.faces, rng) if gt is not None
                         else batch["condition_points"][i].cpu().numpy())
            if len(f) == 0:
                ious.append(0.0)
                chamfers.append(1.0)  # no surface: the cube's size as the error
                continue
            ious.append(iou_from_mesh(v, f, occ_p, occ))
            chamfers.append(chamfer_l1(self._surface(v, f, rng), gt_points))
            if gt is not None:
                images.append((v, f, gt))
        self.log("val/iou", float(np.mean(ious)), batch_size=1, sync_dist=True)
        self.log("val/chamfer_l1", float(np.mean(chamfers)), batch_size=1, sync_dist=True)
        if images and self.tensorboard is not None:
            from fourd.io.preview import comparison_image

            v, f, gt = images[0]
            rows = [("predicted frame 0", MeshSequence(v[None], f)), ("ground truth", gt.select_frames([0]))]
            self.log_image("val/mesh", comparison_image(rows, num_frames=1, size=192, share_camera=True))
            self.log_mesh("val/mesh_3d", v, f)

    def _surface(self, v, f, rng):
        fi, bary = sample_surface(v, f, self.chamfer_points, rng)
        return interpolate_surface(np.asarray(v, np.float64), f, fi, bary)
