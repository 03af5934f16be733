"""What a surface error costs in IoU: each ground-truth shape against itself with its surface moved by d.

For the first ``--items`` (or ``--pick spread``) test items of the quickstart's cache, the frame-0 mesh's exact signed
distance (libigl, `inside_offset`) gives the shape grown (``{sdf < d}``) and shrunk (``{sdf < -d}``) by each d of
``--offsets``; their `box_iou` against the mesh is what a reconstruction whose surface is everywhere d off would
score, and d itself is about the Chamfer-L1 such a surface would have. Issue 15 asks for IoU >= 0.85 and
Chamfer-L1 <= 0.010 at once; this says which of the two is the tighter on these thin shapes.

    python benchmarks/iou_offset.py --items 16 --pick spread --offsets 0.002 0.005 0.01

Prints one row per item and the mean; no training. Needs the quickstart's preprocessed cache (made on first use).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from stage1_quality import datamodule, pick_items, quickstart_config  # noqa: E402

from fourd.eval.metrics import box_iou  # noqa: E402


def inside_offset(vertices: np.ndarray, faces: np.ndarray, d: float):
    """The inside test of a mesh's surface moved outwards by ``d`` (inwards if negative): points with signed
    distance (libigl, negative inside) below d."""
    import igl

    v, f = np.asarray(vertices, np.float64), np.asarray(faces, np.int64)
    return lambda p: igl.signed_distance(np.asarray(p, np.float64), v, f)[0] < d


def offset_ious(vertices, faces, offsets, num_points: int) -> dict:
    """{d: (IoU of the grown shape, IoU of the shrunk shape)} against the mesh itself."""
    return {d: tuple(box_iou(inside_offset(vertices, faces, sign * d), vertices, faces, num_points=num_points,
                             rng=np.random.default_rng(0)) for sign in (1, -1))
            for d in offsets}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--items", type=int, default=12)
    ap.add_argument("--pick", default="first", choices=["first", "spread"])
    ap.add_argument("--offsets", type=float, nargs="+", default=[0.002, 0.005, 0.01])
    ap.add_argument("--points", type=int, default=40_000, help="box_iou points per estimate")
    args = ap.parse_args()
    if any(d <= 0 for d in args.offsets):
        ap.error("--offsets must be positive distances")
    ds = datamodule(quickstart_config("sdf", []), "sequence", 0).dataset("test")
    head = " | ".join(f"+{d:g} / -{d:g}" for d in args.offsets)
    print(f"| item | extent | {head} |")
    print("| --- | --- |" + " ---: |" * len(args.offsets))
    rows = []
    for i in pick_items(ds, args.items, args.pick):
        a = ds.get_arrays(i)
        v, f = a["mesh_vertices"][0], a["faces"]
        r = offset_ious(v, f, args.offsets, args.points)
        rows.append([r[d] for d in args.offsets])
        ext = " x ".join(f"{e:.2f}" for e in v.max(0) - v.min(0))
        print(f"| {ds.names[i]} | {ext} | " + " | ".join(f"{g:.3f} / {s:.3f}" for g, s in rows[-1]) + " |", flush=True)
    mean = np.mean(np.asarray(rows), axis=0)  # (offsets, 2)
    print("| mean | | " + " | ".join(f"{g:.3f} / {s:.3f}" for g, s in mean) + " |")


if __name__ == "__main__":
    main()
