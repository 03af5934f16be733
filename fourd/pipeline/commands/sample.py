"""``command=sample``: unconditional or point-cloud-conditional generation from a stage-2 checkpoint.

Writes into the run folder, per sample as soon as it is decoded (so a crash loses nothing finished)::

    samples/<name>.glb, <name>.anime, <name>.npz, <name>/frame_0000.obj ...   (``formats``, fourd.io.export)
    samples/<name>_latent.npz     z (D,), shape (Ds,), motion (K, Dm), weights (N, K)[, condition (C, 3)]
    previews/<name>.png           frame strip (conditional: the condition point cloud in a row below)
    previews/<name>.gif           every frame
    samples.jsonl                 one line of numbers per sample
and at the end ``samples.png`` (every sample, one row each) and the summary dict (``summary.json``).

The checkpoint decides conditional or not (``module.condition``). Conditions: ``"test_split"`` (the cached
condition points of the first ``num_conditions`` test items of the dataset), or a file (.ply/.xyz/.npy/.obj/.npz):
a mesh gets ``condition_points`` points sampled on its surface, a point cloud is subsampled; both are normalised
like the training data (bounding-box centre to 0, largest side to ``box_size``). Each condition gets
``num_samples`` samples.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

from fourd.data.formats import FormatError, MeshSequence, atomic_path
from fourd.io.export import export_sequence, load_mesh, load_point_cloud
from fourd.io.preview import save_comparison, save_gif
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface
from fourd.pipeline.generate import generate
from fourd.pipeline.retarget import normalise_mesh
from fourd.pipeline.commands import command_device
from fourd.systems.diffusion import LatentDiffusionModule

log = logging.getLogger(__name__)


# ------------------------------------------------------------------------------------------ shared with retarget
def command_dataset(cfg, checkpoint_config: Optional[dict]):
    """The dataset config a command reads items from: ``cfg.dataset`` (``dataset_source: config``) or the one stored
    in the checkpoint (``dataset_source: checkpoint``)."""
    source = cfg.command.dataset_source
    if source == "config":
        return cfg.dataset
    if source == "checkpoint":
        if not checkpoint_config or "dataset" not in checkpoint_config:
            raise ValueError("command.dataset_source=checkpoint, but the checkpoint stores no dataset config")
        return checkpoint_config["dataset"]
    raise ValueError(f"command.dataset_source must be 'config' or 'checkpoint', got {source!r}")


def write_item(out_dir: Path, name: str, seq: MeshSequence, rows: List[Tuple[str, object]], c,
               rig=None) -> Dict[str, object]:
    """Export one sequence (``c.formats`` under ``out_dir/samples`` or ``c.subdir``; ``rigged_glb`` needs ``rig``, a
    `fourd.io.export.RiggedMotion`) with a PNG strip of ``rows`` and a GIF of ``seq`` under ``out_dir/previews``;
    returns the written paths as strings."""
    files = export_sequence(seq, out_dir / c.subdir, name, formats=list(c.formats), fps=float(c.fps), rig=rig)
    written = {k: ([str(p) for p in v] if isinstance(v, list) else str(v)) for k, v in files.items()}
    previews = out_dir / "previews"
    written["png"] = str(save_comparison(previews / f"{name}.png", rows, num_frames=int(c.preview_frames),
                                         size=int(c.preview_size)))
    written["gif"] = str(save_gif(previews / f"{name}.gif", seq, fps=float(c.fps), size=int(c.preview_size)))
    return written


def append_jsonl(path: Path, record: dict) -> None:
    with open(path, "a") as fh:
        fh.write(json.dumps(record, default=str) + "\n")


# ------------------------------------------------------------------------------------------ conditions
def check_resolution(c) -> None:
    """``command.resolution`` must give a grid (>= 2 samples per axis); checked before any checkpoint is loaded."""
    if isinstance(c.resolution, bool) or not isinstance(c.resolution, int) or c.resolution < 2:
        raise ValueError(f"command.resolution={c.resolution!r}: must be an integer >= 2 (grid samples per axis)")


def condition_from_file(path, *, num_points: int, box_size: float, seed: int) -> np.ndarray:
    """(num_points, 3) float32 condition points from a mesh (surface samples) or a point cloud file (subsampled),
    normalised like the training data. A cloud with fewer than ``num_points`` points is resampled with repetition
    (each point at least once), with a warning: the model reads ``num_points`` points, as it was trained."""
    path = Path(path)
    rng = np.random.default_rng(seed)
    mesh = None
    if path.suffix.lower() in (".obj", ".ply", ".off", ".stl", ".glb", ".gltf"):
        try:
            mesh = load_mesh(path)
        except FormatError:
            if path.suffix.lower() not in (".obj", ".ply"):
                raise
    if mesh is not None:
        v, f = mesh
        v, _, _ = normalise_mesh(v, box_size=box_size)
        fi, bary = sample_surface(v, f, num_points, rng)
        return interpolate_surface(v.astype(np.float64), f, fi, bary).astype(np.float32)
    points = load_point_cloud(path)
    points, _, _ = normalise_mesh(points, box_size=box_size)
    if len(points) < num_points:
        log.warning("condition %s has %d points, fewer than command.condition_points=%d; resampling with repetition "
                    "(every point kept, %d repeated)", path, len(points), num_points, num_points - len(points))
        idx = np.concatenate([rng.permutation(len(points)), rng.choice(len(points), size=num_points - len(points))])
        return points[idx]
    idx = rng.choice(len(points), size=num_points, replace=False)
    return points[idx]


def _conditions(cfg, module) -> List[Tuple[str, np.ndarray]]:
    """[(label, points (C, 3) float32)] for a conditional checkpoint, [] for an unconditional one."""
    c = cfg.command
    if module.condition != "pointcloud":
        if c.condition is not None:
            raise ValueError(f"command.condition={c.condition!r}, but {module.checkpoint_path} is unconditional")
        return []
    if c.condition is None:
        raise ValueError(f"{module.checkpoint_path} is point-cloud conditional: set command.condition to "
                         "'test_split' or a point cloud / mesh file")
    if c.condition == "test_split":
        from fourd.data.datamodule import FourDDataModule

        ds = FourDDataModule(command_dataset(cfg, module.fourd_config), seed=cfg.seed, progress=False).dataset("test")
        if len(ds) == 0:
            raise ValueError("command.condition=test_split: the dataset's test split is empty")
        count = min(int(c.num_conditions), len(ds))
        return [(ds.names[i], ds.get_arrays(i)["condition_points"].astype(np.float32)) for i in range(count)]
    path = Path(c.condition)
    if not path.is_file():
        raise ValueError(f"command.condition={c.condition!r}: no such file (or use 'test_split')")
    return [(path.stem, condition_from_file(path, num_points=int(c.condition_points), box_size=float(c.box_size),
                                            seed=int(c.seed)))]


# ------------------------------------------------------------------------------------------ command
def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    check_resolution(c)
    module = LatentDiffusionModule.load_from_checkpoint(c.checkpoint, map_location=command_device(cfg),
                                                        prefer=c.prefer)
    conditions = _conditions(cfg, module)
    sampler = {k: v for k, v in dict(c.sampler or {}).items() if v is not None}
    jobs: List[Tuple[Optional[str], Optional[np.ndarray]]] = (
        [(label, pts) for label, pts in conditions for _ in range(int(c.num_samples))] if conditions
        else [(None, None)] * int(c.num_samples))
    run_dir = Path(run_dir)
    log_file = run_dir / "samples.jsonl"
    records, overview = [], []
    batch = max(1, int(c.batch_size))
    for b, start in enumerate(range(0, len(jobs), batch)):
        chunk = jobs[start : start + batch]
        cond = None
        if conditions:
            cond = torch.as_tensor(np.stack([p for _, p in chunk]), device=module.device)
        samples = generate(module, len(chunk), num_frames=int(c.num_frames), resolution=int(c.resolution),
                           seed=int(c.seed) + b, condition_points=cond, method=c.method, mode=c.mode,
                           sampler=sampler, batch_points=int(c.batch_points), precision=c.precision)
        for j, (smp, (label, pts)) in enumerate(zip(samples, chunk)):
            name = f"sample_{start + j:03d}"
            rec = {"name": name, "condition": label, "extract_seconds": smp.extract_seconds,
                   "total_seconds": smp.total_seconds, "error": smp.error}
            shape, motion = module.split_latent(torch.as_tensor(smp.latent)[None])
            arrays = {"z": smp.latent, "shape": shape[0].numpy(), "motion": motion[0].numpy()}
            if pts is not None:
                arrays["condition"] = pts
            if smp.sequence is not None:
                arrays["weights"] = smp.weights
                seq = smp.sequence
                rows = [(f"{name}", seq)]
                if pts is not None:
                    rows.append((f"condition: {label}", np.repeat(pts[None], min(seq.num_frames, int(c.preview_frames)), 0)))
                rec["files"] = write_item(run_dir, name, seq, rows, c, rig=smp.rig)
                rec.update(num_vertices=seq.num_vertices, num_faces=int(len(seq.faces)), num_frames=seq.num_frames)
                overview += rows
            latent_file = run_dir / c.subdir / f"{name}_latent.npz"
            with atomic_path(latent_file, suffix=".npz") as tmp, open(tmp, "wb") as fh:
                np.savez(fh, **arrays)
            rec["latent_file"] = str(latent_file)
            append_jsonl(log_file, rec)
            records.append(rec)
    ok = [r for r in records if r["error"] is None]
    result = {
        "checkpoint": module.checkpoint_path, "conditional": bool(conditions), "mode": c.mode,
        "num_requested": len(jobs), "num_generated": len(ok), "num_failed": len(records) - len(ok),
        "mean_extract_seconds": float(np.mean([r["extract_seconds"] for r in ok])) if ok else None,
        "mean_total_seconds": float(np.mean([r["total_seconds"] for r in ok])) if ok else None,
        "samples": records,
    }
    if overview:
        result["overview"] = str(save_comparison(run_dir / "samples.png", overview, num_frames=int(c.preview_frames),
                                                 size=int(c.preview_size)))
    if not ok:
        result["warning"] = "no sample decoded to a surface (an undertrained model?): see samples[*].error"
        (run_dir / "summary.json").write_text(json.dumps(result, indent=1, default=str))
        raise RuntimeError(f"all {len(records)} samples failed ({records[0]['error'] if records else 'none requested'}); "
                           f"details in {run_dir / 'summary.json'}")
    return result
