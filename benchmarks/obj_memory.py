"""Peak memory of reading a mesh folder of OBJ frames: the vectorised reader against the line-by-line reader it
replaced (Python lists of floats per vertex, every frame kept in float64 and stacked at the end).

    python benchmarks/obj_memory.py [--subdivisions 7] [--frames 2]

Writes ``--frames`` OBJ frames of an icosphere (subdivisions 7: 163,842 vertices and 327,680 triangles, about 12.7 MB
a frame) into a temporary folder, then reads the folder with each reader in a fresh subprocess, and prints one line
per figure: the growth of the process's peak resident size (``VmHWM``, reset before the read where Linux allows;
else ``ru_maxrss``) and the seconds per frame of a first read,
and the tracemalloc peak (Python objects and numpy buffers) of a second, traced read; memory in MB and as a multiple
of the folder's size.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

CHILD = r"""
import json, sys, time, tracemalloc
from pathlib import Path
import numpy as np
sys.path.insert(0, {bench!r})
import obj_memory
from fourd.data import formats

folder, reader = Path({folder!r}), {reader!r}
read = formats.read_mesh_folder if reader == "vectorised" else obj_memory.legacy_read_mesh_folder
before = obj_memory.reset_peak_rss()
start = time.perf_counter()
seq = read(folder)
seconds = time.perf_counter() - start
grown = obj_memory.peak_rss() - before
del seq
tracemalloc.start()  # a second read, traced (tracing slows Python allocations, so it is not timed)
seq = read(folder)
peak = tracemalloc.get_traced_memory()[1]
tracemalloc.stop()
print(json.dumps({{"peak": peak, "rss_growth": grown, "seconds": seconds, "frames": len(seq.vertices)}}))
"""


def peak_rss() -> int:
    """The process's peak resident size in bytes (``VmHWM``; ``ru_maxrss`` where /proc is missing)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def reset_peak_rss() -> int:
    """Reset the peak resident size to the current one where Linux allows it (``/proc/self/clear_refs``: 5), so
    the peak of the imports does not hide the read's; returns the peak after the reset."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass
    return peak_rss()


def legacy_parse_obj(data: bytes):
    """The replaced OBJ parser: every line split in Python, numbers kept in lists until the end."""
    verts, faces = [], []
    for line in data.decode("utf-8", errors="replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.array(verts, np.float64).reshape(-1, 3), np.array(faces, np.int64).reshape(-1, 3)


def legacy_read_mesh_folder(folder):
    """The replaced folder reader: each frame parsed by `legacy_parse_obj`, kept in float64, stacked at the end."""
    from fourd.data.formats import MeshSequence, mesh_frames

    verts, faces = [], None
    for frame in mesh_frames(folder):
        v, f = legacy_parse_obj(Path(frame).read_bytes())
        faces = f if faces is None else faces
        verts.append(v)
    return MeshSequence(np.stack(verts).astype(np.float32), faces)


def cpu_lines() -> list:
    model, flags = platform.processor() or platform.machine() or "unknown", []
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = [f for f in line.split(":", 1)[1].split() if f in ("sse4_2", "avx", "avx2", "avx512f", "fma")]
                break
    except OSError:
        pass
    return [f"cpu {model}", f"cpu flags {' '.join(flags) or 'unknown'}"]


def main() -> None:
    import trimesh

    from fourd.data.formats import MeshSequence, write_mesh_folder

    ap = argparse.ArgumentParser()
    ap.add_argument("--subdivisions", type=int, default=7)
    ap.add_argument("--frames", type=int, default=2)
    args = ap.parse_args()
    mesh = trimesh.creation.icosphere(subdivisions=args.subdivisions)
    v = np.asarray(mesh.vertices, np.float32)
    frames = np.stack([v * (1 + 0.01 * t) for t in range(args.frames)])
    for line in cpu_lines():
        print(line)
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp) / "sphere_breathe"
        write_mesh_folder(folder, MeshSequence(frames, np.asarray(mesh.faces)), file_type="obj")
        size = sum(p.stat().st_size for p in folder.iterdir())
        print(f"folder {args.frames} frames x {len(v)} vertices, {len(mesh.faces)} faces: {size / 2**20:.1f} MB")
        for reader in ("vectorised", "line-by-line"):
            code = CHILD.format(bench=str(Path(__file__).resolve().parent), folder=str(folder), reader=reader)
            out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
            res = json.loads(out.strip().splitlines()[-1])
            print(f"{reader:12s} tracemalloc peak {res['peak'] / 2**20:8.1f} MB  {res['peak'] / size:5.2f} x folder")
            grown = res["rss_growth"]
            print(f"{reader:12s} peak RSS growth  {grown / 2**20:8.1f} MB  {grown / size:5.2f} x folder")
            print(f"{reader:12s} seconds/frame    {res['seconds'] / res['frames']:8.3f}")


if __name__ == "__main__":
    main()
