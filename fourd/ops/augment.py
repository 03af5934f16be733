"""Training-time augmentation by a left-right mirror image, which leaves a shape's distances unchanged.

In the normalised frame (`fourd.data.preprocess`: +y up, facing +z, the bounding box centred at the origin) an
animal's left-right mirror image (x -> -x) is another shape with the same distances: a vertex track mirrored is the
track of the mirrored shape. Each item of a batch draws its own mirror.
"""

from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

__all__ = ["check_probability", "random_mirror", "apply_linear"]


def check_probability(value: float, name: str) -> float:
    """``value`` as a float, or a ValueError naming ``name`` (how the caller's config calls it) unless in [0, 1]."""
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be in [0, 1], got {value}")
    return float(value)


def random_mirror(batch: int, probability: float, *, generator: Optional[torch.Generator] = None, device=None,
                  dtype: torch.dtype = torch.float32) -> Tensor:
    """(batch, 3, 3) maps ``diag(s, 1, 1)``, s = -1 with probability ``probability`` (else 1).

    Each item draws two uniform numbers, the first deciding its mirror (the second is the turn of a mirror-and-turn
    draw, unused here, kept so that a seed gives the same mirrors as that draw did)."""
    check_probability(probability, "probability")
    u = torch.rand(batch, 2, generator=generator, dtype=torch.float64)
    sign = torch.where(u[:, 0] < probability, -1.0, 1.0)
    m = torch.zeros(batch, 3, 3, dtype=torch.float64)
    m[:, 0, 0] = sign
    m[:, 1, 1] = 1.0
    m[:, 2, 2] = 1.0
    return m.to(device=device, dtype=dtype)


def apply_linear(maps: Tensor, points: Tensor) -> Tensor:
    """Each item's points moved by its map: maps (B, 3, 3), points (B, ..., 3) -> ``points @ maps[b].T``."""
    if maps.ndim != 3 or maps.shape[1:] != (3, 3):
        raise ValueError(f"maps must have shape (B, 3, 3), got {tuple(maps.shape)}")
    if points.ndim < 2 or points.shape[0] != maps.shape[0] or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (B, ..., 3) with B = {maps.shape[0]}, got {tuple(points.shape)}")
    flat = points.reshape(points.shape[0], -1, 3)
    return torch.bmm(flat, maps.to(flat.dtype).transpose(1, 2)).reshape(points.shape)
