"""``command=sample``: unconditional or point-cloud-conditional generation from a stage-2 checkpoint.

Writes into the run folder, per sample as soon as it is decoded (so a crash loses nothing finished)::

    samples/<name>.glb, <name>.anime, <name>.npz, <name>/frame_0000.obj ...   (``formats``, fourd.io.export)
    samples/<name>_latent.npz     z (D,), shape (Ds,), motion (K, Dm), weights (N, K)[, condition (C, 3)]
    previews/<name>.png           frame strip (conditional: the condition point cloud in a row below)
    previews/<name>.gif           every frame
    samples.jsonl                 one line per sample: "status" "incomplete" while its files are written, then
                                  "complete" with its numbers and files (conditional: ``condition_chamfer_l1``,
                                  the frame-0 Chamfer-L1 to its condition's points, `fourd.eval.condition`)
    sample_config.json            everything that determines the samples (checkpoint sha256, seeds, sizes, ...)
and at the end ``samples.png`` (every sample, one row each) and the summary dict (``summary.json``). A conditional
run's summary has ``condition_fidelity``: the mean frame-0 Chamfer-L1 of the samples to their conditions beside the
same figure for the model's unconditional output and for the stage-1 reconstruction of each test_split item
(``condition_references``; `fourd.eval.condition`).

A rerun into the same folder resumes: it needs the same ``sample_config.json`` (else it is refused, naming what
differs), keeps the complete samples whose files are all there, and redoes the others (each batch is seeded, so a
redone sample is the one the first run would have written).

The checkpoint decides conditional or not (``module.condition``). Conditions: ``"test_split"`` (the cached
condition points of the first ``num_conditions`` test items of the dataset), or a file (.ply/.xyz/.npy/.obj/.npz):
a mesh gets ``condition_points`` points sampled on its surface, a point cloud is subsampled; both are normalised
like the training data (bounding-box centre to 0, largest side to ``box_size``). Each condition gets
``num_samples`` samples.
"""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path
from typing import Dict, List, Optional, Tuple

import numpy as np
import torch

from fourd.config import ConfigError, InputError, check_size
from fourd.data.formats import FormatError, MeshSequence, atomic_path
from fourd.eval.condition import condition_references, summarise, surface_chamfer
from fourd.io.export import MESH_EXTENSIONS, POINT_CLOUD_EXTENSIONS, export_sequence, load_mesh, load_point_cloud
from fourd.io.preview import save_comparison, save_gif
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface
from fourd.pipeline.commands import (check_choice, check_count, check_formats, check_number, check_resolution,
                                     check_sampler_overrides, checkpoint_sha256, command_device, read_jsonl,
                                     stored_dataset, user_array_cap, user_file, write_jsonl)
from fourd.pipeline.generate import GENERATION_MODES, check_sampler, generate
from fourd.pipeline.retarget import normalise_mesh
from fourd.systems.diffusion import LatentDiffusionModule

log = logging.getLogger(__name__)

DATASET_SOURCES = ("config", "checkpoint")


class NoSampleDecoded(InputError, RuntimeError):
    """Every sample of a run decoded to no surface: the checkpoint (an undertrained model?) gives nothing to export."""


# ------------------------------------------------------------------------------------------ shared with retarget
def command_dataset(cfg, checkpoint_config: Optional[dict], source: str = "the checkpoint"):
    """The dataset config a command reads items from: ``cfg.dataset`` (``dataset_source: config``) or the one the
    checkpoint was trained on (``dataset_source: checkpoint``; `fourd.pipeline.commands.stored_dataset`)."""
    choice = cfg.command.dataset_source
    check_choice("command.dataset_source", choice, DATASET_SOURCES)
    if choice == "config":
        return cfg.dataset
    if not checkpoint_config or "dataset" not in checkpoint_config:
        raise InputError(f"command.dataset_source=checkpoint, but {source} stores no dataset config")
    return stored_dataset(checkpoint_config["dataset"], cfg.dataset, source)


def check_export_settings(c) -> None:
    """The export and preview settings shared by sample and retarget."""
    check_count("command.preview_frames", c.preview_frames)
    check_count("command.preview_size", c.preview_size, low=8)
    check_number("command.fps", c.fps)
    if not str(c.subdir).strip() or Path(str(c.subdir)).is_absolute() or ".." in Path(str(c.subdir)).parts:
        raise ConfigError("command.subdir", c.subdir, "must be a folder name inside the run folder")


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


def files_present(record: dict) -> bool:
    """Whether every file a record lists (``files``, ``latent_file``) exists."""
    paths = [record.get("latent_file")] if record.get("latent_file") else []
    for value in (record.get("files") or {}).values():
        paths += value if isinstance(value, list) else [value]
    return all(Path(p).is_file() for p in paths)


# ------------------------------------------------------------------------------------------ conditions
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


