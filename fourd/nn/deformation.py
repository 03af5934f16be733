"""Neural deformation representation (paper Sec. 3.1, "Neural deformation representation").

`DeformationNet` composes two modules, each in a file of its own:

* the skinning predictor g_skin (`fourd.nn.skinning.SkinningPredictor`): rest vertices V^0 -> skinning weights
  W (B, N, K) and part centres C (B, K, 3) (Eq. 2), the `Rig`;
* a motion code (`fourd.nn.motion`, chosen by ``motion``): point tracks and their rig -> motion feature m (B, K, D),
  and m -> part transforms at any times (B, T, K, 7). The paper's learned code (the motion encoder g_m and the
  transformation decoder g_trans) or the closed-form keyframe code.

Vertices then move by skinning (Eq. 3): ``V^t_n = sum_k W_{n,k} (R(q_k^t)(V^0_n - c_k) + t_k^t)``, linear blend
skinning (the paper) or dual quaternion skinning.

The tri-plane encoder settings are stated once, here: the skinning predictor's encoder and the learned code's
per-frame encoder are built with the same ones.
"""

from __future__ import annotations

from typing import Callable, Optional, Union

import torch
from torch import Tensor, nn

from fourd.nn.motion import LearnedMotion, MotionCode
from fourd.nn.skinning import Rig, SkinningPredictor, part_centers
from fourd.ops.lbs import SKINNING_METHODS, skin

__all__ = ["DeformationNet", "Rig", "correspondence_loss", "correspondence_distances"]


def correspondence_distances(pred: Tensor, target: Tensor, *, order: float = 2) -> Tensor:
    """``||pred - target||_order`` per batch item, frame and vertex: (B, T, N, 3) twice -> (B, T, N)."""
    if pred.ndim != 4 or pred.shape[-1] != 3:
        raise ValueError(f"pred must have shape (B, T, N, 3), got {tuple(pred.shape)}")
    if target.shape != pred.shape:
        raise ValueError(f"target must have the shape of pred {tuple(pred.shape)}, got {tuple(target.shape)}")
    return torch.linalg.vector_norm(pred - target, ord=order, dim=-1)


def correspondence_loss(pred: Tensor, target: Tensor, *, order: float = 2) -> Tensor:
    """Paper Eq. 4: mean over batch, frames and vertices of ``||pred - target||_order``.

    Args:
        pred: (B, T, N, 3) float.
        target: (B, T, N, 3) float.
        order: norm order l (1 or 2; the l2 norm is not squared).
    Returns:
        scalar.
    """
    return correspondence_distances(pred, target, order=order).mean()


