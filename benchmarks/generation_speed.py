"""Generation speed: one extraction + skinning (ours) vs one extraction per frame (baseline); dense vs
hierarchical marching cubes; field-evaluation FLOP/s vs this machine's matmul rate; bf16 error.

Networks are paper-sized (``fourd.nn.shape.SDFNet`` defaults: tri-plane C=128, a 9-layer 512-wide SDF MLP on
concat(x, feature)) with random weights; the SDF is a sphere plus a scaled network output, so it has a surface and
costs exactly one network evaluation per point. The per-frame baseline is the same MLP on concat(x, t, feature),
extracted with the same (hierarchical) method every frame.

Some numbers are *estimates*, always labelled so: the baseline is timed on ``--baseline-frames`` frames and
multiplied up to T; dense extraction above ``--dense-max`` samples per axis is timed on a subset of the grid and
extrapolated (plus the measured marching-cubes time).

    python benchmarks/generation_speed.py --quick          # smoke run, seconds
    python benchmarks/generation_speed.py                  # 128 and 256, T=16 (and 64), ~5-10 min on 2 cores
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import figure, machine  # noqa: E402  (benchmarks/ is the script folder)

from fourd.ops.extract import evaluate_field, extract_mesh, grid_points  # noqa: E402
from fourd.ops.lbs import linear_blend_skinning  # noqa: E402
from fourd.ops.triplane import sample_planes  # noqa: E402


def parse_args():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--resolutions", type=int, nargs="+", default=[128, 256], help="grid samples per axis")
    p.add_argument("--frames", type=int, nargs="+", default=[16, 64], help="sequence lengths T")
    p.add_argument("--precision", default="fp32", choices=["fp32", "bf16", "fp16"])
    p.add_argument("--compile", action="store_true", help="torch.compile the field (chunks padded to one shape)")
    p.add_argument("--quick", action="store_true", help="small networks and grids, for smoke runs")
    p.add_argument("--parts", type=int, default=40, help="K, number of parts")
    p.add_argument("--batch-points", type=int, default=65_536)
    p.add_argument("--coarse-resolution", type=int, default=33)
    p.add_argument("--band", type=float, default=1.5)
    p.add_argument("--band-corner", default="nearest", choices=["nearest", "farthest"],
                   help="extract_mesh's band test (fourd.ops.extract; benchmarks/bench_extract.py compares them)")
    p.add_argument("--baseline-frames", type=int, default=1, help="frames the per-frame baseline really runs")
    p.add_argument("--baseline-max", type=int, default=128,
                   help="run baseline frames up to this resolution; above, estimate from timed points")
    p.add_argument("--dense-max", type=int, default=0, help="run dense fully up to this resolution, else estimate")
    p.add_argument("--sample-points", type=int, default=65_536, help="points timed for estimates")
    p.add_argument("--precision-res", type=int, default=128, help="resolution of the bf16-vs-fp32 comparison")
    p.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    p.add_argument("--seed", type=int, default=0)
    return p.parse_args()


# ------------------------------------------------------------------------------------------ models
def build_fields(args, device):
    """Return (sdf_fn (P,3)->(P,), field4d(t) -> sdf_fn, flops/point 3d, flops/point 4d, raw_fn, scale).

    ``raw_fn`` is the bare network output (P,3)->(P,); ``sdf_fn = sphere + scale * (raw_fn - mean)``.
    """
    from fourd.nn.shape import SDFDecoder, SDFNet

    torch.manual_seed(args.seed)
    if args.quick:
        net = SDFNet(latent_dim=32, plane_channels=16, plane_resolution=16, encoder_hidden=16, encoder_blocks=1,
                     encoder_unet=False, ae_channels=[16, 16], decoder_layers=4, decoder_hidden=64)
    else:
        net = SDFNet()  # paper sizes
    net = net.to(device).eval()
    decoder3 = net.decoder
    c = decoder3.in_dim - 3
    decoder4 = SDFDecoder(4 + c, hidden_dim=decoder3.layers[0].out_features, num_layers=len(decoder3.layers))
    decoder4 = decoder4.to(device).eval()
    with torch.inference_mode():
        planes = net.decode_planes(torch.randn(1, net.latent_dim, device=device))
        probe = torch.rand(1, 4096, 3, device=device) - 0.5
        raw3 = net.sdf(planes, probe)
        raw4 = decoder4(torch.cat([probe, torch.zeros_like(probe[..., :1]), sample_planes(planes, probe)], -1))
    # Scale the network so it wobbles a radius-0.3 sphere by about 0.02 (std) and has a surface.
    s3 = 0.02 / max(float(raw3.std()), 1e-6)
    s4 = 0.02 / max(float(raw4.std()), 1e-6)
    m3 = float(raw3.mean())
    m4 = float(raw4.mean())

    def sdf3(p):
        q = p[None]
        return (net.sdf(planes, q)[0] - m3) * s3 + p.norm(dim=1) - 0.3

    def raw(p):
        return net.sdf(planes, p[None])[0]

    def field4d(t):
        def sdf4(p):
            q = p[None]
            tt = torch.full_like(q[..., :1], t)
            out = decoder4(torch.cat([q, tt, sample_planes(planes, q, bounds=net.bounds, padding=net.padding)], -1))
            return (out[0, :, 0] - m4) * s4 + p.norm(dim=1) - 0.3
        return sdf4

    def flops(module):
        return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, torch.nn.Linear))

    return sdf3, field4d, flops(decoder3), flops(decoder4), raw, s3


def maybe_compile(fn, args):
    return torch.compile(fn, dynamic=False) if args.compile else fn


# ------------------------------------------------------------------------------------------ helpers
def sync(device):
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def matmul_rate(device, dtype, size):
    a = torch.randn(size, size, device=device, dtype=dtype)
    b = torch.randn(size, size, device=device, dtype=dtype)
    torch.mm(a, b)
    sync(device)
    reps, start = 0, time.perf_counter()
    while reps < 3 or time.perf_counter() - start < 1.0:
        torch.mm(a, b)
        reps += 1
    sync(device)
    return 2 * size**3 * reps / (time.perf_counter() - start)


def mlp_layer_rate(device, dtype, points, width):
    """FLOP/s of one (P, width) @ (width, width) linear layer: the MLP's own shape."""
    x = torch.randn(points, width, device=device, dtype=dtype)
    w = torch.randn(width, width, device=device, dtype=dtype)
    x @ w
    sync(device)
    reps, start = 0, time.perf_counter()
    while reps < 3 or time.perf_counter() - start < 1.0:
        x @ w
        reps += 1
    sync(device)
    return 2 * points * width * width * reps / (time.perf_counter() - start)