def _conditions(cfg, module) -> List[Tuple[str, np.ndarray, Optional[np.ndarray]]]:
    """[(label, points (C, 3) float32, the item's frame-0 vertices (N, 3) for test_split, else None)] for a
    conditional checkpoint, [] for an unconditional one."""
    c = cfg.command
    if module.condition != "pointcloud":
        if c.condition is not None:
            raise ConfigError("command.condition", c.condition, f"{module.checkpoint_path} is unconditional")
        return []
    if c.condition is None:
        raise ConfigError("command.condition", None, f"{module.checkpoint_path} is point-cloud conditional: set "
                                                     "it to 'test_split' or a point cloud / mesh file")
    if c.condition == "test_split":
        from fourd.data.datamodule import FourDDataModule

        dataset = command_dataset(cfg, module.fourd_config, module.checkpoint_path)
        ds = FourDDataModule(dataset, seed=cfg.seed, progress=False).dataset("test")
        if len(ds) == 0:
            raise InputError("command.condition=test_split: the dataset's test split is empty")
        count = min(int(c.num_conditions), len(ds))
        out = []
        for i in range(count):
            a = ds.get_arrays(i)
            out.append((ds.names[i], a["condition_points"].astype(np.float32),
                        np.asarray(a["mesh_vertices"][0, a["vertex_indices"]], np.float32)))
        return out
    path = Path(c.condition)
    try:
        points = condition_from_file(path, num_points=int(c.condition_points), box_size=float(c.box_size),
                                     seed=int(c.seed))
    except ValueError as exc:  # FormatError included: the file's content
        raise InputError(f"command.condition={str(path)!r}: {exc}") from None
    return [(path.stem, points, None)]


# ------------------------------------------------------------------------------------------ command
def check(cfg) -> None:
    """The settings of ``command=sample``, before any checkpoint or file is read."""
    c, limits = cfg.command, cfg.limits
    check_resolution(cfg)
    check_size("command.num_frames", c.num_frames, int(limits.frames), "limits.frames")
    for key in ("num_samples", "batch_size", "num_conditions"):
        check_count(f"command.{key}", c[key])
    for key in ("batch_points", "condition_points", "condition_metric_points"):
        check_size(f"command.{key}", c[key], int(limits.points), "limits.points")
    check_choice("command.method", c.method, ("hierarchical", "dense"))
    check_choice("command.mode", c.mode, GENERATION_MODES)
    check_choice("command.precision", c.precision, ("fp32", "bf16", "fp16"))
    check_choice("command.prefer", c.prefer, ("best", "last"))
    check_choice("command.dataset_source", c.dataset_source, DATASET_SOURCES)
    check_number("command.box_size", c.box_size, high=1.0)
    check_formats("command.formats", c.formats)
    check_export_settings(c)
    check_sampler_overrides(cfg)
    if c.condition is not None and c.condition != "test_split":
        suffixes = tuple(sorted(set(POINT_CLOUD_EXTENSIONS + MESH_EXTENSIONS)))
        user_file(c.condition, "command.condition", suffixes=suffixes, max_bytes=user_array_cap(cfg))