class DeformationNet(nn.Module):
    """Skinning predictor + motion code + skinning. Defaults are the paper's sizes.

    Args:
        motion: the motion code: a `MotionCode`, or a callable that builds one from ``encoder=`` (the tri-plane
            encoder settings below, as a `TriplanePointNetEncoder` keyword dict; a ``_partial_`` config node);
            None: the paper's learned code at its sizes. The motion feature's width per part, ``latent_dim``, is the
            code's.
        num_parts: K (paper 40).
        plane_channels, plane_resolution: tri-plane width C (128) and resolution R (64).
        encoder_hidden, encoder_blocks, encoder_unet, unet_depth, unet_base_channels, encoder_reduce:
            `TriplanePointNetEncoder` settings.
        classifier_hidden: widths of the skinning predictor's per-point classifier's hidden layers.
        classifier_activation: its activation.
        skinning: "lbs" (the paper) or "dqs".
        skinning_temperature: the skinning softmax reads logits / temperature (1: the paper's plain softmax; below 1
            sharper parts).
        bounds, padding: coordinate normalisation of the planes.
    """

    def __init__(
        self,
        motion: Union[MotionCode, Callable[..., MotionCode], None] = None,
        num_parts: int = 40,
        plane_channels: int = 128,
        plane_resolution: int = 64,
        encoder_hidden: int = 128,
        encoder_blocks: int = 5,
        encoder_unet: bool = True,
        unet_depth: int = 4,
        unet_base_channels: int = 32,
        encoder_reduce: str = "max",
        classifier_hidden: list[int] | tuple[int, ...] = (256, 128),
        classifier_activation: str = "relu",
        skinning: str = "lbs",
        skinning_temperature: float = 1.0,
        bounds: tuple[float, float] | list[float] = (-0.5, 0.5),
        padding: float = 0.1,
    ):
        super().__init__()
        if skinning not in SKINNING_METHODS:
            raise ValueError(f"skinning must be one of {SKINNING_METHODS}, got {skinning!r}")
        self.num_parts = int(num_parts)
        self.skinning = skinning
        self.encoder_settings = dict(
            in_dim=3, hidden_dim=encoder_hidden, out_dim=plane_channels, plane_resolution=plane_resolution,
            num_blocks=encoder_blocks, unet=encoder_unet, unet_depth=unet_depth, unet_base_channels=unet_base_channels,
            reduce=encoder_reduce, bounds=(float(bounds[0]), float(bounds[1])), padding=float(padding),
        )
        self.skinning_predictor = SkinningPredictor(num_parts, encoder=self.encoder_settings, hidden=classifier_hidden,
                                                    activation=classifier_activation,
                                                    temperature=skinning_temperature)
        if motion is None:
            motion = LearnedMotion
        if not isinstance(motion, MotionCode):
            motion = motion(encoder=self.encoder_settings)
        if not isinstance(motion, MotionCode):
            raise TypeError(f"motion must build a fourd.nn.motion.MotionCode, got {type(motion).__name__}")
        self.motion = motion

    @property
    def latent_dim(self) -> int:
        """D, the motion feature's width per part (the motion code's); the stage-2 motion latent is K * D."""
        return int(self.motion.latent_dim)

    # ----------------------------------------------------------------------------------- skinning
    def skinning_weights(self, v0: Tensor) -> Tensor:
        """v0: (B, N, 3) float rest vertices -> weights (B, N, K), softmax over K."""
        return self.skinning_predictor(v0)

    def part_centers(self, v0: Tensor, weights: Tensor) -> Tensor:
        """v0 (B, N, 3), weights (B, N, K) -> centres (B, K, 3) (Eq. 2)."""
        return part_centers(v0, weights)

    def rig(self, v0: Tensor) -> Rig:
        """The rig of rest vertices v0 (B, N, 3): skinning weights (B, N, K) and part centres (B, K, 3) (Eq. 2)."""
        return self.skinning_predictor.rig(v0)

    # ----------------------------------------------------------------------------------- motion
    # The one chain of stage-1 inference: rig(V0) -> encode(tracks, rig) -> animate(V0, m, times, rig).
    def encode(self, points: Tensor, rig: Rig, *, same_points: bool = True) -> Tensor:
        """Motion feature m (B, K, D) of point tracks (B, T, N, 3).

        ``rig`` gives the part centres the code reads. ``same_points=True``: ``rig`` is the rig of ``points[:, 0]``.
        ``False``: the tracks are other points than the rig's (completion: noisy input tracks, rig of the frame-0
        mesh); a code that pools the tracks by their skinning weights gets those of ``points[:, 0]``, predicted here.
        """
        if points.ndim != 4 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape (B, T, N, 3), got {tuple(points.shape)}")
        b = points.shape[0]
        if rig.centers.shape != (b, self.num_parts, 3):
            raise ValueError(f"rig.centers must have shape ({b}, {self.num_parts}, 3), got {tuple(rig.centers.shape)}")
        if not same_points:
            weights = self.skinning_weights(points[:, 0]) if self.motion.reads_weights else None
            rig = Rig(weights, rig.centers)
        return self.motion.encode(points, rig)

    def decode_transforms(self, motion: Tensor, times: Tensor, *, centers: Tensor) -> Tensor:
        """Part transforms at the given times.

        Args:
            motion: (B, K, D) float motion feature m.
            times: (B, T) float in [0, 1].
            centers: (B, K, 3) float part centres.
        Returns:
            (B, T, K, 7) float ``[t, q]`` with unit quaternions.
        """
        if motion.ndim != 3 or motion.shape[1:] != (self.num_parts, self.latent_dim):
            raise ValueError(
                f"motion must have shape (B, {self.num_parts}, {self.latent_dim}), got {tuple(motion.shape)}"
            )
        return self.motion.transforms(motion, times, centers)

    def deform(self, v0: Tensor, weights: Tensor, centers: Tensor, transforms: Tensor) -> Tensor:
        """Skin v0 (B, N, 3) with weights (B, N, K), centers (B, K, 3), transforms (B, T, K, 7) -> (B, T, N, 3)."""
        return skin(v0, weights, centers, transforms, method=self.skinning)

    def animate(self, v0: Tensor, motion: Tensor, times: Tensor, rig: Optional[Rig] = None) -> Tensor:
        """Skin rest vertices v0 (B, N, 3) with motion m (B, K, D) at times (B, T) -> (B, T, N, 3).
        ``rig``: the rig of v0 (computed here when None)."""
        rig = self.rig(v0) if rig is None else rig
        transforms = self.decode_transforms(motion, times, centers=rig.centers)
        return self.deform(v0, rig.weights, rig.centers, transforms)

    # ----------------------------------------------------------------------------------- full pass
    def forward(self, vertices: Tensor, times: Tensor, *, query_times: Tensor | None = None,
                motion_points: Tensor | None = None) -> dict[str, Tensor]:
        """Encode a vertex sequence and reconstruct it.

        Args:
            vertices: (B, T, N, 3) float; frame 0 is the rest pose V^0.
            times: (B, T) float in [0, 1], the time of each input frame.
            query_times: optional (B, T') float; decode at these times instead of ``times``.
            motion_points: optional (B, T, I, 3) float tracks the motion is encoded from instead of ``vertices``
                (completion inputs); the rig still comes from ``vertices[:, 0]``.
        Returns:
            dict with weights (B, N, K), centers (B, K, 3), motion (B, K, D), transforms (B, T', K, 7),
            vertices (B, T', N, 3) predicted.
        """
        if vertices.ndim != 4 or vertices.shape[-1] != 3:
            raise ValueError(f"vertices must have shape (B, T, N, 3), got {tuple(vertices.shape)}")
        if times.shape != vertices.shape[:2]:
            raise ValueError(f"times must have shape {tuple(vertices.shape[:2])} (B, T), got {tuple(times.shape)}")
        v0 = vertices[:, 0]
        rig = self.rig(v0)
        if motion_points is None:
            motion = self.encode(vertices, rig)
        else:
            motion = self.encode(motion_points, rig, same_points=False)
        transforms = self.decode_transforms(motion, times if query_times is None else query_times, centers=rig.centers)
        pred = self.deform(v0, rig.weights, rig.centers, transforms)
        return {"weights": rig.weights, "centers": rig.centers, "motion": motion, "transforms": transforms,
                "vertices": pred}
