"""What a motion code is: the interface `fourd.nn.deformation.DeformationNet` composes with its skinning predictor.

A motion code turns the point tracks of a sequence and the rig of its tracked points into a motion feature
m (B, K, D), D numbers per part (the stage-2 motion latent is K * D), and m back into part transforms at any times:

    encode(tracks (B, T, N, 3), rig) -> m (B, K, D)
    transforms(m (B, K, D), times (B, T), centers (B, K, 3)) -> (B, T, K, 7) ``[t, q]``, unit quaternions (w, x, y, z)

The two implementations are the paper's learned code (`fourd.nn.motion.learned.LearnedMotion`: the motion encoder
g_m and the transformation decoder g_trans) and the closed-form keyframe code
(`fourd.nn.motion.keyframes.KeyframeMotion`). A new code subclasses `MotionCode`, implements ``_encode`` and
``_transforms``, and sets ``latent_dim`` (and ``reads_weights`` when it pools the tracks by the skinning weights).
"""

from __future__ import annotations

from torch import Tensor, nn

from fourd.nn.skinning import Rig

__all__ = ["MotionCode"]


class MotionCode(nn.Module):
    """Base class of the motion codes: the shape checks of the interface, around ``_encode`` and ``_transforms``.

    Attributes:
        latent_dim: D, the motion feature's width per part.
        reads_weights: whether ``encode`` reads ``rig.weights`` (the skinning weights of the tracked points); when
            False, `DeformationNet` does not rig tracks that are other points than the rig's (completion inputs).
    """

    latent_dim: int
    reads_weights: bool = False

    def encode(self, tracks: Tensor, rig: Rig) -> Tensor:
        """Motion feature m (B, K, D) of point tracks.

        Args:
            tracks: (B, T, N, 3) float, frame 0 first, evenly spaced over the sequence's time [0, 1].
            rig: the rig of ``tracks[:, 0]``: weights (B, N, K) (None allowed unless ``reads_weights``) and part
                centres (B, K, 3).
        """
        if tracks.ndim != 4 or tracks.shape[-1] != 3:
            raise ValueError(f"tracks must have shape (B, T, N, 3), got {tuple(tracks.shape)}")
        b, _, n, _ = tracks.shape
        centers = rig.centers
        if centers.ndim != 3 or centers.shape[0] != b or centers.shape[-1] != 3:
            raise ValueError(f"rig.centers must have shape ({b}, K, 3), got {tuple(centers.shape)}")
        k = centers.shape[1]
        if self.reads_weights and (rig.weights is None or rig.weights.shape != (b, n, k)):
            got = None if rig.weights is None else tuple(rig.weights.shape)
            raise ValueError(f"rig.weights must have shape ({b}, {n}, {k}), got {got}")
        return self._encode(tracks, rig)

    def transforms(self, motion: Tensor, times: Tensor, centers: Tensor) -> Tensor:
        """Part transforms (B, T, K, 7) of motion m (B, K, D) at times (B, T) in [0, 1], for centres (B, K, 3)."""
        if motion.ndim != 3 or motion.shape[-1] != self.latent_dim:
            raise ValueError(f"motion must have shape (B, K, {self.latent_dim}), got {tuple(motion.shape)}")
        b, k, _ = motion.shape
        if times.ndim != 2 or times.shape[0] != b:
            raise ValueError(f"times must have shape ({b}, T), got {tuple(times.shape)}")
        if centers.shape != (b, k, 3):
            raise ValueError(f"centers must have shape ({b}, {k}, 3), got {tuple(centers.shape)}")
        return self._transforms(motion, times.to(motion.dtype), centers)

    def _encode(self, tracks: Tensor, rig: Rig) -> Tensor:
        raise NotImplementedError

    def _transforms(self, motion: Tensor, times: Tensor, centers: Tensor) -> Tensor:
        raise NotImplementedError
