"""Preprocessing speed: ground-truth SDF points per second per core on a ~20k-face mesh, and sequences per minute.

    python benchmarks/bench_preprocess.py [--faces 20000] [--points 300000] [--threads 1 2] [--sequences 8]

Sign: libigl fast_winding_number; distance: libigl point_mesh_squared_distance (see fourd/ops/mesh_sdf.py).
The sequences-per-minute figure runs the real preprocessing (paper sizes by default) on synthetic sequences.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import figure, machine  # noqa: E402  (benchmarks/ is the script folder)


def sdf_rate(faces: int, points: int, threads: int) -> None:
    code = f"""
import time, numpy as np, trimesh
from fourd.ops.mesh_sdf import mesh_signed_distance
sub = 0
while 20 * 4 ** (sub + 1) <= {faces} * 1.3: sub += 1
mesh = trimesh.creation.icosphere(subdivisions=sub, radius=0.35)
rng = np.random.default_rng(0)
v = np.asarray(mesh.vertices) + rng.normal(0, 0.01, mesh.vertices.shape)  # not a perfect sphere
p = rng.uniform(-0.5, 0.5, ({points}, 3))
mesh_signed_distance(v, mesh.faces, p[:1000])
t = time.perf_counter(); mesh_signed_distance(v, mesh.faces, p); dt = time.perf_counter() - t
print(len(mesh.faces), dt)
"""
    env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True).stdout.split()
    nf, dt = int(out[0]), float(out[1])
    rate = points / dt
    figure(f"ground-truth SDF points ({nf} faces, {points} points, {threads} thread(s))", rate / threads,
           "points/s per core", f"{dt:.2f} s, {rate:.0f} points/s")


def sequences_per_minute(count: int, workers: int, paper: bool) -> None:
    from fourd.data.preprocess import preprocess_dataset
    from fourd.data.synthetic import SyntheticConfig, generate_dataset

    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        generate_dataset(data, SyntheticConfig.preset("quickstart", humans=False))
        files = sorted(data.rglob("*.anime"))[:count]
        sub = Path(tmp) / "subset"
        for f in files:
            (sub / f.parent.name).mkdir(parents=True)
            (sub / f.parent.name / f.name).symlink_to(f)
        pre = {} if paper else dict(num_uniform=16384, num_surface=8192, num_vertices=1024, num_occupancy_points=4096)
        cfg = dict(name="bench", format="anime", data_dir=str(sub), cache_dir=str(Path(tmp) / "cache"),
                   preprocess=pre, preprocess_workers=workers)
        t = time.perf_counter()
        preprocess_dataset(cfg, progress=False)
        dt = time.perf_counter() - t
    label = "paper sizes (200k + 2x100k SDF points, 10k occupancy/frame)" if paper else "quickstart sizes"
    figure(f"preprocess {len(files)} sequences ({label}, {workers} worker(s))", 60 * len(files) / dt,
           "sequences/min", f"{dt:.1f} s")


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--faces", type=int, default=20000)
    ap.add_argument("--points", type=int, default=300000)
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--sequences", type=int, default=8)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    print(f"machine: {machine()}", flush=True)
    for th in args.threads:
        sdf_rate(args.faces, args.points, th)
    if args.sequences:
        sequences_per_minute(args.sequences, args.workers, paper=True)
        sequences_per_minute(args.sequences, args.workers, paper=False)


if __name__ == "__main__":
    main()
