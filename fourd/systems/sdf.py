"""`SDFModule`: trains the SDF representation (shape encoder f_p + plane auto-encoder + SDF decoder, Eq. 1).
Validation meshes (val/iou, val/chamfer_l1, pictures) are `fourd.eval.callbacks.SDFMeshes`."""

from __future__ import annotations

import math
from typing import Callable, Dict, Optional

import torch
import torch.nn.functional as F

from fourd.nn.shape import SDFNet
from fourd.ops.augment import apply_linear, check_mirror_yaw, random_mirror_yaw
from fourd.systems.base import BaseModule


class SDFModule(BaseModule):
    """Args:
        net: the `SDFNet`.
        optimizer, scheduler: partials (see `BaseModule`).
        clamp: clamp ground-truth and predicted SDF to [-clamp, clamp] in the L1 loss (DeepSDF); null = no clamp.
        kl_weight: weight of the KL term when ``net.variational``.
        eikonal_weight: weight of the eikonal term ``(|grad f| - 1)^2`` on the query points (0 = off, the paper).
        sign_weight: weight of a sign term, the binary cross-entropy of ``sigmoid(-f / sign_temperature)`` against
            the ground truth's inside (``sdf < 0``) at the query points (0 = off, the paper's Eq. 1 alone). The L1
            loss alone barely tells inside from outside on a thin part: every point of a limb 0.02 across is within
            0.01 of its surface, so a field that is about +0 there (an unsigned distance) costs little, and the
            part never encloses a volume. The sign term pays for the sign itself, whatever the distance.
        sign_temperature: the distance over which that sigmoid goes from 0.27 to 0.73 (a scale of the SDF).
        input_key: batch key whose frame 0 the shape encoder reads ("vertices", or "input_points" for completion).
        shape_frames: which frame's shape a training item is: "first" (frame 0, the paper) or "all" (a random frame of
            each item at every step, its points and its SDF samples: sixteen poses of every training sequence instead
            of one). "all" needs SDF samples of every frame (``dataset.preprocess.sdf_all_frames``); validation reads
            frame 0 either way, so its metric stays the paper's.
        bypass_share: a staged schedule that ends in the paper's network (0 = off, the paper). At the start of
            training this share of each item's SDF points is read by the SDF MLP on the tri-plane encoder's planes
            directly, skipping the 1-D bottleneck (the rest through it, as always); the share falls linearly to 0
            over ``bypass_epochs`` epochs, and from then on (and in validation) every point goes through the
            bottleneck. The encoder and the MLP learn a local field at the speed of a network with no bottleneck,
            while the plane auto-encoder learns to reproduce the encoder's planes (``plane_weight``).
        bypass_epochs: the epochs over which ``bypass_share`` falls to 0 (> 0 when the share is).
        plane_weight: weight of the decoded planes' mean squared difference from the encoder's (held fixed),
            relative to the encoder planes' mean square, while the bypass is on (the encoder still gets its gradient
            through the auto-encoder's input: planes that compress well); 0 = the auto-encoder learns from the SDF
            loss alone.
        augment_mirror: in training, the probability that an item is replaced by its left-right mirror image
            (x -> -x in the normalised frame, its SDF samples with it; distances unchanged). 0 = off, the paper.
        augment_yaw: in training, each item turned about the vertical axis by an angle uniform in
            [-augment_yaw, augment_yaw] degrees (0 = off, the paper). `fourd.ops.augment`.
    """

    monitor = "val/sdf_l1"

    def __init__(self, net: SDFNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 clamp: Optional[float] = None, kl_weight: float = 0.0, eikonal_weight: float = 0.0,
                 sign_weight: float = 0.0, sign_temperature: float = 0.01, input_key: str = "vertices",
                 shape_frames: str = "first", bypass_share: float = 0.0, bypass_epochs: int = 0,
                 plane_weight: float = 0.0, augment_mirror: float = 0.0, augment_yaw: float = 0.0):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.clamp = clamp
        self.kl_weight = kl_weight
        self.eikonal_weight = eikonal_weight
        if sign_weight < 0:
            raise ValueError(f"model.sign_weight must be >= 0, got {sign_weight}")
        if not sign_temperature > 0:
            raise ValueError(f"model.sign_temperature must be > 0, got {sign_temperature}")
        self.sign_weight = float(sign_weight)
        self.sign_temperature = float(sign_temperature)
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key
        if shape_frames not in ("first", "all"):
            raise ValueError(f"model.shape_frames must be 'first' or 'all', got {shape_frames!r}")
        self.shape_frames = shape_frames
        if not 0 <= bypass_share < 1:
            raise ValueError(f"model.bypass_share must be in [0, 1), got {bypass_share}")
        if bypass_share > 0 and bypass_epochs < 1:
            raise ValueError(f"model.bypass_epochs must be >= 1 when model.bypass_share > 0, got {bypass_epochs}")
        if plane_weight < 0:
            raise ValueError(f"model.plane_weight must be >= 0, got {plane_weight}")
        self.bypass_share = float(bypass_share)
        self.bypass_epochs = int(bypass_epochs)
        self.plane_weight = float(plane_weight)
        self.augment_mirror, self.augment_yaw = check_mirror_yaw(
            augment_mirror, augment_yaw, names=("model.augment_mirror", "model.augment_yaw"))
        #: epochs done, for a training loop without a Trainer (benchmarks/stage1_screen.py sets it every step);
        #: None: the attached Trainer's step count says
        self.loop_epoch: Optional[float] = None

    def bypass_points(self, num_points: int) -> int:
        """How many of an item's ``num_points`` SDF points skip the bottleneck at this step (``bypass_share``,
        falling linearly to 0 over ``bypass_epochs``, by the step's fraction of an epoch); 0 outside training."""
        if not (self.training and self.bypass_share > 0):
            return 0
        if self.loop_epoch is not None:
            epoch = float(self.loop_epoch)
        else:
            try:
                trainer = self.trainer
            except RuntimeError:
                raise RuntimeError("model.bypass_share schedules by epochs: attach this SDFModule to a Trainer, or set "
                                   "its loop_epoch in a plain training loop") from None
            batches = trainer.num_training_batches
            per_epoch = 1 if batches == float("inf") else max(math.ceil(batches / trainer.accumulate_grad_batches), 1)
            epoch = trainer.global_step / per_epoch
        share = self.bypass_share * max(0.0, 1.0 - epoch / self.bypass_epochs)
        return int(round(share * num_points))

    def shapes(self, batch: Dict[str, torch.Tensor]):
        """The shape each item is at this step: (encoder input (B, V, 3), SDF points (B, P, 3), values (B, P)).

        SDF samples (B, P, 3) are frame 0's. With samples of every frame, (B, T, P, 3), an item is frame 0, or in
        training with ``shape_frames="all"`` a random frame (the encoder input of the same frame)."""
        inputs, query, target = batch[self.input_key], batch["sdf_points"], batch["sdf_values"]
        if query.ndim == 3:
            if self.shape_frames == "all" and self.training:
                raise ValueError("model.shape_frames=all needs SDF samples of every frame "
                                 "(dataset.preprocess.sdf_all_frames=true); the batch has frame 0's only")
            return inputs[:, 0], query, target
        if query.ndim != 4 or query.shape[1] != inputs.shape[1]:
            raise ValueError(f"sdf_points must be (B, P, 3) or (B, T, P, 3) with the T of {self.input_key} "
                             f"{tuple(inputs.shape)}; got {tuple(query.shape)}")
        rows = torch.arange(query.shape[0], device=query.device)
        if self.shape_frames == "all" and self.training:
            frames = torch.randint(0, query.shape[1], (query.shape[0],), device=query.device)
        else:
            frames = torch.zeros_like(rows)
        return inputs[rows, frames], query[rows, frames], target[rows, frames]

    def augmented(self, inputs: torch.Tensor, query: torch.Tensor):
        """In training with ``augment_mirror`` / ``augment_yaw``: the encoder input (B, V, 3) and SDF points
        (B, P, 3), each item moved by its own random mirror and turn (the distances stay); else both unchanged."""
        if not (self.training and (self.augment_mirror > 0 or self.augment_yaw > 0)):
            return inputs, query
        maps = random_mirror_yaw(inputs.shape[0], mirror_prob=self.augment_mirror, yaw_degrees=self.augment_yaw,
                                 device=inputs.device, dtype=inputs.dtype)
        return apply_linear(maps, inputs), apply_linear(maps, query)

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        v0, query, target = self.shapes(batch)  # (B, V, 3), (B, P, 3), (B, P)
        v0, query = self.augmented(v0, query)
        need_grad = self.eikonal_weight > 0 and torch.is_grad_enabled()
        if need_grad:
            query = query.clone().requires_grad_(True)
        bypass = self.bypass_points(query.shape[1])
        out = self.net(v0, query, bypass=bypass) if bypass else self.net(v0, query)
        pred = out["sdf"]
        parts = {}
        if "plane_mse" in out:
            parts["plane_mse"] = out["plane_mse"]
        if self.sign_weight > 0:
            # far outside points give gradients below 1e-38 (denormals): hardware.flush_denormal keeps them cheap
            parts["sign"] = F.binary_cross_entropy_with_logits(-pred.float() / self.sign_temperature,
                                                               (target < 0).float())
        if self.clamp is not None:
            pred, target = pred.clamp(-self.clamp, self.clamp), target.clamp(-self.clamp, self.clamp)
        parts["sdf_l1"] = (pred - target).abs().mean()
        loss = parts["sdf_l1"]
        if "sign" in parts:
            loss = loss + self.sign_weight * parts["sign"]
        if "plane_mse" in out and self.plane_weight > 0:
            loss = loss + self.plane_weight * out["plane_mse"]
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
