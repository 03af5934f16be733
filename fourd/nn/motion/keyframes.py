"""The closed-form keyframe motion code: the motion encoder and the transformation decoder of the paper replaced by
their closed forms.

m_k is part k's best rigid motion (weighted Kabsch, `fourd.ops.parts.part_rigid_motion`) at ``keyframes`` evenly
spaced times, written as the centroid's displacement and the rotation vector (6 numbers per keyframe, so
D = 6 * keyframes), and the transform at t interpolates the keyframes linearly (`keyframe_weights`). Nothing here
learns: the skinning predictor alone is trained, and the code carries every part's motion as exactly as the rig
allows, on any body and any motion. With ``code_sweeps`` > 0 the parts' own fits are refitted to their blend
(`fourd.ops.parts.refine_part_motion`): where soft weights overlap, each part's own Kabsch fit is not the motion
whose linear blend best reproduces the tracks.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fourd.nn.motion.base import MotionCode
from fourd.nn.skinning import Rig
from fourd.ops.parts import part_rigid_motion, refine_part_motion
from fourd.ops.rotations import axis_angle_to_quaternion, matrix_to_quaternion, quaternion_to_axis_angle

__all__ = ["KeyframeMotion", "keyframe_weights", "resample_frames"]


def resample_frames(seq: Tensor, frames: int) -> Tensor:
    """Linear interpolation of evenly spaced frames onto ``frames`` evenly spaced frames over the same span.

    Args:
        seq: (B, T, C) float, frame 0 first and frame T-1 last.
        frames: F.
    Returns:
        (B, F, C) float; ``seq`` itself when T == F; frame 0 repeated when T == 1.
    """
    if seq.ndim != 3:
        raise ValueError(f"seq must have shape (B, T, C), got {tuple(seq.shape)}")
    t = seq.shape[1]
    if t == frames:
        return seq
    pos = torch.linspace(0, t - 1, frames, device=seq.device, dtype=seq.dtype)  # (F,)
    lo = pos.floor().long().clamp(max=t - 1)
    hi = (lo + 1).clamp(max=t - 1)
    frac = (pos - lo.to(seq.dtype))[None, :, None]
    return seq[:, lo] * (1 - frac) + seq[:, hi] * frac


def keyframe_weights(times: Tensor, keyframes: int) -> Tensor:
    """Linear-interpolation weights of ``keyframes`` evenly spaced keyframes on [0, 1] at the given times.

    Keyframe j sits at j / (F - 1); a time between keyframes j and j + 1 weighs them by its distance to each, a time
    outside [0, 1] takes the nearest end keyframe, and F = 1 gives every time that keyframe.

    Args:
        times: (...,) float.
        keyframes: F >= 1.
    Returns:
        (..., F) float; each row sums to 1 and holds at most two non-zeros.
    """
    if keyframes < 1:
        raise ValueError(f"keyframes must be >= 1, got {keyframes}")
    if keyframes == 1:
        return torch.ones(*times.shape, 1, device=times.device, dtype=times.dtype)
    pos = times.clamp(0, 1)[..., None] * (keyframes - 1)  # (..., 1)
    knots = torch.arange(keyframes, device=times.device, dtype=times.dtype)
    return (1 - (pos - knots).abs()).clamp_min(0)


class KeyframeMotion(MotionCode):
    """Args:
        keyframes: F, the keyframe count; D = 6 * F. The tracks given to ``encode`` are taken as evenly spaced over
            [0, 1] and resampled linearly to F frames (the data's frame count makes every frame a keyframe).
        code_sweeps: passes of `fourd.ops.parts.refine_part_motion` over the parts (0: each part's own Kabsch fit).
    """

    reads_weights = True

    def __init__(self, keyframes: int = 16, code_sweeps: int = 0):
        super().__init__()
        if keyframes < 1:
            raise ValueError(f"keyframes must be >= 1, got {keyframes}")
        if code_sweeps < 0:
            raise ValueError(f"code_sweeps must be >= 0, got {code_sweeps}")
        self.keyframes = int(keyframes)
        self.code_sweeps = int(code_sweeps)
        self.latent_dim = 6 * self.keyframes

    def _encode(self, tracks: Tensor, rig: Rig) -> Tensor:
        b, t, n, _ = tracks.shape
        k = rig.centers.shape[1]
        tracks = resample_frames(tracks.reshape(b, t, n * 3), self.keyframes).reshape(b, self.keyframes, n, 3)
        motion = part_rigid_motion(tracks, rig.weights)  # (B, F, K, 12), no gradient
        motion = refine_part_motion(tracks, rig.weights, motion, sweeps=self.code_sweeps)
        rotvec = quaternion_to_axis_angle(matrix_to_quaternion(motion[..., 3:].reshape(*motion.shape[:3], 3, 3)))
        code = torch.cat([motion[..., :3], rotvec], dim=-1)  # (B, F, K, 6)
        return code.permute(0, 2, 1, 3).reshape(b, k, self.latent_dim)

    def _transforms(self, motion: Tensor, times: Tensor, centers: Tensor) -> Tensor:
        b, k, _ = motion.shape
        keys = motion.reshape(b, k, self.keyframes, 6)
        at = torch.einsum("btf,bkfc->btkc", keyframe_weights(times, self.keyframes), keys)  # (B, T, K, 6)
        return torch.cat([centers[:, None] + at[..., :3], axis_angle_to_quaternion(at[..., 3:])], dim=-1)
