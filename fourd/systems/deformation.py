"""`DeformationModule`: trains the neural deformation representation (skinning predictor and motion code;
correspondence loss, Eq. 4)."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import torch

from fourd.nn.deformation import DeformationNet, correspondence_distances
from fourd.ops.augment import apply_linear, check_probability, random_mirror
from fourd.nn.skinning import Rig
from fourd.ops.parts import part_pose_distance, part_poses, pose_transforms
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
        input_key: batch key the motion encoder reads: "vertices", or "input_points" (completion: the motion comes
            from the noisy point tracks; skinning weights and centres still come from the clean frame-0 vertices,
            as at inference they come from the frame-0 mesh).
        augment_mirror: in training, the probability that a sequence is replaced by its left-right mirror image
            (x -> -x in the normalised frame, every frame and the motion points with it; `fourd.ops.augment`).
            0 = off, the paper.
        teacher_weight: weight of the keyframe poses as a teacher of a learned motion code: each part's transform
            is pulled towards the closed-form pose of that part in that frame (its weighted Kabsch motion refitted
            to the blend by ``closed_form_sweeps`` passes, `fourd.ops.parts.part_poses`), measured as
            `fourd.ops.parts.part_pose_distance` on the rest vertices. The poses and the distance hold the rig fixed,
            so the term teaches the motion code (it reaches the rig only through what the code reads of it: the
            part centres with ``center_input``, the planes sampled at them); 0: off, the paper's plain Eq. 4.
        rig_through: what the skinning predictor learns through. ``code`` (the paper): Eq. 4 on the motion code's
            transforms. ``poses``: Eq. 4 on every part's closed-form pose in every frame (its weighted Kabsch motion,
            refitted by ``closed_form_sweeps`` passes; what the keyframe code decodes), while the motion code learns
            through Eq. 4 (and the teacher) on the rig held fixed. The two losses are summed; the code's is the one
            logged as ``correspondence`` and the rig's as ``rig_correspondence``. At inference nothing changes: the
            learned code animates the rig. A learned code trained through Eq. 4 alone pulls the rig onto the few
            parts it can already move (docs/study.md).
        closed_form_sweeps: `fourd.ops.parts.refine_part_motion` passes of the closed-form poses (the teacher's and,
            with ``rig_through: poses``, the rig's).
    """

    monitor = "val/correspondence"

    def __init__(self, net: DeformationNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 norm_order: float = 2, usage_weight: float = 0.0, input_key: str = "vertices",
                 augment_mirror: float = 0.0, teacher_weight: float = 0.0, rig_through: str = "code",
                 closed_form_sweeps: int = 2):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.norm_order = norm_order
        if usage_weight < 0:
            raise ValueError(f"model.usage_weight must be >= 0, got {usage_weight}")
        self.usage_weight = float(usage_weight)
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key
        self.augment_mirror = check_probability(augment_mirror, "model.augment_mirror")
        if teacher_weight < 0:
            raise ValueError(f"model.teacher_weight must be >= 0, got {teacher_weight}")
        if teacher_weight > 0 and not any(p.requires_grad for p in net.motion.parameters()):
            raise ValueError(f"model.teacher_weight > 0 teaches a learned motion code; "
                             f"{type(net.motion).__name__} learns nothing")
        if rig_through not in ("code", "poses"):
            raise ValueError(f"model.rig_through must be 'code' or 'poses', got {rig_through!r}")
        if rig_through == "poses" and not any(p.requires_grad for p in net.motion.parameters()):
            raise ValueError(f"model.rig_through=poses trains a learned motion code beside the rig; "
                             f"{type(net.motion).__name__} learns nothing (its rig already learns through its poses)")
        if closed_form_sweeps < 0:
            raise ValueError(f"model.closed_form_sweeps must be >= 0, got {closed_form_sweeps}")
        self.teacher_weight, self.closed_form_sweeps = float(teacher_weight), int(closed_form_sweeps)
        self.rig_through = rig_through

    def train_batch_keys(self) -> tuple:
        return tuple(dict.fromkeys(("vertices", "times", self.input_key)))

    def augmented(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """In training with ``augment_mirror``: a copy of the batch whose vertex tracks (and motion points) are each
        mirrored by the sequence's own draw; else the batch itself."""
        if not (self.training and self.augment_mirror > 0):
            return batch
        v = batch["vertices"]
        maps = random_mirror(v.shape[0], self.augment_mirror, device=v.device, dtype=v.dtype)
        moved = dict(batch)
        for key in {"vertices", self.input_key}:
            moved[key] = apply_linear(maps, batch[key])
        return moved

    def forward_batch(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """The deformation net on a batch, the motion encoded from ``batch[input_key]`` (the rig always comes from
        the clean frame-0 vertices, as at inference it comes from the frame-0 mesh)."""
        motion_points = None if self.input_key == "vertices" else batch[self.input_key]
        return self.net(batch["vertices"], batch["times"], motion_points=motion_points)

    def forward_split(self, batch: Dict[str, torch.Tensor]):
        """``rig_through: poses``: the motion code's pass on the rig held fixed (as `forward_batch` returns it), and
        the rig's own prediction (B, T, N, 3): the rest vertices skinned with every part's closed-form pose."""
        net, vertices = self.net, batch["vertices"]
        v0 = vertices[:, 0]
        rig = net.rig(v0)
        fixed = Rig(rig.weights.detach(), rig.centers.detach())
        if self.input_key == "vertices":
            motion = net.encode(vertices, fixed)
        else:
            motion = net.encode(batch[self.input_key], fixed, same_points=False)
        transforms = net.decode_transforms(motion, batch["times"], centers=fixed.centers)
        out = {"weights": rig.weights, "centers": rig.centers, "motion": motion, "transforms": transforms,
               "vertices": net.deform(v0, fixed.weights, fixed.centers, transforms)}
        poses = part_poses(vertices, fixed.weights, sweeps=self.closed_form_sweeps)
        return out, net.deform(v0, rig.weights, rig.centers, pose_transforms(poses, rig.centers))

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        batch = self.augmented(batch)
        if self.rig_through == "poses":
            out, rig_vertices = self.forward_split(batch)
        else:
            out, rig_vertices = self.forward_batch(batch), None
        dist = correspondence_distances(out["vertices"], batch["vertices"], order=self.norm_order)  # (B, T, N)
        loss = dist.mean()  # Eq. 4
        with torch.no_grad():  # mean L2 distance of the predicted vertex tracks, whatever the loss's norm
            err = dist.mean() if self.norm_order == 2 else (out["vertices"] - batch["vertices"]).norm(dim=-1).mean()
        parts = {"correspondence": err}
        if rig_vertices is not None:
            parts["rig_correspondence"] = correspondence_distances(rig_vertices, batch["vertices"],
                                                                   order=self.norm_order).mean()
            loss = loss + parts["rig_correspondence"]
        if self.usage_weight > 0:
            parts["usage_kl"] = part_usage_kl(out["weights"])
            loss = loss + self.usage_weight * parts["usage_kl"]
        if self.teacher_weight > 0:
            parts["teacher"] = self.teacher_distance(batch["vertices"], out)
            loss = loss + self.teacher_weight * parts["teacher"]
        parts["loss"] = loss
        return parts, out

    def teacher_distance(self, vertices: torch.Tensor, out: Dict[str, torch.Tensor]) -> torch.Tensor:
        """`part_pose_distance` of the predicted transforms from the closed-form poses of the tracks ``vertices``
        (B, T, N, 3), both about the rig of frame 0 (held fixed here)."""
        weights, centers = out["weights"].detach(), out["centers"].detach()
        poses = part_poses(vertices, weights, sweeps=self.closed_form_sweeps)
        transforms = out["transforms"]
        # the codes give the translation as c_k + delta: about the fixed centres, only delta is taught
        fixed = torch.cat([transforms[..., :3] - (out["centers"] - centers)[:, None], transforms[..., 3:]], dim=-1)
        return part_pose_distance(vertices[:, 0], weights, centers, fixed, poses)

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
