"""4D completion (paper Table 2; Occupancy Flow / CaDeX protocol): noisy tracked points in, a fixed-topology
`MeshSequence` out, and the evaluation loop over a dataset split.

Completion runs the two stage-1 representations trained with ``task=completion`` (``input_key=input_points``):

1. shape: ``s = f_p(input_points[0])`` — the SDF encoder reads the frame-0 input points;
2. one mesh extraction of the SDF decoded from ``s`` (frame 0, `Stage1.extract`);
3. the rig of that mesh's vertices ``V0`` (`DeformationNet.rig`: skinning weights ``W``, part centres ``c``);
4. motion ``m = DeformationNet.encode(input_points, rig_motion)``; ``rig_motion`` is, by default
   (``motion_centers="mesh"``), the mesh's rig: in training (`DeformationNet.forward` with ``motion_points``) the
   rig the motion encoder reads comes from the *clean* frame-0 vertices, whose stand-in at inference is the
   extracted mesh, not the noisy input points. ``motion_centers="input"`` takes the rig of the frame-0 input
   points instead (the decoder and skinning still use the mesh's rig);
5. `DeformationNet.animate`: transforms ``T(t)`` at ``times`` from ``m`` and ``c``; linear blend skinning of ``V0``.

Every frame shares the one face list of step 2.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Dict, Optional

import numpy as np
import torch

from fourd.data.formats import MeshSequence, atomic_path
from fourd.eval.reconstruction import completion_metrics
from fourd.eval.tables import format_table2

log = logging.getLogger(__name__)

MOTION_CENTERS = ("mesh", "input")
METRIC_KEYS = ("iou", "chamfer_l1", "correspondence")

__all__ = ["EmptySurfaceError", "MOTION_CENTERS", "complete", "evaluate_completion", "summarize_rows"]


class EmptySurfaceError(ValueError):
    """The SDF decoded from the input points has no zero level set inside the cube: nothing to complete."""


def _check_input_points(input_points) -> torch.Tensor:
    if not isinstance(input_points, torch.Tensor):
        raise ValueError(f"input_points must be a torch.Tensor (T, I, 3) float, got {type(input_points).__name__}")
    if input_points.ndim != 3 or input_points.shape[-1] != 3 or input_points.shape[0] < 1 or input_points.shape[1] < 1:
        raise ValueError(f"input_points must have shape (T, I, 3) with T, I >= 1, got {tuple(input_points.shape)}")
    if not torch.is_floating_point(input_points):
        raise ValueError(f"input_points must be float, got {input_points.dtype}")
    if not torch.isfinite(input_points).all():
        raise ValueError("input_points contain NaN or infinite coordinates")
    return input_points.float()


@torch.inference_mode()
def complete(stage1, input_points: torch.Tensor, *, resolution: int = 128,
             times: Optional[torch.Tensor] = None, motion_centers: str = "mesh", method: str = "hierarchical",
             batch_points: int = 65536, precision: str = "fp32") -> Dict[str, object]:
    """Complete one point-cloud sequence into a fixed-topology mesh sequence.

    Args:
        stage1: the `Stage1` of completion checkpoints (trained with ``task=completion``: the SDF encoder reads
            (1, I, 3) input points, the motion encoder the input tracks).
        input_points: (T, I, 3) float tensor, the same I (noisy) surface points tracked over T frames.
        resolution: marching-cubes samples per axis of the one frame-0 extraction.
        times: (T',) float tensor in [0, 1], the times to produce frames at; default ``linspace(0, 1, T)``.
        motion_centers: where the motion encoder's part centres come from, "mesh" (default, as in training) or
            "input" (see the module docstring).
        method, batch_points, precision: mesh extraction options (`fourd.ops.extract.extract_mesh`).

    Returns:
        ``{"sequence": MeshSequence (vertices (T', N, 3) float32, faces (F, 3) int64), "weights": (N, K) float32,
        "centers": (K, 3) float32, "transforms": (T', K, 7) float32, "shape": (Ds,) float32,
        "motion": (K, Dm) float32}`` (numpy arrays).

    Raises:
        EmptySurfaceError (a ValueError): the decoded SDF has no surface inside the cube.
    """
    pts = _check_input_points(input_points)
    if motion_centers not in MOTION_CENTERS:
        raise ValueError(f"motion_centers must be one of {MOTION_CENTERS}, got {motion_centers!r}")
    device = stage1.device
    pts = pts.to(device)
    T = pts.shape[0]
    if times is None:
        times = torch.linspace(0.0, 1.0, T)
    times = torch.as_tensor(times, dtype=torch.float32)
    if times.ndim != 1 or times.shape[0] < 1:
        raise ValueError(f"times must have shape (T',) with T' >= 1, got {tuple(times.shape)}")
    times = times.to(device)

    shape = stage1.sdf.encode(pts[0][None])[0]  # (Ds,)
    try:
        v, f, _ = stage1.extract(shape, resolution=resolution, method=method, batch_points=batch_points,
                                 precision=precision)
    except ValueError:
        raise EmptySurfaceError("the SDF decoded from the frame-0 input points has no zero level set inside the "
                                "cube: no surface to complete (an undertrained SDF checkpoint?)") from None
    net = stage1.deformation
    v0 = v[None]  # (1, N, 3)
    rig = net.rig(v0)  # weights (1, N, K), centres (1, K, 3)
    if motion_centers == "mesh":
        motion = net.encode(pts[None], rig, same_points=False)  # (1, K, Dm)
    else:
        motion = net.encode(pts[None], net.rig(pts[0][None]))
    transforms = net.decode_transforms(motion, times[None], centers=rig.centers)  # (1, T', K, 7)
    verts = net.deform(v0, rig.weights, rig.centers, transforms)[0]  # (T', N, 3)
    weights, centers = rig
    return {
        "sequence": MeshSequence(verts.cpu().numpy(), f),
        "weights": weights[0].cpu().numpy(),
        "centers": centers[0].cpu().numpy(),
        "transforms": transforms[0].cpu().numpy(),
        "shape": shape.cpu().numpy(),
        "motion": motion[0].cpu().numpy(),
    }


# ----------------------------------------------------------------------------------------------- evaluation loop
def _write_json(path: Path, obj) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1))


def _write_rows(path: Path, rows) -> None:
    """All finished rows, one JSON object a line, replacing the file atomically (a crash keeps the last state)."""
    with atomic_path(path) as tmp:
        tmp.write_text("".join(json.dumps(r) + "\n" for r in rows))


def _read_rows(path: Path) -> list:
    """The rows of an earlier run's ``items.jsonl``. A line that does not parse as one JSON object with a ``name``
    (a half-written last line) is dropped with a warning; its item is computed again."""
    rows = []
    if not path.is_file():
        return rows
    for k, line in enumerate(path.read_text().splitlines()):
        try:
            row = json.loads(line)
            if not isinstance(row, dict) or "name" not in row:
                raise ValueError("not an item row")
        except ValueError:
            log.warning("%s line %d is not a complete item row (a half-written line?): that item is recomputed",
                        path, k + 1)
            continue
        rows.append(row)
    return rows


def _check_settings(path: Path, settings: dict) -> None:
    """Refuse to resume ``path``'s folder with other settings than those it was written with."""
    from fourd.pipeline.provenance import check_settings_file

    check_settings_file(path, settings, "a completion evaluation (resume=false recomputes it)")


def summarize_rows(rows) -> dict:
    """Means of the per-item results: ``iou``, ``chamfer_l1``, ``correspondence`` (mean over completed items of
    each item's frame mean) and ``<key>_per_frame`` (mean over items, per frame index), plus ``num_items``,
    ``num_completed`` and ``num_empty`` (items whose SDF gave no surface; they enter no mean)."""
    done = [r for r in rows if "error" not in r]
    out = {"num_items": len(rows), "num_completed": len(done), "num_empty": len(rows) - len(done)}
    for key in METRIC_KEYS:
        out[key] = float(np.mean([r[key] for r in done])) if done else None
        per = [r[f"{key}_per_frame"] for r in done]
        if per and len({len(p) for p in per}) == 1:
            out[f"{key}_per_frame"] = np.mean(np.asarray(per, np.float64), axis=0).tolist()
    return out


def evaluate_completion(stage1, dataset, *, resolution: int = 128,
                        num_surface_points: int = 100_000, max_items: Optional[int] = None, out_dir,
                        save_previews: int = 2, preview_frames: int = 6, preview_size: int = 160,
                        motion_centers: str = "mesh", method: str = "hierarchical", batch_points: int = 65536,
                        precision: str = "fp32", empty_surface: str = "record", seed: int = 0,
                        method_name: str = "Ours (fourd)", resume: bool = True,
                        inputs: Optional[dict] = None) -> dict:
    """Table 2 evaluation of completion checkpoints on a `FourDDataset` split.

    For each item (in order, the first ``max_items``): complete from its cached ``input_points`` (T, I, 3) at its
    cached ``times`` (T,); compute `fourd.eval.reconstruction.completion_metrics` against its full ground-truth mesh
    sequence (``dataset.get_mesh``) and all its cached occupancy points / labels (T, Q, 3) / (T, Q).

    Written into ``out_dir`` (each atomically):

    * ``items.jsonl``: one line per finished item (name, the three frame means, per-frame lists, vertex / face
      counts), rewritten after every item, so a crash keeps everything finished before it; with ``resume`` a
      rerun into the same folder keeps the rows already there (matched by name) and computes only the others;
    * ``completion_config.json``: the settings; resuming a folder written with other settings is an error;
    * ``metrics.json``: :func:`summarize_rows` of all items, and ``table2.md``: `format_table2` of the means;
    * ``previews/<name>.png`` for the first ``save_previews`` completed items: rows input points, completed
      mesh, ground truth, on one camera.

    Args:
        stage1: the frozen `Stage1` of completion checkpoints.
        dataset: a `FourDDataset` (``get_mesh``, ``get_arrays``, ``names``).
        empty_surface: an item whose SDF has no surface is "record"ed (a row with ``error``, left out of the means,
            counted in ``num_empty``) or "raise"s `EmptySurfaceError`.
        seed: seed of the surface sampling of Chamfer-L1 (one generator per item, seeded ``[seed, index]``).
        method_name: the row name in the table.
        resume: skip the items already in ``out_dir/items.jsonl`` (their rows are kept); False recomputes all.
        inputs: what else determines the results (the dataset's settings, split and items; JSON-able), recorded
            in ``completion_config.json`` with the settings: resuming with other inputs is refused too.
        Other options: :func:`complete` and `completion_metrics`.

    Returns:
        ``{"metrics": summary dict, "items": path, "metrics_file": path, "table": path, "table_markdown": str,
        "previews": [paths]}``.
    """
    if empty_surface not in ("record", "raise"):
        raise ValueError(f"empty_surface must be 'record' or 'raise', got {empty_surface!r}")
    if max_items is not None and max_items < 1:
        raise ValueError(f"max_items must be >= 1 or None, got {max_items}")
    if len(dataset) == 0:
        raise ValueError("dataset: the split to evaluate is empty")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    items_path = out_dir / "items.jsonl"
    settings = {"resolution": resolution, "num_surface_points": num_surface_points, "motion_centers": motion_centers,
                "method": method, "precision": precision, "seed": seed, "stage1_sha256": stage1.fingerprint(),
                "inputs": inputs}
    earlier = {}
    if resume:
        _check_settings(out_dir / "completion_config.json", settings)
        earlier = {r["name"]: r for r in _read_rows(items_path)}
    else:
        _write_json(out_dir / "completion_config.json", settings)
    device = stage1.device
    count = len(dataset) if max_items is None else min(max_items, len(dataset))
    rows, previews = [], []
    for i in range(count):
        name = dataset.names[i]
        if name in earlier:  # finished in an earlier run
            rows.append(earlier[name])
            preview = out_dir / "previews" / f"{name}.png"
            if "error" not in earlier[name] and len(previews) < save_previews and preview.is_file():
                previews.append(str(preview))
            continue
        arrays = dataset.get_arrays(i)
        gt = dataset.get_mesh(i)
        for key in ("input_points", "occupancy_points", "occupancy", "times"):
            if key not in arrays:
                raise ValueError(f"{dataset.path(i)}: cache item has no {key!r} (preprocess with completion inputs)")
        inputs = torch.as_tensor(arrays["input_points"], dtype=torch.float32, device=device)  # (T, I, 3)
        try:
            out = complete(stage1, inputs, resolution=resolution, times=torch.as_tensor(arrays["times"]),
                           motion_centers=motion_centers, method=method, batch_points=batch_points,
                           precision=precision)
        except EmptySurfaceError as exc:
            if empty_surface == "raise":
                raise EmptySurfaceError(f"item {name!r}: {exc}") from exc
            log.warning("completion of %s: %s", name, exc)
            rows.append({"name": name, "error": str(exc)})
            _write_rows(items_path, rows)
            continue
        seq = out["sequence"]
        m = completion_metrics(seq, gt, arrays["occupancy_points"], np.asarray(arrays["occupancy"]) > 0.5,
                               num_surface_points=num_surface_points, rng=np.random.default_rng([seed, i]))
        rows.append({"name": name, **m, "num_vertices": seq.num_vertices, "num_faces": int(len(seq.faces)),
                     "num_frames": seq.num_frames})
        _write_rows(items_path, rows)
        log.info("completion %d/%d %s: IoU %.3f, Chamfer-L1 %.4f, correspondence %.4f", i + 1, count, name,
                 m["iou"], m["chamfer_l1"], m["correspondence"])
        if len(previews) < save_previews:
            from fourd.io.preview import save_comparison

            previews.append(str(save_comparison(
                out_dir / "previews" / f"{name}.png",
                [("input points", arrays["input_points"]), ("completed (one mesh, skinned)", seq),
                 ("ground truth", gt)],
                num_frames=preview_frames, size=preview_size, share_camera=True)))
    summary = summarize_rows(rows)
    summary.update(resolution=resolution, num_surface_points=num_surface_points, motion_centers=motion_centers,
                   sdf_checkpoint=(stage1.sources.get("sdf") or {}).get("path"),
                   deformation_checkpoint=(stage1.sources.get("deformation") or {}).get("path"))
    _write_json(out_dir / "metrics.json", summary)
    table = format_table2({method_name: summary})
    with atomic_path(out_dir / "table2.md") as tmp:
        tmp.write_text(table + "\n")
    return {"metrics": summary, "items": str(items_path), "metrics_file": str(out_dir / "metrics.json"),
            "table": str(out_dir / "table2.md"), "table_markdown": table, "previews": previews}