def extract(fn, res, args, method="hierarchical", precision=None, band_corner=None):
    sync(args.device)
    start = time.perf_counter()
    v, f, st = extract_mesh(fn, res, method=method, batch_points=args.batch_points,
                            coarse_resolution=args.coarse_resolution, band=args.band,
                            band_corner=band_corner or args.band_corner,
                            precision=precision or args.precision, pad_last=args.compile, device=args.device,
                            return_stats=True)
    sync(args.device)
    return v, f, st, time.perf_counter() - start


def random_skinning(vertices, parts, frames, gen, device):
    """Random-ish skinning inputs: softmax weights over K parts, centres on the mesh, small rigid motions."""
    n = vertices.shape[0]
    v = torch.as_tensor(vertices, device=device)[None]  # (1, N, 3)
    centers = v[:, torch.randint(0, n, (parts,), generator=gen)]  # (1, K, 3)
    weights = torch.softmax(-torch.cdist(v, centers) / 0.05, dim=-1)  # (1, N, K)
    trans = 0.05 * torch.randn(1, frames, parts, 3, generator=gen)
    quat = torch.cat([torch.ones(1, frames, parts, 1), 0.1 * torch.randn(1, frames, parts, 3, generator=gen)], -1)
    quat = quat / quat.norm(dim=-1, keepdim=True)
    return v, weights, centers, torch.cat([trans, quat], -1).to(device)  # (1, T, K, 7)