def _settings(cfg, module, sampler: dict, conditions) -> dict:
    """Everything that determines the samples of this run (what ``sample_config.json`` records)."""
    c = cfg.command
    return {"checkpoint": str(module.checkpoint_path), "checkpoint_sha256": checkpoint_sha256(module.checkpoint_path),
            "seed": int(c.seed), "num_samples": int(c.num_samples), "batch_size": int(c.batch_size),
            "num_frames": int(c.num_frames), "resolution": int(c.resolution), "method": c.method, "mode": c.mode,
            "batch_points": int(c.batch_points), "precision": c.precision, "sampler": sampler,
            "conditions": [[label, hashlib.sha256(np.ascontiguousarray(p).tobytes()).hexdigest()]
                           for label, p, _ in conditions],
            "condition_metric_points": int(c.condition_metric_points),
            "formats": list(c.formats), "subdir": str(c.subdir)}


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    module = LatentDiffusionModule.load_from_checkpoint(c.checkpoint, map_location=command_device(cfg),
                                                        prefer=c.prefer)
    overrides = {k: v for k, v in dict(c.sampler or {}).items() if v is not None}
    sampler = {**module.sampler, **overrides}
    check_sampler(sampler, module.diffusion, "command.sampler" if overrides else f"{module.checkpoint_path}: "
                  "model.sampler", max_steps=int(cfg.limits.sampler_steps))
    conditions = _conditions(cfg, module)
    jobs: List[Tuple[Optional[str], Optional[np.ndarray]]] = (
        [(label, pts) for label, pts, _ in conditions for _ in range(int(c.num_samples))] if conditions
        else [(None, None)] * int(c.num_samples))
    # ---- every input is read and checked: from here on the run folder is written
    run_dir = Path(run_dir)
    from fourd.pipeline.provenance import check_settings_file, write_json

    check_settings_file(run_dir / "sample_config.json", _settings(cfg, module, sampler, conditions), "samples")
    log_file = run_dir / "samples.jsonl"
    done = {r["name"]: r for r in read_jsonl(log_file)
            if r.get("status") == "complete" and "name" in r and files_present(r)}
    if done:
        log.info("%s: keeping %d complete samples of an earlier run", run_dir, len(done))
    records: Dict[str, dict] = {}
    overview = []
    batch = int(c.batch_size)
    for b, start in enumerate(range(0, len(jobs), batch)):
        chunk = jobs[start : start + batch]
        names = [f"sample_{start + j:03d}" for j in range(len(chunk))]
        if all(n in done for n in names):
            for n in names:
                records[n] = done[n]
                overview += _kept_rows(done[n])
            continue
        cond = None
        if conditions:
            cond = torch.as_tensor(np.stack([p for _, p in chunk]), device=module.device)
        samples = generate(module, len(chunk), num_frames=int(c.num_frames), resolution=int(c.resolution),
                           seed=int(c.seed) + b, condition_points=cond, method=c.method, mode=c.mode,
                           sampler=sampler, batch_points=int(c.batch_points), precision=c.precision)
        for name, smp, (label, pts) in zip(names, samples, chunk):
            if name in done:
                records[name] = done[name]
                overview += _kept_rows(done[name])
                continue
            records[name] = {"name": name, "status": "incomplete", "condition": label}
            write_jsonl(log_file, _ordered(records, done))  # a reader (or a rerun) sees it is not finished
            rec = {"name": name, "status": "incomplete", "condition": label, "extract_seconds": smp.extract_seconds,
                   "total_seconds": smp.total_seconds, "error": smp.error}
            shape, motion = module.split_latent(torch.as_tensor(smp.latent)[None])
            arrays = {"z": smp.latent, "shape": shape[0].numpy(), "motion": motion[0].numpy()}
            if pts is not None:
                arrays["condition"] = pts
            if smp.sequence is not None:
                arrays["weights"] = smp.weights
                seq = smp.sequence
                if pts is not None:
                    rec["condition_chamfer_l1"] = surface_chamfer(seq.vertices[0], seq.faces, pts, seed=int(c.seed),
                                                                  num_points=int(c.condition_metric_points))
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
            rec["status"] = "complete"
            records[name] = rec
            write_jsonl(log_file, _ordered(records, done))
    ordered = _ordered(records, {})
    ok = [r for r in ordered if r.get("error") is None]
    result = {
        "checkpoint": module.checkpoint_path, "conditional": bool(conditions), "mode": c.mode,
        "num_requested": len(jobs), "num_generated": len(ok), "num_failed": len(ordered) - len(ok),
        "num_kept": sum(1 for n in records if n in done),
        "mean_extract_seconds": float(np.mean([r["extract_seconds"] for r in ok])) if ok else None,
        "mean_total_seconds": float(np.mean([r["total_seconds"] for r in ok])) if ok else None,
        "samples": ordered,
    }
    if conditions:
        result["condition_fidelity"] = _condition_fidelity(cfg, module, sampler, conditions, ordered)
    if overview:
        result["overview"] = str(save_comparison(run_dir / "samples.png", overview, num_frames=int(c.preview_frames),
                                                 size=int(c.preview_size)))
    if not ok:
        result["warning"] = "no sample decoded to a surface (an undertrained model?): see samples[*].error"
        write_json(run_dir / "summary.json", result)
        raise NoSampleDecoded(f"all {len(ordered)} samples failed ({ordered[0]['error'] if ordered else 'none requested'}); "
                           f"details in {run_dir / 'summary.json'}")
    return result


def _condition_fidelity(cfg, module, sampler: dict, conditions, records: List[dict]) -> dict:
    """The summary's ``condition_fidelity`` (`fourd.eval.condition.summarise`): the samples' mean frame-0
    Chamfer-L1 to their conditions, and with ``command.condition_references`` the same figure for the model's
    unconditional output and the stage-1 reconstruction of each test_split item."""
    c = cfg.command
    figures = [r.get("condition_chamfer_l1") for r in records]
    references = []
    if c.condition_references:
        items = [v0 for _, _, v0 in conditions]
        references = condition_references(
            module, np.stack([p for _, p, _ in conditions]), seed=int(c.seed), sampler=sampler,
            resolution=int(c.resolution), num_points=int(c.condition_metric_points),
            items=items if all(v is not None for v in items) else None, method=c.method,
            batch_points=int(c.batch_points), precision=c.precision)
    out = summarise(figures, references)
    if c.condition_references:
        out["per_condition"] = [{"condition": label, **ref} for (label, _, _), ref in zip(conditions, references)]
    log.info("condition fidelity (frame-0 Chamfer-L1 to the condition points): samples %s, unconditional output %s, "
             "stage-1 reconstruction %s", *(f"{out[k]:.4f}" if out[k] is not None else "-"
                                            for k in ("conditional", "unconditional", "reconstruction")))
    return out


def _ordered(records: Dict[str, dict], kept: Dict[str, dict]) -> List[dict]:
    """The records by sample name: this run's, and the kept ones of an earlier run not reached yet."""
    merged = {**kept, **records}
    return [merged[n] for n in sorted(merged)]


def _kept_rows(record: dict) -> list:
    """Overview rows of a sample kept from an earlier run: its exported ``.npz`` sequence, when there is one."""
    npz = (record.get("files") or {}).get("npz")
    if not npz:
        return []
    from fourd.data.formats import read_npz_sequence

    try:
        return [(record["name"], read_npz_sequence(npz))]
    except FormatError:
        return []
