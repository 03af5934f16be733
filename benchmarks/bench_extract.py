"""Hierarchical marching cubes: the farthest-corner band test against the nearest-corner one, and both against the
fp32 compute floor of the points they evaluate.

`fourd.ops.extract.extract_mesh` refines a cell when its corner values change sign or when ``|sdf|`` at one of its
corners is within ``band`` cell diagonals: the corner nearest the level (``band_corner="nearest"``) or the farthest
(``"farthest"``, fewer cells; the same mesh while the field's Lipschitz constant is at most ``band``). For each shape
this extracts the mesh with both tests at each resolution and prints:

* whether the meshes are identical (the same vertices and faces), else their Hausdorff distance in voxels;
* the points each test evaluated, as a share of the grid;
* the field's evaluation time against its fp32 floor: FLOPs of the SDF MLP per point (its Linear layers) x the
  points evaluated / the measured fp32 matmul rate (a 4096^2 ``torch.mm``, and an MLP-shaped layer);
* the field's measured Lipschitz constant near the surface (finite differences of one voxel at the extracted
  vertices), against ``band``: the farthest-corner test is safe while it stays below;
* once per run, the costliest ops of a field evaluation (torch.profiler self time): what stands between the
  evaluation and its matmul floor.

Fields: paper-size random weights (`fourd.nn.shape.SDFNet` defaults; a radius-0.3 sphere plus the scaled network,
so that there is a surface), or a trained SDF checkpoint (``--sdf-checkpoint``: a ``.ckpt`` or a run folder) whose
shapes are encoded from cache items (``--items``: ``.npz`` files or folders of them; their frame-0
``mesh_vertices``).

    python benchmarks/bench_extract.py --resolutions 256                               # random weights
    python benchmarks/bench_extract.py --sdf-checkpoint outputs/quickstart/<run>/sdf \\
        --items data/cache/synthetic/<hash>/items --num-items 4 --resolutions 256        # a trained SDF
    python benchmarks/bench_extract.py --quick                                         # seconds, tiny sizes
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import figure, machine  # noqa: E402  (benchmarks/ is the script folder)

from fourd.ops.extract import BAND_CORNERS, evaluate_field, extract_mesh  # noqa: E402


def linear_flops(module: torch.nn.Module) -> int:
    """FLOPs per point of a module's Linear layers (2 x in x out each)."""
    return sum(2 * m.in_features * m.out_features for m in module.modules() if isinstance(m, torch.nn.Linear))


def sync(device) -> None:
    if torch.device(device).type == "cuda":
        torch.cuda.synchronize()


def rate(fn, flops: float, device) -> float:
    """FLOP/s of ``fn()`` (``flops`` per call), at least 3 calls and 1 s after a warm-up."""
    fn()
    sync(device)
    reps, t0 = 0, time.perf_counter()
    while reps < 3 or time.perf_counter() - t0 < 1.0:
        fn()
        reps += 1
    sync(device)
    return flops * reps / (time.perf_counter() - t0)


def matmul_rates(device, size: int, points: int, width: int) -> tuple:
    """(fp32 square matmul rate, fp32 rate of one (points, width) @ (width, width) layer), FLOP/s."""
    a, b = torch.randn(size, size, device=device), torch.randn(size, size, device=device)
    x, w = torch.randn(points, width, device=device), torch.randn(width, width, device=device)
    return rate(lambda: a @ b, 2.0 * size**3, device), rate(lambda: x @ w, 2.0 * points * width * width, device)


# ------------------------------------------------------------------------------------------------ fields


def random_fields(args, device):
    """[(name, sdf_fn, FLOPs per point, decoder width)]: a sphere plus a paper-size random SDFNet (``--quick``: a
    tiny one), scaled so that the network wobbles the radius-0.3 sphere by about 0.02 (std)."""
    from fourd.nn.shape import SDFNet

    torch.manual_seed(args.seed)
    if args.quick:
        net = SDFNet(latent_dim=32, plane_channels=16, plane_resolution=16, encoder_hidden=16, encoder_blocks=1,
                     encoder_unet=False, ae_channels=[16, 16], decoder_layers=4, decoder_hidden=64)
    else:
        net = SDFNet()
    net = net.to(device).eval()
    with torch.inference_mode():
        planes = net.decode_planes(torch.randn(1, net.latent_dim, device=device))
        raw = net.sdf(planes, torch.rand(1, 4096, 3, device=device) - 0.5)
    scale, mean = 0.02 / max(float(raw.std()), 1e-6), float(raw.mean())

    def fn(p):
        return (net.sdf(planes, p[None])[0] - mean) * scale + p.norm(dim=1) - 0.3

    size = "tiny" if args.quick else "paper-size"
    return [(f"{size} random SDFNet (seed {args.seed}) + sphere", fn, linear_flops(net.decoder),
             net.decoder.layers[0].out_features)]