def skin_time(vertices, args, frames, gen):
    v, w, c, tr = random_skinning(vertices, args.parts, frames, gen, args.device)
    sync(args.device)
    start = time.perf_counter()
    with torch.inference_mode():
        out = linear_blend_skinning(v, w, c, tr)  # (1, T, N, 3)
    sync(args.device)
    return time.perf_counter() - start, out


def hausdorff(a, b):
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    return float(max(cKDTree(a).query(b)[0].max(), cKDTree(b).query(a)[0].max()))


def verdict(ok):
    return "MET" if ok else "MISSED"


# ------------------------------------------------------------------------------------------ main
def main():
    args = parse_args()
    if args.quick:
        args.resolutions = [r for r in args.resolutions if r <= 48] or [32, 48]
        args.frames = sorted({max(1, f // 4) for f in args.frames})
        args.dense_max = args.baseline_max = min(args.resolutions)  # exercise both measured and estimated paths
        args.batch_points = min(args.batch_points, 16_384)
        args.coarse_resolution = min(args.coarse_resolution, 9)
    device = args.device
    gen = torch.Generator().manual_seed(args.seed)

    def fig(name, value, unit="", note="", **kw):
        return figure(name, value, unit, note, device=device, **kw)

    print(f"machine: {machine(device)}; device={device} precision={args.precision} compile={args.compile} "
          f"quick={args.quick}", flush=True)
    mm_size = 1024 if args.quick else 4096
    fp32_rate = matmul_rate(device, torch.float32, mm_size)
    bf16_rate = matmul_rate(device, torch.bfloat16, mm_size)
    fig(f"matmul {mm_size}^2, fp32", fp32_rate / 1e9, "GFLOP/s")
    fig(f"matmul {mm_size}^2, bf16", bf16_rate / 1e9, "GFLOP/s", f"{bf16_rate / fp32_rate:.1f}x fp32")

    sdf3, field4d, flops3, flops4, raw3, scale3 = build_fields(args, device)
    width = 64 if args.quick else 512
    layer_rate = mlp_layer_rate(device, torch.float32, args.batch_points, width)
    fig(f"MLP-shaped layer ({args.batch_points}x{width} @ {width}x{width}), fp32", layer_rate / 1e9, "GFLOP/s")
    fig("field FLOPs per point (Linear layers), ours", flops3 / 1e6, "MFLOP")
    fig("field FLOPs per point (Linear layers), per-frame baseline", flops4 / 1e6, "MFLOP")
    sdf3 = maybe_compile(sdf3, args)
    if args.compile:
        t0 = time.perf_counter()
        evaluate_field(sdf3, torch.rand(args.batch_points, 3, device=device) - 0.5, args.batch_points,
                       precision=args.precision, pad_last=True)
        fig("torch.compile + first call", time.perf_counter() - t0, "s")
    else:
        evaluate_field(sdf3, torch.rand(4096, 3, device=device) - 0.5, 4096, precision=args.precision)  # warm-up
    extract(sdf3, 17, args)  # warm-up of the grid code paths

    results = {}
    for res in args.resolutions:
        at = f"[{res}^3]"
        v, f, st, t_hier = extract(sdf3, res, args)
        rate = st.points_evaluated / st.eval_seconds
        fig(f"hierarchical extraction {at}", t_hier, "s",
            f"{len(v):,} vertices, {len(f):,} faces; marching cubes {st.marching_cubes_seconds:.2f} s")
        fig(f"hierarchical points evaluated {at}", 100 * st.fraction_evaluated, "% of the grid",
            f"{st.points_evaluated:,}; per level {st.level_points} at {st.level_resolutions}")
        fig(f"hierarchical field rate {at}", rate * flops3 / 1e9, "GFLOP/s",
            f"{rate / 1e3:.1f}k points/s; {100 * rate * flops3 / fp32_rate:.0f}% of the fp32 square matmul, "
            f"{100 * rate * flops3 / layer_rate:.0f}% of the MLP-shaped layer")

        # Dense: full run if small enough, else a timed subset extrapolated.
        if res <= args.dense_max:
            vd, fd, std, t_dense = extract(sdf3, res, args, method="dense")
            dense_note = "measured"
            fig(f"dense extraction {at}", t_dense, "s", f"measured, {std.points_evaluated:,} points")
            fig(f"hierarchical vs dense, mesh Hausdorff {at}", hausdorff(v, vd) * (res - 1), "voxels",
                f"faces {len(f):,} vs {len(fd):,}")
        else:
            pts = grid_points(res, device=device)
            pick = torch.randperm(pts.shape[0], generator=gen)[: args.sample_points].sort().values.to(device)
            sub = pts[pick]
            del pts
            sync(device)
            t0 = time.perf_counter()
            evaluate_field(sdf3, sub, args.batch_points, precision=args.precision, pad_last=args.compile)
            sync(device)
            dense_rate = sub.shape[0] / (time.perf_counter() - t0)
            t_dense = res**3 / dense_rate + st.marching_cubes_seconds
            dense_note = f"ESTIMATED from {sub.shape[0]:,} timed points"
            fig(f"dense extraction {at}", t_dense, "s",
                f"{dense_note} ({dense_rate / 1e3:.1f}k points/s) + the measured marching-cubes time")
        speedup = t_dense / t_hier
        fig(f"hierarchical speed-up over dense {at}", speedup, "x", dense_note)

        # Ours (one extraction + LBS per frame) vs per-frame baseline, for each T.
        if res <= args.baseline_max:
            frame_times = []
            for i in range(args.baseline_frames):
                t = (i + 0.5) / args.baseline_frames
                _, _, _, tb = extract(maybe_compile(field4d(t), args), res, args)
                frame_times.append(tb)
            per_frame = float(np.mean(frame_times))
            base_note = f"{len(frame_times)} measured frame(s)"
            fig(f"per-frame baseline, one frame {at}", per_frame, "s", f"mean of {base_note}")
        else:
            # Same surface, same extraction: points evaluated as for ours, at the 4D field's timed rate.
            sub = torch.rand(args.sample_points, 3, generator=gen).to(device) - 0.5
            fn4 = maybe_compile(field4d(0.5), args)
            evaluate_field(fn4, sub[:4096], args.batch_points, precision=args.precision, pad_last=args.compile)
            sync(device)
            t0 = time.perf_counter()
            evaluate_field(fn4, sub, args.batch_points, precision=args.precision, pad_last=args.compile)
            sync(device)
            rate4 = sub.shape[0] / (time.perf_counter() - t0)
            per_frame = st.points_evaluated / rate4 + (t_hier - st.eval_seconds) + st.marching_cubes_seconds
            base_note = f"per-frame time ESTIMATED from {sub.shape[0]:,} timed points"
            fig(f"per-frame baseline, one frame {at}", per_frame, "s",
                f"{base_note}, {rate4 / 1e3:.1f}k points/s, {st.points_evaluated:,} points per frame")
        rows = {}
        for frames in args.frames:
            t_skin, _ = skin_time(v, args, frames, gen)
            ours = t_hier + t_skin
            base = per_frame * frames
            rows[frames] = (ours, base)
            fig(f"ours, T={frames} {at}", ours, "s",
                f"extraction {t_hier:.2f} s + LBS {t_skin * 1e3:.1f} ms, K={args.parts}")
            fig(f"per-frame baseline, T={frames} {at}", base, "s", f"ESTIMATED: {base_note} x {frames}")
            fig(f"speed-up of ours over per-frame, T={frames} {at}", base / ours, "x")
        results[res] = dict(hier=t_hier, dense=t_dense, dense_note=dense_note, st=st, rate=rate, rows=rows,
                            mesh=(v, f), speedup=speedup)

    # Growth.
    res_sorted = sorted(results)
    for a, b in zip(res_sorted, res_sorted[1:]):
        ra, rb = results[a], results[b]
        fig(f"growth {a} -> {b}, hierarchical time", rb["hier"] / ra["hier"], "x",
            f"points x{rb['st'].points_evaluated / ra['st'].points_evaluated:.1f}, dense grid x{(b / a) ** 3:.1f}, "
            f"dense time x{rb['dense'] / ra['dense']:.1f}")
    frames_sorted = sorted(args.frames)
    for res in res_sorted:
        rows = results[res]["rows"]
        for a, b in zip(frames_sorted, frames_sorted[1:]):
            fig(f"growth T {a} -> {b}, ours [{res}^3]", rows[b][0] / rows[a][0], "x",
                f"baseline x{rows[b][1] / rows[a][1]:.1f}")

    # bf16 vs fp32 on the largest resolution.
    res = args.precision_res if args.precision_res in results else res_sorted[0]
    at = f"[{res}^3]"
    v32, f32 = results[res]["mesh"]
    other = "bf16" if args.precision == "fp32" else "fp32"
    vlo, flo, stlo, tlo = extract(sdf3, res, args, precision=other)
    probe = torch.cat([torch.as_tensor(v32[:: max(1, len(v32) // 20000)], device=device),
                       torch.rand(20000, 3, generator=gen).to(device) - 0.5])
    a = evaluate_field(sdf3, probe, args.batch_points, precision=args.precision)
    b = evaluate_field(sdf3, probe, args.batch_points, precision=other)
    err = (a - b).abs()
    ra = evaluate_field(raw3, probe, args.batch_points, precision=args.precision)
    rb = evaluate_field(raw3, probe, args.batch_points, precision=other)
    rerr = (ra - rb).abs()
    fig(f"bare network output, |{other} - {args.precision}| mean {at}", float(rerr.mean()), "",
        f"max {rerr.max():.2e}; output mean {ra.mean():.2e} std {ra.std():.2e}; relative to |output| "
        f"{(rerr / ra.abs().clamp(min=1e-12)).mean():.1e}; the benchmark field multiplies (output - mean) by "
        f"{scale3:.1f}, which amplifies this error", digits=3)
    h = 1.0 / (res - 1)
    fig(f"hierarchical extraction in {other} {at}", tlo, "s",
        f"{results[res]['hier'] / tlo:.1f}x the {args.precision} time; field rate "
        f"{stlo.points_evaluated / stlo.eval_seconds / 1e3:.1f}k points/s")
    fig(f"{other} vs {args.precision}, SDF |error| mean {at}", float(err.mean()), "",
        f"max {err.max():.2e}, voxel {h:.2e}", digits=3)
    fig(f"{other} vs {args.precision}, mesh Hausdorff {at}", hausdorff(v32, vlo) / h, "voxels",
        f"faces {len(f32):,} vs {len(flo):,}")

    # Targets.
    top = res_sorted[-1]
    r = results[top]
    t16 = 16 if 16 in r["rows"] else frames_sorted[0]
    ratio = r["rows"][t16][1] / r["rows"][t16][0]
    fig(f"target: ours >= 12x per-frame at T={t16} [{top}^3]", ratio, "x", verdict(ratio >= 12))
    frac = r["st"].fraction_evaluated
    fig(f"target: hierarchical >= 8x dense with <= 10% of the points [{top}^3]", r["speedup"], "x",
        f"{100 * frac:.1f}% of the points ({r['dense_note']}) -> {verdict(r['speedup'] >= 8 and frac <= 0.10)}")
    eff = r["rate"] * flops3 / fp32_rate
    fig(f"target: field evaluation >= 60% of the fp32 matmul rate [{top}^3]", 100 * eff, "%", verdict(eff >= 0.6))


if __name__ == "__main__":
    main()
