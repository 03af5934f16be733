"""Exact Chamfer prototypes for the generation metrics, beside what the package now uses.

Measures, per frame pair (2,048 vs 2,048 points), the tiled matmul (`fourd.eval.metrics._frame_pair_chamfer`, the
``matmul`` backend) against exact alternatives, checks they agree, and extrapolates to the 64 vs 64 x 16-frame job
(S*R + S(S-1)/2 + R(R-1)/2 = 8,128 sequence pairs = 130,048 frame pairs):

* ``tiles``: the matmul code with smaller tiles (``max_elements``) that stay in the 2 MiB L2 cache;
* ``kdtree``: scipy cKDTree per cloud (float64), two queries per frame pair;
* ``blocks``: box-pruned Morton blocks in torch (exact). Each cloud is sorted along a Morton curve and cut into
  blocks of ``b`` points with axis-aligned boxes. For x-block i an upper bound U_i on every point's nearest squared
  distance comes from the y-block nearest by centre; only y-blocks whose box-to-box squared distance is <= U_i can
  hold a nearest neighbour, so only those are compared (padded to the largest candidate count of the batch);
* ``kd leaves (package)``: the same pruning compiled with numba on balanced kd leaves, `fourd.ops.chamfer` (the
  ``kdtree`` backend of the package; clouds prepared once, outside the timing, as the metrics do). Its leaf size
  is chosen with ``--leaf``. Variants tried while building it and measured slower on this machine: per-point box
  tests with compaction, 8-point x sub-blocks inside 32-point leaves, both directions from one block (the column
  minimum does not vectorise), Morton instead of kd leaves.

    python benchmarks/chamfer_prototypes.py [--pairs 32] [--threads 1] [--block 64] [--leaf 32]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from metrics import make_sequences  # noqa: E402

from fourd.eval.metrics import _frame_pair_chamfer  # noqa: E402

FRAME_PAIRS_64 = (64 * 64 + 2 * 64 * 63 // 2) * 16


def _spread_bits(n: torch.Tensor) -> torch.Tensor:
    n = n & 0x3FF
    n = (n | (n << 16)) & 0x030000FF
    n = (n | (n << 8)) & 0x0300F00F
    n = (n | (n << 4)) & 0x030C30C3
    return (n | (n << 2)) & 0x09249249


def morton_sort(x: torch.Tensor) -> torch.Tensor:
    """x (M, P, 3) -> the same clouds, points reordered along a Morton curve of each cloud's box."""
    lo = x.amin(dim=1, keepdim=True)
    hi = x.amax(dim=1, keepdim=True)
    q = ((x - lo) / (hi - lo).clamp_min(1e-12) * 1023).long()  # (M, P, 3) in [0, 1023]
    code = _spread_bits(q[..., 0]) | (_spread_bits(q[..., 1]) << 1) | (_spread_bits(q[..., 2]) << 2)
    order = code.argsort(dim=1)
    return torch.gather(x, 1, order[..., None].expand_as(x))


def _augment(x: torch.Tensor, y: torch.Tensor):
    """|x|^2 + |y|^2 - 2 x.y as one matmul: x (..., P, 3) -> (..., P, 5); y (..., Q, 3) -> (..., 5, Q)."""
    xa = torch.cat([x, (x * x).sum(-1, keepdim=True), torch.ones_like(x[..., :1])], -1)
    ya = torch.cat([-2.0 * y, torch.ones_like(y[..., :1]), (y * y).sum(-1, keepdim=True)], -1)
    return xa, ya.transpose(-1, -2)


def _directed_blocks(xb: torch.Tensor, yb: torch.Tensor, *, slack: float = 1e-5) -> torch.Tensor:
    """Mean over x of min_y |x - y|^2 for block-sorted clouds xb (M, nx, b, 3), yb (M, ny, b, 3) -> (M,)."""
    M, nx, b, _ = xb.shape
    ny = yb.shape[1]
    xlo, xhi = xb.amin(2), xb.amax(2)  # (M, nx, 3)
    ylo, yhi = yb.amin(2), yb.amax(2)  # (M, ny, 3)
    gap = torch.maximum(ylo[:, None] - xhi[:, :, None], xlo[:, :, None] - yhi[:, None]).clamp_min(0)
    lower = gap.square().sum(-1)  # (M, nx, ny) box-to-box squared distance
    centre = ((xlo + xhi)[:, :, None] - (ylo + yhi)[:, None]).square().sum(-1)  # (M, nx, ny) (x4)
    first = centre.argmin(dim=2)  # (M, nx) the y-block nearest by centre
    ar = torch.arange(M)[:, None]
    y0 = yb[ar, first]  # (M, nx, b, 3)
    xa, y0a = _augment(xb, y0)
    upper = (xa @ y0a).amin(-1).clamp_min(0).amax(-1)  # (M, nx) bound on each block's nearest distances
    cand = lower <= upper[..., None] * (1 + slack) + 1e-12  # (M, nx, ny); includes `first`
    k = int(cand.sum(-1).max())
    # candidate block indices first (stable sort puts True first), padded with `first`-equivalents
    idx = torch.sort(cand.to(torch.int8), dim=2, descending=True, stable=True).indices[..., :k]  # (M, nx, k)
    ok = torch.gather(cand, 2, idx)
    idx = torch.where(ok, idx, first[..., None])
    yc = yb[ar[..., None], idx].reshape(M, nx, k * b, 3)  # (M, nx, k*b, 3)
    xa, yca = _augment(xb, yc)
    d = (xa @ yca).amin(-1).clamp_min(0)  # (M, nx, b)
    return d.mean(dim=(1, 2))


