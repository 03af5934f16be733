"""What trained stage-1 representations reconstruct on held-out sequences (``evaluate.py command=stage1_quality``).

On ``count`` items of the test split (the first ones, or spread evenly over the split so every body plan is in):

* frame-0 volumetric IoU of the decoded mesh (one extraction at ``resolution``) against the item's ground-truth
  occupancy of uniform points (`fourd.eval.reconstruction.iou_from_mesh`), beside `box_iou_from_meshes` (the same
  volume ratio estimated from 40,000 points, half of them in the ground truth's box, for a shape that holds only a
  few uniform points), and its Chamfer-L1 (`chamfer_l1`); the IoU of the field's own sign (SDF < 0) on the
  occupancy points, which needs no mesh;
* the correspondence error (`correspondence_error`, with the ground-truth faces) of the ground-truth frame-0
  vertices (the whole mesh, rigged from itself) skinned by the motion encoded from the item's sampled vertex tracks,
  beside the same error for holding frame 0 still;
* the same ratio (skinned / still) on the sequences whose root stays in place: the centroid never travels more than
  ``in_place`` of the frame-0 bounding-box diagonal (idle, wave, peck, ...);
* skinning parts in use: parts that are the strongest weight of at least 1% of the mesh's vertices (mean per item,
  and the fewest over the items of each body plan).

Each figure is the mean over the items. The split is the cached one (``sequence``: identities seen in training,
other motions) or ``identity`` (identities never seen in training), made in memory from the same cache so no split
file is rewritten.
"""

from __future__ import annotations

import copy
import json
import re
from typing import Dict, List, Sequence

import numpy as np
import torch

from fourd.data.datamodule import SPLITS, FourDDataModule, FourDDataset
from fourd.data.split import make_split
from fourd.eval.reconstruction import box_iou_from_meshes, chamfer_l1, correspondence_error, iou_from_mesh
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface

__all__ = ["PICKS", "GROUPINGS", "pick_items", "split_datamodule", "evaluate_sdf", "evaluate_deformation",
           "measure_stage1", "format_table"]

#: how the items are chosen, and how the split groups sequences
PICKS = ("first", "spread")
GROUPINGS = ("sequence", "identity")


def body_plan(name: str) -> str:
    """The body plan of a synthetic item name (``quadruped003_walk`` -> ``quadruped``)."""
    return re.match(r"[A-Za-z]+", name).group(0)


def pick_items(ds, count: int, how: str) -> List[int]:
    """Indices of ``count`` items of ``ds``: the first ones (``"first"``), or spread evenly over it (``"spread"``)."""
    if how not in PICKS:
        raise ValueError(f"pick must be one of {PICKS}, got {how!r}")
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    count = min(count, len(ds))
    if how == "first":
        return list(range(count))
    return sorted({int(i) for i in np.linspace(0, len(ds) - 1, count).round()})


def split_datamodule(dataset_cfg, group_by: str, seed: int) -> FourDDataModule:
    """The data module of ``dataset_cfg``; with a ``group_by`` other than its split's, the split is made in memory
    from the same cache (the split file stays as it is)."""
    if group_by not in GROUPINGS:
        raise ValueError(f"split must be one of {GROUPINGS}, got {group_by!r}")
    dm = FourDDataModule(dataset_cfg, seed=seed, progress=False)
    dm.setup()
    if group_by == dm.cfg.split.group_by:
        return dm
    index = json.loads((dm.cache_dir / "index.json").read_text())
    split_cfg = copy.copy(dm.cfg.split)
    split_cfg.group_by = group_by
    key = "name" if group_by == "sequence" else "identity"
    groups = make_split(sorted({s[key] for s in index["sequences"]}), split_cfg)
    lookup = {g: part for part, gs in groups.items() for g in gs}
    for part in SPLITS:
        names = [i for s in index["sequences"] if lookup[s[key]] == part for i in s["items"]]
        dm.datasets[part] = FourDDataset(dm.cache_dir / "items", names, sdf_points=dm.cfg.sdf_points_per_item,
                                         occupancy_points=dm.cfg.occupancy_points_per_item,
                                         train=part == "train", seed=seed, in_memory=dm.cfg.in_memory)
    return dm