def load_sdf_net(path, device):
    """The SDFNet of an SDF checkpoint (a ``.ckpt`` file or a run folder's last checkpoint), read safely."""
    from fourd.checkpoints import CheckpointError, checkpoint_file, instantiate, read_checkpoint

    file = checkpoint_file(path, prefer="last")
    ckpt = read_checkpoint(file, expected_target="fourd.systems.sdf.SDFModule")
    net = instantiate(ckpt["fourd_config"]["model"]["net"], f"{file} (model.net)")
    state = {k[len("net."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
    try:
        net.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{file}: weights do not match its network: {str(exc).splitlines()[0]}") from None
    return file, net.to(device).eval()


def item_files(paths, count: int) -> list:
    """``.npz`` files named, or found (sorted) in the folders named; the first ``count`` in all."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(p.glob("*.npz"))
        elif p.is_file():
            files.append(p)
        else:
            raise SystemExit(f"bench_extract: --items {p}: no such file or folder")
    if not files:
        raise SystemExit(f"bench_extract: --items {' '.join(map(str, paths))}: no .npz items there")
    return files[:count]


def checkpoint_fields(args, device):
    """[(name, sdf_fn, FLOPs per point, decoder width)] of the checkpoint's SDF on the shapes of ``--items``."""
    file, net = load_sdf_net(args.sdf_checkpoint, device)
    out = []
    for item in item_files(args.items, args.num_items):
        with np.load(item, allow_pickle=False) as data:
            if "mesh_vertices" not in data:
                raise SystemExit(f"bench_extract: {item}: no 'mesh_vertices' array (not a cache item)")
            v0 = torch.as_tensor(np.asarray(data["mesh_vertices"][0]), dtype=torch.float32, device=device)
        with torch.inference_mode():
            planes = net.decode_planes(net.encode(v0[None]))

        def fn(p, planes=planes):
            return net.sdf(planes, p[None])[0]

        out.append((f"{file.name} on {item.name}", fn, linear_flops(net.decoder), net.decoder.layers[0].out_features))
    return out


# ------------------------------------------------------------------------------------------------ checks


def hausdorff_voxels(a: np.ndarray, b: np.ndarray, resolution: int, bounds) -> float:
    from scipy.spatial import cKDTree

    if len(a) == 0 and len(b) == 0:
        return 0.0
    if len(a) == 0 or len(b) == 0:
        return float("inf")
    d = max(cKDTree(a).query(b)[0].max(), cKDTree(b).query(a)[0].max())
    return float(d * (resolution - 1) / (bounds[1] - bounds[0]))


def lipschitz_near_surface(fn, vertices: np.ndarray, step: float, device, count: int = 20_000, seed: int = 0):
    """(max, 99.9th percentile) of |f(p + step u) - f(p)| / step over ``count`` extracted vertices p and random
    unit directions u: the field's Lipschitz constant where the band test matters."""
    if len(vertices) == 0:
        return float("nan"), float("nan")
    g = torch.Generator().manual_seed(seed)
    pick = torch.randint(0, len(vertices), (count,), generator=g)
    p = torch.as_tensor(vertices, dtype=torch.float32)[pick]
    u = torch.randn(count, 3, generator=g)
    q = p + step * u / u.norm(dim=1, keepdim=True)
    with torch.inference_mode():
        ratio = ((fn(q.to(device)) - fn(p.to(device))).abs() / step).cpu()
    return float(ratio.max()), float(torch.quantile(ratio.double(), 0.999))


def field_breakdown(name, fn, args, top: int = 6) -> None:
    """One figure per op among the ``top`` costliest of a field evaluation (self time, torch.profiler): what stands
    between the evaluation and its matmul floor (activations, concatenations, plane sampling)."""
    from torch.profiler import ProfilerActivity, profile

    cuda = torch.device(args.device).type == "cuda"
    p = torch.rand(2 * args.batch_points, 3, device=args.device) - 0.5
    evaluate_field(fn, p[: args.batch_points], args.batch_points)  # warm-up
    with profile(activities=[ProfilerActivity.CUDA if cuda else ProfilerActivity.CPU]) as prof:
        evaluate_field(fn, p, args.batch_points)
        sync(args.device)
    key = "self_device_time_total" if cuda else "self_cpu_time_total"
    rows = sorted(((e.key, getattr(e, key, 0.0)) for e in prof.key_averages()), key=lambda r: -r[1])
    total = sum(t for _, t in rows) or 1.0
    for op, t in rows[:top]:
        figure(f"field time by op, {op} [{name}, {len(p):,} points in batches of {args.batch_points:,}]",
               100 * t / total, "%", f"{t / 1e3:.0f} ms of {total / 1e3:.0f} ms self time", device=args.device)


def extract(fn, res, args, corner, method="hierarchical"):
    sync(args.device)
    t0 = time.perf_counter()
    v, f, st = extract_mesh(fn, res, method=method, bounds=tuple(args.bounds), batch_points=args.batch_points,
                            coarse_resolution=args.coarse_resolution, band=args.band, band_corner=corner,
                            device=args.device, return_stats=True)
    sync(args.device)
    return v, f, st, time.perf_counter() - t0


def check_shape(name, fn, flops, res, args, peak, layer) -> bool:
    """Both band tests on one shape at one resolution; True when their meshes are identical."""
    what = f"{name}, {res}^3"
    meshes = {}
    for corner in BAND_CORNERS:
        v, f, st, t = extract(fn, res, args, corner)
        meshes[corner] = (v, f)
        floor = flops * st.points_evaluated / peak
        floor_layer = flops * st.points_evaluated / layer
        figure(f"points evaluated, {corner}-corner test [{what}]", 100 * st.fraction_evaluated, "% of the grid",
               f"{st.points_evaluated:,} of {st.grid_points:,}; per level {st.level_points}", device=args.device)
        figure(f"field evaluation, {corner}-corner test [{what}]", st.eval_seconds, "s",
               f"{st.eval_seconds / floor:.2f}x the fp32 floor of {floor:.2f} s at the square-matmul rate, "
               f"{st.eval_seconds / floor_layer:.2f}x the {floor_layer:.2f} s at the MLP-layer rate; "
               f"{flops / 1e6:.2f} MFLOP per point", device=args.device)
        figure(f"extraction, {corner}-corner test [{what}]", t, "s",
               f"marching cubes {st.marching_cubes_seconds:.2f} s; {len(f):,} faces", device=args.device)
    (vn, fn_), (vf, ff) = meshes["nearest"], meshes["farthest"]
    same = vn.shape == vf.shape and fn_.shape == ff.shape and np.array_equal(vn, vf) and np.array_equal(fn_, ff)
    hd = 0.0 if same else hausdorff_voxels(vn, vf, res, args.bounds)
    figure(f"farthest vs nearest corner, mesh [{what}]", "identical" if same else "DIFFERENT",
           "" if same else f"Hausdorff {hd:.3f} voxels, faces {len(ff):,} vs {len(fn_):,}")
    step = (args.bounds[1] - args.bounds[0]) / (res - 1)
    lmax, l999 = lipschitz_near_surface(fn, vn, step, args.device)
    figure(f"field Lipschitz constant near the surface [{what}]", lmax, "",
           f"99.9th percentile {l999:.3f}; band {args.band}: the farthest-corner test is exact while it is below")
    if res <= args.dense_max:
        vd, fd, _, td = extract(fn, res, args, "nearest", method="dense")
        for corner, (v, f) in meshes.items():
            eq = v.shape == vd.shape and f.shape == fd.shape and np.array_equal(v, vd) and np.array_equal(f, fd)
            figure(f"{corner}-corner test vs dense, mesh [{what}]", "identical" if eq else "DIFFERENT",
                   "" if eq else f"Hausdorff {hausdorff_voxels(v, vd, res, args.bounds):.3f} voxels; dense {td:.1f} s")
    return same


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolutions", type=int, nargs="+", default=[256], help="grid samples per axis")
    ap.add_argument("--sdf-checkpoint", default=None, help="a trained SDF .ckpt or run folder (default: random)")
    ap.add_argument("--items", nargs="+", default=None, help="with --sdf-checkpoint: cache .npz items or folders")
    ap.add_argument("--num-items", type=int, default=4, help="shapes taken from --items")
    ap.add_argument("--band", type=float, default=1.5)
    ap.add_argument("--coarse-resolution", type=int, default=33)
    ap.add_argument("--batch-points", type=int, default=65_536)
    ap.add_argument("--bounds", type=float, nargs=2, default=[-0.5, 0.5])
    ap.add_argument("--dense-max", type=int, default=0, help="also extract densely up to this resolution")
    ap.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="a tiny random network at resolution 33, dense too")
    args = ap.parse_args()
    if args.sdf_checkpoint and not args.items:
        raise SystemExit("bench_extract: --sdf-checkpoint needs --items (cache items whose shapes are extracted)")
    if args.quick:
        args.resolutions, args.dense_max, args.coarse_resolution = [33], 33, 9
        args.batch_points = min(args.batch_points, 8192)
    print(f"machine: {machine(args.device)}", flush=True)
    fields = checkpoint_fields(args, args.device) if args.sdf_checkpoint else random_fields(args, args.device)
    width = fields[0][3]
    peak, layer = matmul_rates(args.device, 1024 if args.quick else 4096, args.batch_points, width)
    figure("fp32 matmul rate, 4096^2" if not args.quick else "fp32 matmul rate, 1024^2", peak / 1e9, "GFLOP/s",
           device=args.device)
    figure(f"fp32 MLP-layer rate ({args.batch_points} x {width} @ {width} x {width})", layer / 1e9, "GFLOP/s",
           device=args.device)
    extract(fields[0][1], 17, args, "nearest")  # warm-up of the field and the grid code
    for name, fn, _, _ in fields[:1]:
        field_breakdown(name, fn, args)
    same = [check_shape(name, fn, flops, res, args, peak, layer)
            for res in args.resolutions for name, fn, flops, _ in fields]
    figure("farthest-corner test gives the nearest-corner mesh", f"{sum(same)} of {len(same)} extractions",
           "identical on all: it can be the default" if all(same) else "not identical on all: keep nearest")
    return 0


if __name__ == "__main__":
    sys.exit(main())