def blocks_chamfer(x: torch.Tensor, y: torch.Tensor, *, block: int = 64) -> torch.Tensor:
    """Exact PointFlow CD of x (M, P, 3), y (M, Q, 3) with P, Q multiples of ``block`` -> (M,)."""
    origin = y.mean(dim=1, keepdim=True)
    x, y = morton_sort(x - origin), morton_sort(y - origin)
    M, P, _ = x.shape
    Q = y.shape[1]
    xb, yb = x.reshape(M, P // block, block, 3), y.reshape(M, Q // block, block, 3)
    return _directed_blocks(xb, yb) + _directed_blocks(yb, xb)


def kdtree_chamfer(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    from scipy.spatial import cKDTree

    xs, ys = x.double().numpy(), y.double().numpy()
    out = [(cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean() for a, b in zip(xs, ys)]
    return torch.tensor(out, dtype=torch.float64)


def timed(fn, *args, **kw):
    t0 = time.perf_counter()
    out = fn(*args, **kw)
    return out, time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--pairs", type=int, default=32, help="frame pairs timed")
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--block", type=int, default=64)
    ap.add_argument("--batch", type=int, default=8, help="frame pairs per blocks_chamfer call")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--leaf", type=int, default=32, help="kd leaf size of the package's kernel")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    n = args.pairs
    # frame pairs of (sample, reference) sequences, as in the benchmark; same-frame clouds overlap heavily
    x = make_sequences(n, 1, args.points, seed=0)[:, 0]
    y = make_sequences(n, 1, args.points, seed=1)[:, 0]
    exact = kdtree_chamfer(x, y)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, {n} frame pairs of {args.points} points; "
          f"times in ms per frame pair, then extrapolated to the 64 vs 64 x 16 job ({FRAME_PAIRS_64} frame pairs)")

    def report(name, vals, dt):
        err = float(((vals.double() - exact).abs() / exact).max())
        print(f"  {name:28s} {dt / n * 1e3:7.2f} ms  -> {dt / n * FRAME_PAIRS_64:7.0f} s   max rel err {err:.1e}")
        return dt

    _frame_pair_chamfer(x[:2], y[:2], 2**21)
    base = report("matmul (2**21 tiles)", *timed(_frame_pair_chamfer, x, y, 2**21))
    report("matmul, 2**17 tiles", *timed(_frame_pair_chamfer, x, y, 2**17))
    report("kdtree (float64)", *timed(kdtree_chamfer, x, y))
    blocks_chamfer(x[:2], y[:2], block=args.block)

    def run_blocks(dtype):
        return torch.cat([blocks_chamfer(x[i:i + args.batch].to(dtype), y[i:i + args.batch].to(dtype),
                                         block=args.block) for i in range(0, n, args.batch)])

    dt32 = report(f"blocks of {args.block} (float32)", *timed(run_blocks, torch.float32))
    report(f"blocks of {args.block} (float64)", *timed(run_blocks, torch.float64))
    print(f"speed-up of blocks (float32) over the matmul code: {base / dt32:.1f}x")

    import numpy as np

    from fourd.ops.chamfer import chamfer_pairs, prepare_clouds

    px, py = prepare_clouds(x.numpy(), leaf=args.leaf), prepare_clouds(y.numpy(), leaf=args.leaf)
    idx = np.arange(n)
    chamfer_pairs(px, py, idx[:1], idx[:1])  # compile / load the cache
    vals, dt_kd = timed(chamfer_pairs, px, py, idx, idx)
    report(f"kd leaves of {args.leaf} (package)", torch.from_numpy(vals), dt_kd)
    print(f"speed-up of the package's kd leaves over the matmul code: {base / dt_kd:.1f}x")


if __name__ == "__main__":
    main()
