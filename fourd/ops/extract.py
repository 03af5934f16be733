"""Mesh extraction from a signed distance field: dense and hierarchical (coarse-to-fine) marching cubes.

Grid convention, used by both methods: ``resolution`` is the number of grid *samples* per axis (so there are
``resolution - 1`` cells per axis). Sample ``i`` along an axis lies at ``lo + i * h`` with
``h = (hi - lo) / (resolution - 1)``; the first and last samples lie exactly on the bounds.

The hierarchical method evaluates a coarse grid, then, level by level (halving the spacing each time), only the
points of cells the surface may cross: a cell is refined if its corner values change sign or if ``|sdf - level|``
at its corners is at most ``band`` times the cell diagonal, at the corner farthest from the level (``band_corner=
"farthest"``, the default) or at the nearest one (``"nearest"``, more cautious where the field is steeper than
``band``). ``band`` is a Lipschitz bound of the field: if ``|f(c) - level| > L * diagonal`` at any one corner ``c``,
no point of the cell is within reach of the level, so for a field with Lipschitz constant ``L <= band`` both rules
give the dense mesh and ``"farthest"`` refines fewer cells (for an exact distance, ``band >= 1``; a learned SDF whose
gradient norm exceeds 1 needs more; ``benchmarks/bench_extract.py`` measures a checkpoint's). Points that are never
evaluated take the trilinear upsampling of the coarser level, which keeps the sign of the coarse cell they lie in, so marching cubes sees exactly the dense
values wherever the surface is and the same sign elsewhere: at the same resolution the two methods give the same
mesh. When ``resolution - 1`` is not a multiple of the level stride the hierarchy runs on a grid padded past
``hi`` by less than one coarse cell (those few points lie just outside the bounds) and the finest level is cropped.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from itertools import product
from typing import Callable, Sequence

import numpy as np
import torch

__all__ = ["ExtractionStats", "evaluate_field", "extract_mesh", "grid_points"]

SdfFn = Callable[[torch.Tensor], torch.Tensor]

_PRECISIONS = {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}


@dataclass
class ExtractionStats:
    """Diagnostics of one :func:`extract_mesh` call.

    ``points_evaluated`` counts field points passed to ``sdf_fn`` (padding of the last chunk excluded);
    ``grid_points`` is ``resolution ** 3``, what the dense method evaluates. ``level_points`` lists the points
    evaluated per level, coarsest first (one entry for the dense method), on grids of ``level_resolutions``
    samples per axis (the hierarchy's grids may be padded past ``hi``). ``eval_seconds`` covers field evaluation
    and grid bookkeeping, ``marching_cubes_seconds`` the CPU marching cubes.
    """

    method: str
    resolution: int
    grid_points: int
    points_evaluated: int = 0
    level_points: list[int] = field(default_factory=list)
    level_resolutions: list[int] = field(default_factory=list)
    eval_seconds: float = 0.0
    marching_cubes_seconds: float = 0.0
    total_seconds: float = 0.0

    @property
    def fraction_evaluated(self) -> float:
        """Evaluated points as a fraction of the dense grid."""
        return self.points_evaluated / self.grid_points


def _check_points(points: torch.Tensor, name: str = "points") -> None:
    if not isinstance(points, torch.Tensor):
        raise ValueError(f"{name} must be a torch.Tensor of shape (P, 3), got {type(points).__name__}")
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"{name} must have shape (P, 3), got {tuple(points.shape)}")
    if points.dtype != torch.float32:
        raise ValueError(f"{name} must be float32, got {points.dtype}")


def _autocast_context(precision: str, device: torch.device):
    if precision not in _PRECISIONS:
        raise ValueError(f"precision must be one of {sorted(_PRECISIONS)}, got {precision!r}")
    dtype = _PRECISIONS[precision]
    if dtype is None:
        return torch.autocast(device_type=device.type, enabled=False)
    if dtype is torch.float16 and device.type != "cuda":
        raise ValueError(f"precision='fp16' needs a CUDA device, points are on {device}; use 'bf16' or 'fp32'")
    return torch.autocast(device_type=device.type, dtype=dtype)


def evaluate_field(
    sdf_fn: SdfFn,
    points: torch.Tensor,
    batch_points: int,
    *,
    precision: str = "fp32",
    pad_last: bool = False,
) -> torch.Tensor:
    """Evaluate ``sdf_fn`` on ``points`` in chunks under ``torch.inference_mode``.

    Args:
        sdf_fn: maps a (P, 3) float32 tensor to (P,) (or (P, 1)) values; wrap it in ``torch.compile`` yourself
            if wanted (then ``pad_last=True`` keeps one input shape).
        points: (P, 3) float32, on the device ``sdf_fn`` runs on.
        batch_points: points per call of ``sdf_fn``.
        precision: ``"fp32"``, ``"bf16"`` (autocast; CPU and GPU) or ``"fp16"`` (autocast; CUDA only).
        pad_last: pad the last chunk to ``batch_points`` points (repeating its last point) so that ``sdf_fn``
            only ever sees one shape.

    Returns:
        (P,) float32 on the device of ``points``.

    Raises:
        ValueError: bad shapes or options, a result of the wrong shape, or NaN values.
    """
    _check_points(points)
    if not isinstance(batch_points, int) or batch_points < 1:
        raise ValueError(f"batch_points must be a positive int, got {batch_points!r}")
    context = _autocast_context(precision, points.device)
    num = points.shape[0]
    out = torch.empty(num, dtype=torch.float32, device=points.device)
    with torch.inference_mode(), context:
        for start in range(0, num, batch_points):
            chunk = points[start : start + batch_points]
            size = chunk.shape[0]
            if pad_last and size < batch_points:
                pad = chunk[-1:].expand(batch_points - size, 3)
                chunk = torch.cat([chunk, pad], dim=0)
            values = sdf_fn(chunk)
            if not isinstance(values, torch.Tensor):
                raise ValueError(f"sdf_fn must return a torch.Tensor, got {type(values).__name__}")
            if values.ndim == 2 and values.shape[1] == 1:
                values = values[:, 0]
            if values.shape != (chunk.shape[0],):
                raise ValueError(
                    f"sdf_fn must map (P, 3) points to (P,) values; for input {tuple(chunk.shape)} it returned "
                    f"{tuple(values.shape)}"
                )
            values = values[:size]
            if torch.isnan(values).any():
                bad = int(torch.isnan(values).sum())
                raise ValueError(f"sdf_fn returned {bad} NaN values for points {start}..{start + size - 1}")
            out[start : start + size] = values.float()
    return out


def _bounds_arrays(bounds) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo_raw, hi_raw = bounds
        lo = np.broadcast_to(np.asarray(lo_raw, dtype=np.float64), (3,)).copy()
        hi = np.broadcast_to(np.asarray(hi_raw, dtype=np.float64), (3,)).copy()
    except (TypeError, ValueError) as err:
        raise ValueError(f"bounds must be (lo, hi) with floats or 3-sequences, got {bounds!r}") from err
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi > lo)):
        raise ValueError(f"bounds must satisfy lo < hi on every axis, got {bounds!r}")
    return lo, hi


def _world(index: torch.Tensor, lo: torch.Tensor, spacing: torch.Tensor) -> torch.Tensor:
    """(P, 3) int64 finest-grid indices -> (P, 3) float32 world points (the one formula both methods use)."""
    return lo + index.to(torch.float32) * spacing


def grid_points(
    resolution: int, *, bounds=(-0.5, 0.5), device: torch.device | str | None = None
) -> torch.Tensor:
    """All (resolution ** 3, 3) float32 sample points of the grid, x slowest; mainly for tests and references."""
    if not isinstance(resolution, int) or resolution < 2:
        raise ValueError(f"resolution must be an int >= 2 (samples per axis), got {resolution!r}")
    lo, hi = _bounds_arrays(bounds)
    lo_t, h_t = _grid_tensors(lo, hi, resolution, torch.device(device or "cpu"))
    axis = torch.arange(resolution, device=lo_t.device)
    index = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), dim=-1).reshape(-1, 3)
    return _world(index, lo_t, h_t)


def _grid_tensors(lo: np.ndarray, hi: np.ndarray, resolution: int, device: torch.device):
    spacing = (hi - lo) / (resolution - 1)
    lo_t = torch.tensor(lo, dtype=torch.float32, device=device)
    h_t = torch.tensor(spacing, dtype=torch.float32, device=device)
    return lo_t, h_t


def _infer_device(sdf_fn, device) -> torch.device:
    if device is not None:
        return torch.device(device)
    if isinstance(sdf_fn, torch.nn.Module):
        for p in sdf_fn.parameters():
            return p.device
    return torch.device("cpu")


def _dense_grid(sdf_fn, resolution, lo_t, h_t, batch_points, precision, pad_last, stats) -> torch.Tensor:
    device = lo_t.device
    total = resolution**3
    values = torch.empty(total, dtype=torch.float32, device=device)
    # Index chunks are generated on the fly so the (R^3, 3) point array never exists at once.
    step = max(batch_points, (1 << 20) // batch_points * batch_points)
    for start in range(0, total, step):
        flat = torch.arange(start, min(start + step, total), device=device)
        index = torch.stack(
            (flat // (resolution * resolution), (flat // resolution) % resolution, flat % resolution), dim=1
        )
        values[start : start + flat.shape[0]] = evaluate_field(
            sdf_fn, _world(index, lo_t, h_t), batch_points, precision=precision, pad_last=pad_last
        )
    stats.points_evaluated = total
    stats.level_points = [total]
    stats.level_resolutions = [resolution]
    return values.reshape(resolution, resolution, resolution)


BAND_CORNERS = ("nearest", "farthest")


def _cell_active(grid: torch.Tensor, level: float, threshold: float, band_corner: str) -> torch.Tensor:
    """(n+1)^3 point values -> (n)^3 bool: corner sign change, or |value - level| <= threshold at the corner nearest
    the level (``band_corner="nearest"``) or at the farthest corner (``"farthest"``)."""
    n = grid.shape[0] - 1
    g = grid - level
    corners = [g[a : a + n, b : b + n, c : c + n] for a, b, c in product((0, 1), repeat=3)]
    cmin = corners[0].clone()
    cmax = corners[0].clone()
    reach = corners[0].abs()
    pick = torch.minimum if band_corner == "nearest" else torch.maximum
    for corner in corners[1:]:
        torch.minimum(cmin, corner, out=cmin)
        torch.maximum(cmax, corner, out=cmax)
        pick(reach, corner.abs(), out=reach)
    return ((cmin <= 0) & (cmax >= 0)) | (reach <= threshold)


def _closure_points(cells: torch.Tensor) -> torch.Tensor:
    """(m)^3 bool cells -> (m+1)^3 bool: grid points that are a corner of at least one marked cell."""
    m = cells.shape[0]
    points = torch.zeros((m + 1,) * 3, dtype=torch.bool, device=cells.device)
    for a, b, c in product((0, 1), repeat=3):
        points[a : a + m, b : b + m, c : c + m] |= cells
    return points


def _upsample(grid: torch.Tensor) -> torch.Tensor:
    """(n+1)^3 -> (2n+1)^3 trilinear: even points copy, odd points average their coarse neighbours."""
    size = 2 * (grid.shape[0] - 1) + 1
    return torch.nn.functional.interpolate(
        grid[None, None], size=(size,) * 3, mode="trilinear", align_corners=True
    )[0, 0]


def _hierarchical_grid(
    sdf_fn, resolution, lo_t, h_t, batch_points, precision, pad_last, level, coarse_resolution, band, stats,
    band_corner,
) -> torch.Tensor:
    device = lo_t.device
    cells = resolution - 1
    if resolution <= coarse_resolution:
        levels = 0
    else:
        levels = max(0, round(math.log2(cells / (coarse_resolution - 1))))
    stride = 1 << levels
    coarse_cells = -(-cells // stride)  # ceil: the padded grid has coarse_cells * stride >= cells cells
    cell_diag = float(torch.linalg.vector_norm(h_t.double()))  # finest cell diagonal (world units)

    def evaluate(index_fine: torch.Tensor) -> torch.Tensor:
        return evaluate_field(sdf_fn, _world(index_fine, lo_t, h_t), batch_points, precision=precision,
                              pad_last=pad_last)

    # Coarsest level: every point.
    axis = torch.arange(coarse_cells + 1, device=device) * stride
    index = torch.stack(torch.meshgrid(axis, axis, axis, indexing="ij"), dim=-1).reshape(-1, 3)
    grid = evaluate(index).reshape((coarse_cells + 1,) * 3)
    stats.level_points.append(index.shape[0])
    stats.level_resolutions.append(coarse_cells + 1)
    if levels == 0:
        return grid[:resolution, :resolution, :resolution]
    active = _cell_active(grid, level, band * cell_diag * stride, band_corner)

    for lvl in range(levels - 1, -1, -1):
        step = 1 << lvl
        grid = _upsample(grid)  # (2n+1)^3, filled; exact values overwrite it below
        child_cells = active.repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2)
        need = _closure_points(child_cells)
        need[::2, ::2, ::2] = False  # corners of active parents were evaluated one level up
        if lvl == 0:
            need[resolution:] = False
            need[:, resolution:] = False
            need[:, :, resolution:] = False
        index = torch.nonzero(need)  # (P, 3) row-major, same order as boolean-mask assignment
        if index.shape[0]:
            grid[need] = evaluate(index * step)
        stats.level_points.append(index.shape[0])
        stats.level_resolutions.append(grid.shape[0])
        if lvl > 0:
            active = child_cells & _cell_active(grid, level, band * cell_diag * step, band_corner)
    return grid[:resolution, :resolution, :resolution]


def _marching_cubes(volume: np.ndarray, level: float, lo: np.ndarray, spacing: np.ndarray):
    from skimage.measure import marching_cubes

    if not (volume.min() <= level <= volume.max()) or volume.min() == volume.max():
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)
    # For a negative-inside field skimage's default "descent" gives outward normals (positive volume).
    verts, faces, _, _ = marching_cubes(
        volume, level=level, spacing=tuple(spacing), gradient_direction="descent", allow_degenerate=False
    )
    verts = (verts + lo).astype(np.float32)
    return verts, faces.astype(np.int64)


def extract_mesh(
    sdf_fn: SdfFn,
    resolution: int,
    *,
    method: str = "hierarchical",
    bounds: tuple[float | Sequence[float], float | Sequence[float]] = (-0.5, 0.5),
    batch_points: int = 65_536,
    level: float = 0.0,
    coarse_resolution: int = 33,
    band: float = 1.5,
    band_corner: str = "farthest",
    precision: str = "fp32",
    pad_last: bool = False,
    device: torch.device | str | None = None,
    return_stats: bool = False,
):
    """Extract the ``level`` iso-surface of ``sdf_fn`` with marching cubes.

    Args:
        sdf_fn: maps (P, 3) float32 world points to (P,) values, negative inside (an ``nn.Module`` or any callable).
        resolution: grid samples per axis (>= 2); there are ``resolution - 1`` cells per axis.
        method: ``"hierarchical"`` (coarse-to-fine; same mesh as dense, far fewer field points) or ``"dense"``.
        bounds: ``(lo, hi)``, floats (a cube) or 3-sequences (a box); samples lie on both ends.
        batch_points: points per ``sdf_fn`` call.
        level: iso-value.
        coarse_resolution: about how many samples per axis the coarsest hierarchical level has (>= 2); the number
            of levels is ``round(log2((resolution - 1) / (coarse_resolution - 1)))``.
        band: refinement safety factor, a Lipschitz bound of the field: refine cells whose ``|sdf - level|`` at the
            ``band_corner`` corner is at most ``band`` cell diagonals (cells with a corner sign change always are).
            ``>= 1`` suffices for a true distance; raise it for fields steeper than a distance.
        band_corner: ``"farthest"`` (the default: the test at the corner farthest from the level, the fewest cells;
            the dense mesh while the field's Lipschitz constant is <= band) or ``"nearest"`` (at the corner nearest
            the level: more cells, a margin for fields steeper than ``band``).
        precision: ``"fp32"``, ``"bf16"`` or ``"fp16"`` (CUDA only) autocast for the field evaluation.
        pad_last: pad the last chunk so ``sdf_fn`` sees one shape (for ``torch.compile`` / CUDA graphs).
        device: where points are made; default: the device of ``sdf_fn``'s parameters, else CPU.
        return_stats: also return an :class:`ExtractionStats`.

    Returns:
        ``(vertices (V, 3) float32 numpy in world coordinates, faces (F, 3) int64 numpy)``, faces oriented with
        outward normals for a negative-inside field; ``(0, 3)`` arrays if the field does not cross ``level``.
        With ``return_stats=True``: ``(vertices, faces, stats)``.
    """
    t_start = time.perf_counter()
    if not isinstance(resolution, (int, np.integer)) or isinstance(resolution, bool) or resolution < 2:
        raise ValueError(f"resolution must be an int >= 2 (grid samples per axis), got {resolution!r}")
    resolution = int(resolution)
    if method not in ("hierarchical", "dense"):
        raise ValueError(f"method must be 'hierarchical' or 'dense', got {method!r}")
    if not isinstance(batch_points, int) or batch_points < 1:
        raise ValueError(f"batch_points must be a positive int, got {batch_points!r}")
    if not isinstance(coarse_resolution, int) or coarse_resolution < 2:
        raise ValueError(f"coarse_resolution must be an int >= 2, got {coarse_resolution!r}")
    if not (isinstance(band, (int, float)) and band > 0 and math.isfinite(band)):
        raise ValueError(f"band must be a positive finite float, got {band!r}")
    if band_corner not in BAND_CORNERS:
        raise ValueError(f"band_corner must be one of {BAND_CORNERS}, got {band_corner!r}")
    if not math.isfinite(level):
        raise ValueError(f"level must be finite, got {level!r}")
    if not callable(sdf_fn):
        raise ValueError(f"sdf_fn must be callable, got {type(sdf_fn).__name__}")
    lo, hi = _bounds_arrays(bounds)
    dev = _infer_device(sdf_fn, device)
    _autocast_context(precision, dev)  # validates precision against the device
    lo_t, h_t = _grid_tensors(lo, hi, resolution, dev)
    stats = ExtractionStats(method=method, resolution=resolution, grid_points=resolution**3)

    if method == "dense":
        grid = _dense_grid(sdf_fn, resolution, lo_t, h_t, batch_points, precision, pad_last, stats)
    else:
        grid = _hierarchical_grid(sdf_fn, resolution, lo_t, h_t, batch_points, precision, pad_last,
                                  float(level), coarse_resolution, float(band), stats, band_corner)
        stats.points_evaluated = sum(stats.level_points)
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)
    t_eval = time.perf_counter()
    volume = np.ascontiguousarray(grid.cpu().numpy())
    vertices, faces = _marching_cubes(volume, float(level), lo, (hi - lo) / (resolution - 1))
    t_end = time.perf_counter()
    stats.eval_seconds = t_eval - t_start
    stats.marching_cubes_seconds = t_end - t_eval
    stats.total_seconds = t_end - t_start
    if return_stats:
        return vertices, faces, stats
    return vertices, faces