def _device(net) -> torch.device:
    return next(net.parameters()).device


def evaluate_sdf(net, ds, items: Sequence[int], *, resolution: int = 128, points: int = 10_000,
                 box_points: int = 40_000) -> dict:
    """The SDF figures of ``items`` of ``ds`` (a `FourDDataset`) for an `SDFNet` (module docstring)."""
    rng = np.random.default_rng(0)
    device = _device(net)
    ious, box_ious, chamfers, signs, empty = [], [], [], [], 0
    for i in items:
        a = ds.get_arrays(i)
        v0 = torch.as_tensor(a["mesh_vertices"][:1, a["vertex_indices"]], device=device)  # (1, V, 3)
        with torch.inference_mode():
            shape = net.encode(v0)[0]
            occ_pred = net.sdf_from_latent(shape[None], torch.as_tensor(a["occupancy_points"][:1], device=device))
        occ_pred = occ_pred[0].cpu().numpy() < 0
        occ_gt = a["occupancy"][0] > 0.5
        signs.append(float((occ_pred & occ_gt).sum() / max((occ_pred | occ_gt).sum(), 1)))
        gt_v, faces = a["mesh_vertices"][0].astype(np.float64), a["faces"]
        v, f = net.extract_mesh(shape, resolution=resolution)
        if len(f) == 0:
            ious.append(0.0)
            box_ious.append(0.0)
            chamfers.append(1.0)  # no surface: the cube's size as the error (as the SDF stage's validation)
            empty += 1
            continue
        v = np.asarray(v, np.float64)
        ious.append(iou_from_mesh(v, f, a["occupancy_points"][0], a["occupancy"][0]))
        box_ious.append(box_iou_from_meshes(v, f, gt_v, faces, num_points=box_points, rng=rng))
        pred_pts = interpolate_surface(v, f, *sample_surface(v, f, points, rng))
        gt_pts = interpolate_surface(gt_v, faces, *sample_surface(gt_v, faces, points, rng))
        chamfers.append(chamfer_l1(pred_pts, gt_pts))
    return {"iou": float(np.mean(ious)), "box_iou": float(np.mean(box_ious)), "chamfer_l1": float(np.mean(chamfers)),
            "sign_iou": float(np.mean(signs)), "no_surface": empty,
            "sdf_items": [{"name": ds.names[i], "iou": a, "chamfer_l1": c} for i, a, c in zip(items, ious, chamfers)]}


def evaluate_deformation(net, ds, items: Sequence[int], *, in_place: float = 0.15) -> dict:
    """The deformation figures of ``items`` of ``ds`` (a `FourDDataset`) for a `DeformationNet` (module docstring):
    the motion encoded from the item's sampled vertex tracks (as `Stage1.encode`), the full frame-0 mesh rigged from
    itself and skinned with it (as `Stage1.animate`)."""
    if not in_place > 0:
        raise ValueError(f"in_place must be > 0, got {in_place}")
    device = _device(net)
    errs, still, ratios_in_place, parts, per_plan, rows = [], [], [], [], {}, []
    with torch.inference_mode():
        for i in items:
            a = ds.get_arrays(i)
            verts = torch.as_tensor(a["mesh_vertices"][:, a["vertex_indices"]], device=device)[None]  # (1, T, V, 3)
            motion = net.encode(verts, net.rig(verts[:, 0]))  # (1, K, D)
            gt = a["mesh_vertices"].astype(np.float64)  # (T, M, 3)
            mesh_v0 = torch.as_tensor(a["mesh_vertices"][0], device=device)[None]
            rig = net.rig(mesh_v0)
            pred = net.animate(mesh_v0, motion, torch.as_tensor(a["times"], device=device)[None], rig)[0]
            w = rig.weights[0].cpu()
            err = float(correspondence_error(pred.cpu().numpy(), gt, a["faces"]).mean())
            hold = float(correspondence_error(np.repeat(gt[:1], len(gt), 0), gt, a["faces"]).mean())
            errs.append(err)
            still.append(hold)
            travel = np.linalg.norm(gt.mean(1) - gt[0].mean(0), axis=-1).max() / np.linalg.norm(np.ptp(gt[0], axis=0))
            rows.append({"name": ds.names[i], "correspondence": err, "hold_still": hold, "travel": float(travel)})
            if travel <= in_place:
                ratios_in_place.append(err / max(hold, 1e-12))
            share = np.bincount(w.argmax(-1).numpy(), minlength=w.shape[-1]) / w.shape[0]
            used = int((share >= 0.01).sum())
            parts.append(used)
            plan = body_plan(ds.names[i])
            per_plan[plan] = min(per_plan.get(plan, used), used)
    return {"correspondence": float(np.mean(errs)), "hold_still": float(np.mean(still)),
            "in_place_ratio": float(np.mean(ratios_in_place)) if ratios_in_place else float("nan"),
            "in_place_items": len(ratios_in_place), "parts_used": float(np.mean(parts)),
            "parts_used_min_per_plan": per_plan, "deformation_items": rows}


