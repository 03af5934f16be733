"""Tri-plane feature pooling and sampling (ConvONet style), pure PyTorch.

Coordinates in ``bounds`` are mapped to ``[0, 1)`` with a margin of ``padding`` (relative to the cube
size), then each of the three axis-aligned planes ``"xy"``, ``"xz"``, ``"yz"`` is split into R x R cells.
Cell convention: a normalised coordinate u falls in cell ``floor(u * R)``; cell i has its centre at
``(i + 0.5) / R``. A plane tensor is (B, C, R, R) with the plane's *first* axis along the last (width)
dimension and its *second* axis along the height dimension, i.e. ``plane[b, c, iy, ix]`` for plane "xy".
``sample_planes`` uses ``grid_sample(align_corners=False)``, whose pixel centres are at exactly those cell
centres, so a feature scattered into a cell is read back unchanged at the cell centre.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from fourd.ops.shapes import check_shape

__all__ = [
    "PLANES",
    "normalize_coordinates",
    "plane_indices",
    "scatter_to_planes",
    "sample_planes",
    "local_pool",
]

PLANES = ("xy", "xz", "yz")
_AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
_REDUCE = ("mean", "max", "sum")
# keeps normalised coordinates strictly below 1 so that floor(u * R) <= R - 1
_UPPER = 1.0 - 1e-6


def _check(name: str, x: Tensor, dims: tuple, sizes: dict) -> None:
    check_shape(name, x, dims, sizes, floating=False)


def _check_planes(planes: dict, sizes: dict) -> None:
    if not isinstance(planes, dict) or not planes or not set(planes) <= set(PLANES):
        got = list(planes) if isinstance(planes, dict) else type(planes).__name__
        raise ValueError(f"planes must be a non-empty dict with keys from {PLANES}, got {got}")
    for key, plane in planes.items():
        _check(f"planes[{key!r}]", plane, ("B", "C", "R", "R"), sizes)


def normalize_coordinates(
    points: Tensor, bounds: tuple[float, float] = (-0.5, 0.5), padding: float = 0.1
) -> Tensor:
    """Map coordinates in ``bounds`` (with a ``padding`` margin) into ``[0, 1)``, clamping outliers.

    For ``bounds=(-0.5, 0.5)`` this is ConvONet's ``p / (1 + padding) + 0.5``.

    Args:
        points: (..., 3) or (..., 2) float.
        bounds: (low, high) of the cube that holds the data.
        padding: margin, as a fraction of the cube size, kept on both sides.
    Returns:
        same shape, float in ``[0, 1 - 1e-6]``.
    """
    lo, hi = float(bounds[0]), float(bounds[1])
    if not hi > lo:
        raise ValueError(f"bounds must be (low, high) with high > low, got {bounds}")
    u = (points - lo) / (hi - lo)  # [0, 1] inside the bounds
    u = (u - 0.5) / (1.0 + padding) + 0.5
    return u.clamp(0.0, _UPPER)


def plane_indices(
    points: Tensor, resolution: int, *, bounds=(-0.5, 0.5), padding: float = 0.1
) -> dict[str, Tensor]:
    """Flat cell index ``ix + R * iy`` of every point on each plane.

    Args:
        points: (B, N, 3) float.
        resolution: R.
    Returns:
        {"xy", "xz", "yz"}: (B, N) int64 in ``[0, R*R)``.
    """
    _check("points", points, ("B", "N", 3), {})
    u = normalize_coordinates(points, bounds, padding)
    cell = (u * resolution).long().clamp_(0, resolution - 1)  # (B, N, 3)
    return {key: cell[..., a] + resolution * cell[..., b] for key, (a, b) in _AXES.items()}


def scatter_to_planes(
    points: Tensor,
    features: Tensor,
    resolution: int,
    *,
    bounds=(-0.5, 0.5),
    padding: float = 0.1,
    reduce: str = "mean",
    planes: tuple[str, ...] = PLANES,
) -> dict[str, Tensor]:
    """Pool point features into R x R cells of each plane; empty cells are zero.

    Args:
        points: (B, N, 3) float positions.
        features: (B, N, C) float per-point features.
        resolution: R.
        reduce: "mean", "max" or "sum".
        planes: which of "xy", "xz", "yz" to build.
    Returns:
        {plane: (B, C, R, R) float}.
    """
    sizes: dict = {}
    _check("points", points, ("B", "N", 3), sizes)
    _check("features", features, ("B", "N", "C"), sizes)
    if reduce not in _REDUCE:
        raise ValueError(f"reduce must be one of {_REDUCE}, got {reduce!r}")
    b, n, c = features.shape
    cells = resolution * resolution
    idx = plane_indices(points, resolution, bounds=bounds, padding=padding)
    out = {}
    for key in planes:
        if reduce == "max":
            index = idx[key][:, :, None].expand(b, n, c)
            plane = features.new_zeros(b, cells, c)
            plane = plane.scatter_reduce(1, index, features, reduce="amax", include_self=False)  # (B, R*R, C)
        else:
            # sum / mean as one index_add over the flattened batch: measured ~4x faster than
            # scatter_reduce(reduce="mean") on CPU, forward and backward
            flat = (idx[key] + cells * torch.arange(b, device=features.device)[:, None]).reshape(-1)
            plane = features.new_zeros(b * cells, c).index_add_(0, flat, features.reshape(b * n, c))
            if reduce == "mean":
                count = torch.bincount(flat, minlength=b * cells).clamp_min_(1).to(features.dtype)
                plane = plane / count[:, None]
            plane = plane.reshape(b, cells, c)
        out[key] = plane.transpose(1, 2).reshape(b, c, resolution, resolution)  # (B, C, R, R)
    return out


def sample_planes(
    planes: dict[str, Tensor], query: Tensor, *, bounds=(-0.5, 0.5), padding: float = 0.1, combine: str = "sum"
) -> Tensor:
    """Bilinearly sample every plane at the query points and combine the planes' features.

    Border padding: queries outside the padded cube read the nearest edge cell. The sampling runs in the wider of
    the plane's and the query's dtypes: bf16 planes (under autocast) are read at fp32 query positions, where a bf16
    grid would round a position near the border by up to 1/128 of the plane's side.

    Args:
        planes: {plane: (B, C, R, R) float}, any non-empty subset of "xy", "xz", "yz".
        query: (B, P, 3) float.
        combine: "sum" over planes (ConvONet decoder input), or "concat" in the order the planes are given,
            which keeps apart what each plane says (a point whose three projections all land on the shape's
            silhouettes is not inside just because the sum is large).
    Returns:
        (B, P, C) float for "sum", (B, P, len(planes) * C) for "concat".
    """
    if combine not in ("sum", "concat"):
        raise ValueError(f"combine must be 'sum' or 'concat', got {combine!r}")
    sizes: dict = {}
    _check_planes(planes, sizes)
    _check("query", query, ("B", "P", 3), sizes)
    u = normalize_coordinates(query, bounds, padding)
    feats = []
    for key, plane in planes.items():
        a, b = _AXES[key]
        grid = (2.0 * torch.stack([u[..., a], u[..., b]], dim=-1) - 1.0)[:, :, None, :]  # (B, P, 1, 2)
        dtype = torch.promote_types(plane.dtype, grid.dtype)  # bf16 planes (autocast) keep fp32 query positions
        feats.append(F.grid_sample(plane.to(dtype), grid.to(dtype), mode="bilinear", padding_mode="border",
                                   align_corners=False))
    out = torch.cat(feats, dim=1) if combine == "concat" else sum(feats[1:], feats[0])  # (B, C', P, 1)
    return out.squeeze(-1).transpose(1, 2)  # (B, P, C')


def local_pool(
    points: Tensor,
    features: Tensor,
    resolution: int,
    *,
    bounds=(-0.5, 0.5),
    padding: float = 0.1,
    reduce: str = "max",
    planes: tuple[str, ...] = PLANES,
) -> Tensor:
    """Scatter features to the planes, then gather each point's own cell back, summed over planes.

    This is ConvONet's ``pool_local``: every point receives the pooled feature of the cells it lies in.

    Args:
        points: (B, N, 3) float.
        features: (B, N, C) float.
        resolution: R.
        reduce: "max" (ConvONet), "mean" or "sum".
    Returns:
        (B, N, C) float.
    """
    pooled = scatter_to_planes(
        points, features, resolution, bounds=bounds, padding=padding, reduce=reduce, planes=planes
    )
    idx = plane_indices(points, resolution, bounds=bounds, padding=padding)
    b, n, c = features.shape
    out = None
    for key in planes:
        flat = pooled[key].reshape(b, c, resolution * resolution)
        g = torch.gather(flat, 2, idx[key][:, None, :].expand(b, c, n))  # (B, C, N)
        out = g if out is None else out + g
    return out.transpose(1, 2)  # (B, N, C)
