"""`SDFModule`: trains the SDF representation (shape encoder f_p + plane auto-encoder + SDF decoder, Eq. 1).
Validation meshes (val/iou, val/chamfer_l1, pictures) are `fourd.callbacks.meshes.SDFMeshes`; the staged bypass's
schedule is `fourd.callbacks.bypass.BypassSchedule`."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import torch
import torch.nn.functional as F

from fourd.nn.shape import SDFNet
from fourd.systems.base import BaseModule


class SDFModule(BaseModule):
    """Args:
        net: the `SDFNet`.
        optimizer, scheduler: partials (see `BaseModule`).
        kl_weight: weight of the KL term when ``net.variational``.
        sign_weight: weight of a sign term, the binary cross-entropy of ``sigmoid(-f / sign_temperature)`` against
            the ground truth's inside (``sdf < 0``) at the query points (0 = off, the paper's Eq. 1 alone). The L1
            loss alone barely tells inside from outside on a thin part: every point of a limb 0.02 across is within
            0.01 of its surface, so a field that is about +0 there (an unsigned distance) costs little, and the
            part never encloses a volume. The sign term pays for the sign itself, whatever the distance.
        sign_temperature: the distance over which that sigmoid goes from 0.27 to 0.73 (a scale of the SDF).
        input_key: batch key whose frame 0 the shape encoder reads ("vertices", or "input_points" for completion).
        plane_weight: weight of the decoded planes' mean squared difference from the encoder's (held fixed),
            relative to the encoder planes' mean square, while the staged bypass is on (the encoder still gets its
            gradient through the auto-encoder's input: planes that compress well); 0 = the auto-encoder learns from
            the SDF loss alone.

    The staged bypass: in training, a share ``bypass_share`` of each item's SDF points is read by the SDF MLP on the
    tri-plane encoder's planes directly, skipping the 1-D bottleneck (the rest through it, as always). It is 0 (the
    paper's network) unless a schedule sets it at every step (`fourd.callbacks.bypass.BypassSchedule`, which lets
    it fall to 0, so training ends in the paper's network); validation always goes through the bottleneck.
    """

    monitor = "val/sdf_l1"

    def __init__(self, net: SDFNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 kl_weight: float = 0.0, sign_weight: float = 0.0, sign_temperature: float = 0.01,
                 input_key: str = "vertices", plane_weight: float = 0.0):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.kl_weight = kl_weight
        if sign_weight < 0:
            raise ValueError(f"model.sign_weight must be >= 0, got {sign_weight}")
        if not sign_temperature > 0:
            raise ValueError(f"model.sign_temperature must be > 0, got {sign_temperature}")
        self.sign_weight = float(sign_weight)
        self.sign_temperature = float(sign_temperature)
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key
        if plane_weight < 0:
            raise ValueError(f"model.plane_weight must be >= 0, got {plane_weight}")
        self.plane_weight = float(plane_weight)
        #: the share of SDF points that skip the bottleneck at this training step, in [0, 1) (set by a schedule)
        self.bypass_share = 0.0

    def bypass_points(self, num_points: int) -> int:
        """How many of an item's ``num_points`` SDF points skip the bottleneck at this step (``bypass_share`` of them);
        0 outside training."""
        if not (self.training and self.bypass_share > 0):
            return 0
        if not 0 <= self.bypass_share < 1:
            raise ValueError(f"bypass_share must be in [0, 1), got {self.bypass_share}")
        return int(round(self.bypass_share * num_points))

    def train_batch_keys(self) -> tuple:
        return (self.input_key, "sdf_points", "sdf_values")

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        v0, query, target = batch[self.input_key][:, 0], batch["sdf_points"], batch["sdf_values"]  # (B, V, 3), (B, P, 3), (B, P)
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
        parts["sdf_l1"] = (pred - target).abs().mean()
        loss = parts["sdf_l1"]
        if "sign" in parts:
            loss = loss + self.sign_weight * parts["sign"]
        if "plane_mse" in out and self.plane_weight > 0:
            loss = loss + self.plane_weight * out["plane_mse"]
        if "kl" in out and self.kl_weight > 0:
            parts["kl"] = out["kl"]
            loss = loss + self.kl_weight * out["kl"]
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