def measure_stage1(stage1, ds, items: Sequence[int], *, resolution: int = 128, chamfer_points: int = 10_000,
                   in_place: float = 0.15) -> dict:
    """Both stages' figures of a `Stage1` on ``items`` of ``ds``: one row of the table (per-item lists under
    ``sdf_items`` and ``deformation_items``)."""
    row = {"items": len(items)}
    row.update(evaluate_sdf(stage1.sdf, ds, items, resolution=resolution, points=chamfer_points))
    row.update(evaluate_deformation(stage1.deformation, ds, items, in_place=in_place))
    return row


#: the table's rows: key, label, format
ROWS = [
    ("iou", "frame-0 IoU ↑", "{:.3f}"),
    ("box_iou", "... the same IoU, estimated with points concentrated around the ground truth (less noise)", "{:.3f}"),
    ("chamfer_l1", "frame-0 Chamfer-L1 ↓", "{:.4f}"),
    ("sign_iou", "... IoU of the field's sign (SDF < 0) on the same points, no mesh", "{:.3f}"),
    ("correspondence", "correspondence error ↓", "{:.4f}"),
    ("hold_still", "... holding frame 0 still", "{:.4f}"),
    ("in_place_ratio", "in-place sequences: error / holding still ↓", "{:.2f}"),
    ("parts_used", "skinning parts in use (mean per item)", "{:.1f}"),
    ("sdf_steps", "SDF steps in the budget", "{:.0f}"),
    ("deformation_steps", "deformation steps in the budget", "{:.0f}"),
]


def _cell(values, fmt: str) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if not len(v):
        return "-"
    if len(v) == 1:
        return fmt.format(v[0])
    return f"{fmt.format(v.mean())} ± {fmt.format(v.std(ddof=1))}"


def format_table(results: Dict[str, List[dict]], label: str) -> str:
    """Markdown table of ``{split: [row, ...]}`` (one column per split; several rows, e.g. seeds, as mean ± std),
    then the fewest parts in use per body plan. ``label`` heads the first column."""
    splits = list(results)
    lines = [f"| {label} | " + " | ".join(f"split by {s}" for s in splits) + " |",
             "| --- |" + " ---: |" * len(splits)]
    for key, name, fmt in ROWS:
        if not any(key in r for runs in results.values() for r in runs):
            continue
        lines.append(f"| {name} | " + " | ".join(_cell([r.get(key) for r in results[s]], fmt) for s in splits) + " |")
    for s in splits:
        plans: Dict[str, list] = {}
        for r in results[s]:
            for plan, n in r.get("parts_used_min_per_plan", {}).items():
                plans.setdefault(plan, []).append(n)
        if plans:
            lines.append(f"\nfewest parts in use per body plan, split by {s} (min over items, mean over rows): "
                         + ", ".join(f"{p} {np.mean(v):.1f}" for p, v in sorted(plans.items())))
    return "\n".join(lines)
