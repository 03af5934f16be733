"""Timings of fourd.io (prints; not a test): preview rendering per frame, GLB write / read, full export.

    python benchmarks/io_export_preview.py [--subdiv 4] [--frames 16] [--size 256] [--repeats 3]

``--subdiv 4`` gives an icosphere of 5,120 faces (2,562 vertices), the size DESIGN.md quotes (~35 ms per frame).
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import trimesh

from fourd.data.formats import MeshSequence
from fourd.io import export_sequence, read_animated_glb, render_frames, save_gif, save_strip, write_animated_glb
from _timing import figure, machine, timeit  # noqa: E402  (benchmarks/ is the script folder)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--subdiv", type=int, default=4)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--size", type=int, default=256)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    mesh = trimesh.creation.icosphere(subdivisions=args.subdiv, radius=0.3)
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, args.frames)[:, None, None]
    verts = np.asarray(mesh.vertices)[None] * (1 + 0.1 * np.sin(6 * t)) + t * np.array([0.5, 0.1, 0.0])
    verts = verts + rng.normal(scale=0.002, size=verts.shape)
    seq = MeshSequence(verts.astype(np.float32), mesh.faces)
    nf, nv, nt = len(mesh.faces), len(mesh.vertices), args.frames
    print(f"machine: {machine()}; mesh: {nf} faces, {nv} vertices, {nt} frames, images {args.size}x{args.size}",
          flush=True)
    what = f"{nf} faces, {nt} frames"

    dt = timeit(lambda: render_frames(seq, size=args.size), args.repeats)
    figure(f"render_frames ({what}, {args.size} px)", 1000 * dt / nt, "ms per frame",
           f"{1000 * dt:.0f} ms for {nt} frames, figure setup included")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        dt = timeit(lambda: write_animated_glb(tmp / "a.glb", seq, fps=10), args.repeats)
        size_mb = (tmp / "a.glb").stat().st_size / 2**20
        figure(f"write_animated_glb ({what})", 1000 * dt, "ms", f"{size_mb:.2f} MiB")
        dt = timeit(lambda: read_animated_glb(tmp / "a.glb"), args.repeats)
        back, _ = read_animated_glb(tmp / "a.glb")
        err = float(np.abs(back.vertices - seq.vertices).max())
        figure(f"read_animated_glb ({what})", 1000 * dt, "ms", f"max round-trip error {err:.2e}")
        dt = timeit(lambda: export_sequence(seq, tmp, "s", formats=("glb", "obj", "anime", "npz")), args.repeats)
        figure(f"export_sequence (glb, obj x{nt}, anime, npz; {what})", 1000 * dt, "ms")
        dt = timeit(lambda: save_strip(tmp / "s.png", [seq, seq], num_frames=6, size=160), 1)
        figure("save_strip (2 rows x 6 frames, 160 px)", 1000 * dt, "ms")
        dt = timeit(lambda: save_gif(tmp / "s.gif", seq, fps=10, size=args.size), 1)
        figure(f"save_gif ({nt} frames, {args.size} px)", 1000 * dt, "ms")


if __name__ == "__main__":
    main()
