"""Time `generation_metrics` (64 vs 64 sequences x 16 frames x 2,048 points by default) against a naive loop.

The naive reference computes every sequence pair separately, frame by frame, with a full `torch.cdist`
matrix and two minima (what a straightforward implementation does). It is timed on a few pairs only and
extrapolated linearly to the S*R + S(S-1)/2 + R(R-1)/2 pairs that `generation_metrics` computes; the
printout says so. Point clouds are random points on randomly stretched, moving ellipsoids (geometry does not
change the cost). Timings depend on load: on shared machines run it when idle.

    python benchmarks/metrics.py [--sequences 64] [--frames 16] [--points 2048] [--device cpu] [--threads 1]
"""

from __future__ import annotations

import argparse
import time

import torch

from fourd.eval.metrics import generation_metrics, pairwise_chamfer


def make_sequences(count: int, frames: int, points: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(count, frames, points, 3, generator=g)
    d = d / d.norm(dim=-1, keepdim=True)  # unit sphere
    axes = 0.2 + 0.3 * torch.rand(count, 1, 1, 3, generator=g)
    motion = 0.05 * torch.randn(count, frames, 1, 3, generator=g).cumsum(dim=1)
    return d * axes + motion  # (S, T, P, 3)


def naive_pair(a: torch.Tensor, b: torch.Tensor) -> float:
    total = 0.0
    for t in range(a.shape[0]):
        d = torch.cdist(a[t], b[t]).square()  # (P, Q)
        total += float(d.min(dim=1).values.mean() + d.min(dim=0).values.mean())
    return total / a.shape[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sequences", type=int, default=64)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--naive-pairs", type=int, default=8, help="pairs the naive loop is timed on")
    ap.add_argument("--device", default=None)
    ap.add_argument("--chunk-size", type=int, default=None)
    ap.add_argument("--max-elements", type=int, default=None)
    ap.add_argument("--tune", action="store_true", help="also time a few chunk settings on 32 pairs")
    ap.add_argument("--threads", type=int, default=None,
                    help="torch CPU threads (1 is much faster than 2 when other jobs share the cores)")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    S = R = args.sequences
    samples = make_sequences(S, args.frames, args.points, seed=0)
    refs = make_sequences(R, args.frames, args.points, seed=1)
    num_pairs = S * R + S * (S - 1) // 2 + R * (R - 1) // 2
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}, device {args.device or 'auto'}")
    print(f"{S} samples vs {R} refs, {args.frames} frames, {args.points} points: {num_pairs} sequence pairs, "
          f"{num_pairs * args.frames} frame pairs")

    if args.tune:
        sub_a, sub_b = samples[:4], refs[:8]
        for chunk, elems in [(1, 2**20), (4, 2**21), (4, 2**22), (16, 2**21), (16, 2**24)]:
            t0 = time.perf_counter()
            pairwise_chamfer(sub_a, sub_b, chunk_size=chunk, max_elements=elems, device=args.device,
                             progress=False)
            dt = time.perf_counter() - t0
            print(f"  tune chunk_size={chunk:3d} max_elements=2**{elems.bit_length() - 1}: "
                  f"{dt / 32 * 1e3:.1f} ms per sequence pair")

    t0 = time.perf_counter()
    naive_vals = [naive_pair(samples[i], refs[i]) for i in range(args.naive_pairs)]
    naive_per_pair = (time.perf_counter() - t0) / args.naive_pairs
    naive_total = naive_per_pair * num_pairs
    print(f"naive per-pair loop: {naive_per_pair * 1e3:.1f} ms per pair, timed on {args.naive_pairs} pairs, "
          f"extrapolated to {num_pairs} pairs: {naive_total:.1f} s (estimate)")

    # check the fast path agrees with the naive numbers on those pairs
    fast = pairwise_chamfer(samples[: args.naive_pairs], refs[: args.naive_pairs], device=args.device,
                            progress=False).diagonal()
    err = max(abs(float(f) - n) / max(abs(n), 1e-12) for f, n in zip(fast, naive_vals))
    print(f"max relative difference fast vs naive on those pairs: {err:.2e}")

    t0 = time.perf_counter()
    out = generation_metrics(samples, refs, normalization="none", chunk_size=args.chunk_size,
                             max_elements=args.max_elements, device=args.device, progress=False)
    dt = time.perf_counter() - t0
    print(f"generation_metrics: {dt:.1f} s ({dt / num_pairs * 1e3:.2f} ms per pair), "
          f"speed-up over the naive loop estimate: {naive_total / dt:.1f}x")
    print(f"  result (random data, normalization='none'): {out}")


if __name__ == "__main__":
    main()
