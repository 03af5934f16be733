"""Time `generation_metrics` per frame pair against a plain scipy kd-tree loop, side by side in one run.

The baseline is the simplest exact method: for each frame pair, build a `scipy.spatial.cKDTree` on both clouds
and query both ways (float64). It is timed on ``--baseline-pairs`` frame pairs before and again after the timed
`generation_metrics` call (the mean of the two is used, so load drift on a shared machine hits both sides);
`generation_metrics` itself runs end to end on S vs S sequences (S*S + 2 * S(S-1)/2 sequence pairs, each of T
frame pairs, normalisation and preparation included). The ``matmul`` backend (the previous default, and the
CUDA path) is timed on a slice and reported per frame pair too. Then the scaling of the default backend with
sequences, frames and points (smaller runs, per frame pair). Point clouds are random points on randomly
stretched, moving ellipsoids.

    python benchmarks/metrics.py [--sequences 64] [--frames 16] [--points 2048] [--threads 2] [--device cpu]
        [--backend auto] [--no-scaling]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from fourd.eval.metrics import generation_metrics, pairwise_chamfer


def make_sequences(count: int, frames: int, points: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(count, frames, points, 3, generator=g)
    d = d / d.norm(dim=-1, keepdim=True)  # unit sphere
    axes = 0.2 + 0.3 * torch.rand(count, 1, 1, 3, generator=g)
    motion = 0.05 * torch.randn(count, frames, 1, 3, generator=g).cumsum(dim=1)
    return d * axes + motion  # (S, T, P, 3)


def kdtree_loop(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """x (M, P, 3), y (M, Q, 3) -> (M,) CD, one pair at a time: build both trees, query both ways."""
    from scipy.spatial import cKDTree

    return np.array([(cKDTree(b).query(a)[0] ** 2).mean() + (cKDTree(a).query(b)[0] ** 2).mean()
                     for a, b in zip(x, y)])


def frame_pairs(sequences: int, frames: int) -> int:
    return (sequences * sequences + 2 * (sequences * (sequences - 1) // 2)) * frames


def time_metrics(samples, refs, **kw) -> float:
    t0 = time.perf_counter()
    generation_metrics(samples, refs, normalization="none", progress=False, **kw)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=64)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--baseline-pairs", type=int, default=128, help="frame pairs the kd-tree loop is timed on")
    ap.add_argument("--matmul-sequences", type=int, default=4, help="S of the matmul slice (0 skips it)")
    ap.add_argument("--device", default=None, help="device of generation_metrics (cuda: matmul on the GPU)")
    ap.add_argument("--backend", default="auto", help="auto | kdtree | matmul")
    ap.add_argument("--threads", type=int, default=None, help="torch and numba threads")
    ap.add_argument("--no-scaling", action="store_true", help="skip the scaling runs")
    args = ap.parse_args()
    if args.threads:
        import numba

        torch.set_num_threads(args.threads)
        numba.set_num_threads(args.threads)
    S, T, P = args.sequences, args.frames, args.points
    samples = make_sequences(S, T, P, seed=0)
    refs = make_sequences(S, T, P, seed=1)
    n_fp = frame_pairs(S, T)
    import numba

    print(f"torch {torch.__version__}, numba {numba.__version__}, threads torch {torch.get_num_threads()} / numba "
          f"{numba.get_num_threads()}, device {args.device or 'auto'}, backend {args.backend}")
    print(f"{S} samples vs {S} refs, {T} frames, {P} points: {n_fp} frame pairs")

    m = min(args.baseline_pairs, S * T)
    bx = samples.reshape(-1, P, 3)[:m].double().numpy()
    by = refs.reshape(-1, P, 3)[:m].double().numpy()
    # warm up: numba compile / cache load, scipy import
    generation_metrics(samples[:2, :2], refs[:2, :2], progress=False, device=args.device, backend=args.backend)
    kdtree_loop(bx[:2], by[:2])

    t0 = time.perf_counter()
    base_vals = kdtree_loop(bx, by)
    base_before = (time.perf_counter() - t0) / m
    dt = time_metrics(samples, refs, device=args.device, backend=args.backend)
    t0 = time.perf_counter()
    kdtree_loop(bx, by)
    base_after = (time.perf_counter() - t0) / m
    base = 0.5 * (base_before + base_after)
    ours = dt / n_fp
    print(f"scipy kd-tree loop:   {base * 1e3:.3f} ms per frame pair (before {base_before * 1e3:.3f}, after "
          f"{base_after * 1e3:.3f}; {m} frame pairs each)")
    print(f"generation_metrics:   {ours * 1e3:.4f} ms per frame pair ({dt:.1f} s for all {n_fp})")
    print(f"RATIO kd-tree loop / generation_metrics per frame pair: {base / ours:.1f}x "
          f"(aim: >= 20x); the loop would take {base * n_fp:.0f} s")

    # exactness on the baseline's pairs: (sample s, frame t) vs (ref s, frame t)
    k = min(m, 64)
    got = pairwise_chamfer(samples.reshape(-1, 1, P, 3)[:k], refs.reshape(-1, 1, P, 3)[:k], progress=False,
                           device=args.device, backend=args.backend).diagonal().numpy()
    print(f"max relative difference vs the kd-tree loop on {k} frame pairs: "
          f"{np.max(np.abs(got - base_vals[:k]) / base_vals[:k]):.1e}")

    if args.matmul_sequences:
        s = min(args.matmul_sequences, S)
        t_mm = time_metrics(samples[:s], refs[:s], device=args.device, backend="matmul")
        mm = t_mm / frame_pairs(s, T)
        print(f"matmul backend:       {mm * 1e3:.3f} ms per frame pair (timed on {s} vs {s}); "
              f"kd-tree loop / matmul {base / mm:.1f}x, matmul / generation_metrics {mm / ours:.1f}x")

    if args.no_scaling:
        return
    print("scaling of generation_metrics (ms per frame pair; total s):")
    for s, t, p in [(8, T, P), (16, T, P), (32, T, P), (16, 4, P), (16, 8, P),
                    (16, T, 512), (16, T, 1024), (16, T, 4096)]:
        a, b = make_sequences(s, t, p, seed=2), make_sequences(s, t, p, seed=3)
        d = time_metrics(a, b, device=args.device, backend=args.backend)
        print(f"  S={s:3d} T={t:3d} P={p:5d}: {d / frame_pairs(s, t) * 1e3:.4f} ms ({d:.2f} s)")


if __name__ == "__main__":
    main()
