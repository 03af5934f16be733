"""What a rerun's cache check costs, as a ratio to loading the items once (one epoch's reads).

    python benchmarks/cache_verify.py [--items 20] [--vertices 5000]

Items have the paper's DeformingThings4D sizes (16 frames, 4,096 vertex indices, 200,000 + 2 x 100,000 SDF samples,
2,048 condition points, 10,000 occupancy points per frame) filled with random numbers. Prints the time of
``dataset.verify_cache=hash`` (sha256 of each file), of ``verify_cache=size`` (a stat) and of ``load_item`` with the
shape check, measured side by side in one run; the ratios are what to quote.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from fourd.config import PreprocessConfig
from fourd.data.preprocess import file_sha256, load_item, save_item


def paper_item(rng, cfg: PreprocessConfig, num_vertices: int) -> dict:
    T, P = cfg.num_frames, cfg.num_uniform + cfg.num_surface * len(cfg.surface_noise_std)
    f32 = np.float32
    return {
        "mesh_vertices": rng.random((T, num_vertices, 3), f32), "faces": rng.integers(0, num_vertices, (2 * num_vertices, 3)),
        "vertex_indices": rng.integers(0, num_vertices, cfg.num_vertices), "sdf_points": rng.random((1, P, 3), f32),
        "sdf_values": rng.random((1, P), f32), "condition_points": rng.random((cfg.num_condition_points, 3), f32),
        "input_points": rng.random((T, cfg.num_input_points, 3), f32),
        "occupancy_points": rng.random((T, cfg.num_occupancy_points, 3), f32),
        "occupancy": rng.random((T, cfg.num_occupancy_points)) > 0.5, "frame_indices": np.arange(T),
        "times": np.linspace(0, 1, T, dtype=f32), "rotation": np.eye(3, dtype=f32), "center": np.zeros(3, f32),
        "scale": np.float32(1.0),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--items", type=int, default=20)
    ap.add_argument("--vertices", type=int, default=5000)
    args = ap.parse_args()
    cfg = PreprocessConfig(num_occupancy_points=10_000)
    rng = np.random.default_rng(0)
    with tempfile.TemporaryDirectory() as tmp:
        paths = []
        for i in range(args.items):
            paths.append(Path(tmp) / f"item{i}.npz")
            save_item(paths[-1], paper_item(rng, cfg, args.vertices))
        size_mb = sum(p.stat().st_size for p in paths) / len(paths) / 2**20
        for p in paths:  # warm the page cache so every variant reads from memory
            p.read_bytes()
        timings = {}
        for name, fn in (("load_item+check", lambda p: load_item(p, check=cfg)), ("verify=hash", file_sha256),
                         ("verify=size", lambda p: p.stat().st_size)):
            start = time.perf_counter()
            for p in paths:
                fn(p)
            timings[name] = (time.perf_counter() - start) / len(paths)
    print(f"{args.items} items of {size_mb:.1f} MiB each (page cache warm)")
    for name, t in timings.items():
        print(f"  {name:16s} {t * 1e3:8.2f} ms/item   {t / timings['load_item+check']:6.3f} x one load")


if __name__ == "__main__":
    main()
