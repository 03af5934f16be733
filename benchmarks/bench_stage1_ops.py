"""Timings of the stage-1 ops and networks at paper sizes (prints; not a test).

    python benchmarks/bench_stage1_ops.py [--threads 2] [--repeats 3]
"""

from __future__ import annotations

import argparse

import torch

from fourd.nn import DeformationNet, SDFNet, count_parameters
from fourd.ops.lbs import skin
from fourd.ops.triplane import sample_planes, scatter_to_planes
from _timing import figure, machine, timeit  # noqa: E402  (benchmarks/ is the script folder)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch", type=int, default=4)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    b, t, n, k, p, r, c = args.batch, 16, 4096, 40, 16384, 64, 128
    g = torch.Generator().manual_seed(0)
    v = torch.rand(b, n, 3, generator=g) - 0.5
    w = torch.softmax(torch.randn(b, n, k, generator=g), -1)
    ctr = torch.rand(b, k, 3, generator=g) - 0.5
    tr = torch.cat([torch.randn(b, t, k, 3, generator=g) * 0.1, torch.randn(b, t, k, 4, generator=g)], -1)
    print(f"machine: {machine()}; B={b} T={t} N={n} K={k}", flush=True)
    for method in ("lbs", "dqs"):
        s = timeit(lambda: skin(v, w, ctr, tr, method=method), args.repeats)
        figure(f"skin[{method}] (B={b}, T={t}, N={n}, K={k})", s * 1e3, "ms",
               f"{b * t * n / s / 1e6:.1f} M vertex-frames/s")
    f = torch.randn(b, n, c, generator=g)
    for reduce in ("mean", "max"):
        s = timeit(lambda: scatter_to_planes(v, f, r, reduce=reduce), args.repeats)
        figure(f"scatter_to_planes[{reduce}] (B={b}, N={n}, C={c}, R={r})", s * 1e3, "ms")
    planes = scatter_to_planes(v, f, r)
    q = torch.rand(b, p, 3, generator=g) - 0.5
    s = timeit(lambda: sample_planes(planes, q), args.repeats)
    figure(f"sample_planes (B={b}, P={p}, C={c}, R={r})", s * 1e3, "ms")

    sdf, deform = SDFNet(), DeformationNet()
    figure("SDFNet parameters", f"{count_parameters(sdf):,}")
    figure("DeformationNet parameters", f"{count_parameters(deform):,}")
    q = torch.rand(b, 8192, 3, generator=g) - 0.5

    def sdf_step():
        sdf(v, q)["sdf"].abs().mean().backward()

    s = timeit(sdf_step, 1)
    figure(f"SDFNet forward + backward (B={b}, N={n}, P=8192)", s, "s")
    seq = v[:, None] + 0.01 * torch.randn(b, t, n, 3, generator=g)
    times = torch.linspace(0, 1, t).expand(b, t)

    def def_step():
        out = deform(seq, times)
        (out["vertices"] - seq).norm(dim=-1).mean().backward()

    s = timeit(def_step, 1)
    figure(f"DeformationNet forward + backward (B={b}, T={t}, N={n})", s, "s")


if __name__ == "__main__":
    main()
