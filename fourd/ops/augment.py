"""Training-time augmentation by rigid maps that leave a shape's signed distances unchanged.

In the normalised frame (`fourd.data.preprocess`: +y up, facing +z, the bounding box centred at the origin) an
animal's left-right mirror image (x -> -x) and a turn about the vertical axis through the origin are other shapes
with the same distances: an SDF sample (p, d) of a shape is the sample (M p, d) of the shape moved by M, exactly,
and a vertex track moved by M is the track of the moved shape. Each item of a batch draws its own M.
"""

from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

__all__ = ["check_mirror_yaw", "random_mirror_yaw", "apply_linear"]


def check_mirror_yaw(mirror_prob: float, yaw_degrees: float, *,
                     names: tuple[str, str] = ("mirror_prob", "yaw_degrees")) -> tuple[float, float]:
    """The two options as floats, or a ValueError naming the bad one (``names``: how the caller's config calls them):
    a probability in [0, 1], and a largest turn in [0, 180] degrees."""
    if not 0.0 <= mirror_prob <= 1.0:
        raise ValueError(f"{names[0]} must be in [0, 1], got {mirror_prob}")
    if not 0.0 <= yaw_degrees <= 180.0:
        raise ValueError(f"{names[1]} must be in [0, 180] degrees, got {yaw_degrees}")
    return float(mirror_prob), float(yaw_degrees)


def random_mirror_yaw(batch: int, *, mirror_prob: float = 0.0, yaw_degrees: float = 0.0,
                      generator: Optional[torch.Generator] = None, device=None,
                      dtype: torch.dtype = torch.float32) -> Tensor:
    """(batch, 3, 3) maps ``R_y(theta) @ diag(s, 1, 1)``: s = -1 with probability ``mirror_prob`` (else 1), theta
    uniform in [-yaw_degrees, yaw_degrees] (degrees). Both 0: identities."""
    check_mirror_yaw(mirror_prob, yaw_degrees)
    u = torch.rand(batch, 2, generator=generator, dtype=torch.float64)
    sign = torch.where(u[:, 0] < mirror_prob, -1.0, 1.0)
    theta = (2.0 * u[:, 1] - 1.0) * math.radians(yaw_degrees)
    c, s = theta.cos(), theta.sin()
    m = torch.zeros(batch, 3, 3, dtype=torch.float64)
    m[:, 0, 0], m[:, 0, 2] = c * sign, s
    m[:, 1, 1] = 1.0
    m[:, 2, 0], m[:, 2, 2] = -s * sign, c
    return m.to(device=device, dtype=dtype)


def apply_linear(maps: Tensor, points: Tensor) -> Tensor:
    """Each item's points moved by its map: maps (B, 3, 3), points (B, ..., 3) -> ``points @ maps[b].T``."""
    if maps.ndim != 3 or maps.shape[1:] != (3, 3):
        raise ValueError(f"maps must have shape (B, 3, 3), got {tuple(maps.shape)}")
    if points.ndim < 2 or points.shape[0] != maps.shape[0] or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (B, ..., 3) with B = {maps.shape[0]}, got {tuple(points.shape)}")
    flat = points.reshape(points.shape[0], -1, 3)
    return torch.bmm(flat, maps.to(flat.dtype).transpose(1, 2)).reshape(points.shape)
