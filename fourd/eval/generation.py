"""Generation evaluation (paper Table 1): sample sequences from a stage-2 model, score them against a test split.

Protocol (:func:`evaluate_generation`)
    1. Draw ``S = round(multiple * R)`` latents from the diffusion model (``module.sample``, in batches of
       ``sample_batch_size``; batch ``b`` uses seed ``seed + b``, so the latents are reproducible).
    2. Decode each latent with ``module.decode(z, T, resolution=...)``: ONE frame-0 mesh extraction, then
       skinning for every frame. The wall time of that call (mesh extraction + skinning) is the paper's
       *Time* column: ``time_mean`` / ``time_std`` over the decoded samples, in seconds per sample.
    3. Sample ``num_points`` area-uniform surface points on every frame of every generated and every
       reference sequence (:func:`fourd.eval.metrics.sample_sequence_points`) and compute MMD / COV / 1-NNA
       (:func:`fourd.eval.metrics.generation_metrics`) under the chosen normalisation.
    4. With ``train`` (the training split): the memorisation check. The same points are sampled on every training
       sequence; each sample's nearest training sequence (name, 4D distance) is reported beside the test split's
       own nearest-training distances (:func:`fourd.eval.memorisation.memorisation_report`), and a preview row puts
       each sample next to its nearest training sequence.

Failures
    A latent whose SDF has no zero level set decodes to no surface (``decode`` raises ``ValueError``). It
    counts as a *failure*: ``failures`` in the result and ``metrics.json``, with the sample indices in
    ``failed_indices``. Failed samples are **excluded** from the metrics (their point sets do not exist) and
    from the time statistics, so the metrics stay defined while one sample decodes; the metrics are then those
    of ``num_samples - failures`` samples (``num_scored``), which is why the count is always reported next to
    them. When every sample fails, ``mmd`` / ``cov`` / ``1nna`` are ``None`` (``null`` in JSON, ``-`` in the
    table) and ``status`` says why; nothing is invented.

Outputs in ``out_dir`` (each written atomically as soon as it is finished)
    ``generation_config.json``  the settings; a rerun into the same folder with other settings is an error;
    ``latents.npz``             ``z`` (S, D) float32, all drawn latents;
    ``samples/sample_<i>.npz``  per sample: ``ok``, ``time``, ``latent`` (D,), ``points`` (T, P, 3) float32
                                (and ``vertices`` (T, N, 3) / ``faces`` (F, 3) with ``save_meshes``);
    ``references/ref_<j>.npz``  per reference: ``name``, ``points`` (T, P, 3) float32, ``frames`` (T,);
    ``metrics.json``, ``table1.md``, ``tensorboard/`` (tags ``test/mmd``, ``test/cov``, ``test/1nna``,
    ``test/time_per_sample``);
    with ``train``: ``train/train_<j>.npz`` (the training points, as the references), ``memorisation.json``
    (the report; its summary also in ``metrics.json``) and ``memorisation/sample_<i>.png`` (a sample above its
    nearest training sequence, for the first ``memorisation_previews`` scored samples).
    A rerun with the same ``out_dir`` reuses every finished sample and reference file (resume after a crash).
"""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path
from typing import Dict, Optional

import numpy as np
import torch

from fourd.data.formats import atomic_path
from fourd.eval.metrics import NORMALIZATIONS, generation_metrics, sample_sequence_points
from fourd.eval.tables import format_table1

__all__ = ["evaluate_generation", "reference_frames", "load_scored_points"]

log = logging.getLogger(__name__)


def reference_frames(available: int, num_frames: int) -> np.ndarray:
    """Frame indices (num_frames,) int64 of a reference with ``available`` frames, spread evenly over it.

    The generated sequence is decoded at ``linspace(0, 1, num_frames)``; the reference frames matched to it by
    index are ``round(linspace(0, available - 1, num_frames))`` (all frames when the counts agree).
    """
    if available < 1 or num_frames < 1:
        raise ValueError(f"need at least one frame, got available={available}, num_frames={num_frames}")
    return np.round(np.linspace(0, available - 1, num_frames)).astype(np.int64)


def _save_npz(path: Path, **arrays) -> None:
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)


def _load_npz(path: Path) -> Optional[Dict[str, np.ndarray]]:
    """The arrays of ``path``, or None when it is missing or unreadable (a half-written file is redone)."""
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except Exception:  # noqa: BLE001 - any unreadable file is simply recomputed
        log.warning("%s is unreadable; recomputing it", path)
        return None


def _write_json(path: Path, value) -> None:
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(value, indent=1))


def _check_settings(out_dir: Path, settings: dict) -> None:
    file = out_dir / "generation_config.json"
    if file.is_file():
        old = json.loads(file.read_text())
        if old != settings:
            diff = {k: (old.get(k), settings.get(k)) for k in set(old) | set(settings) if old.get(k) != settings.get(k)}
            raise ValueError(f"out_dir {str(out_dir)!r} holds a generation evaluation with other settings "
                             f"(old, new): {diff}; use a fresh out_dir or the same settings to resume")
    else:
        _write_json(file, settings)


def _reference_points(reference, out_dir: Path, *, num_frames: int, num_points: int, seed: int,
                      progress: bool, kind: str = "ref") -> np.ndarray:
    """(R, T, P, 3) float32 surface points of every reference (kind "ref", in ``references/``) or training sequence
    (kind "train", in ``train/``), one cached file per sequence."""
    out = np.empty((len(reference), num_frames, num_points, 3), dtype=np.float32)
    folder, stream = {"ref": ("references", 1), "train": ("train", 3)}[kind]
    it = range(len(reference))
    if progress:
        from tqdm.auto import tqdm

        it = tqdm(it, desc=f"{folder} points", unit="seq", leave=False)
    for j in it:
        name = str(reference.names[j]) if hasattr(reference, "names") else str(j)
        file = out_dir / folder / f"{kind}_{j:05d}.npz"
        cached = _load_npz(file)
        if cached is not None and str(cached["name"]) == name and cached["points"].shape == out.shape[1:]:
            out[j] = cached["points"]
            continue
        seq = reference.get_mesh(j)
        frames = reference_frames(seq.num_frames, num_frames)
        pts = sample_sequence_points(seq.vertices[frames], seq.faces, num_points,
                                     rng=np.random.default_rng([seed, stream, j]))
        _save_npz(file, name=np.array(name), points=pts, frames=frames)
        out[j] = pts
    return out


def _latents(module, out_dir: Path, num: int, *, batch_size: int, seed: int, condition, sampler) -> np.ndarray:
    """(num, D) float32 latents, drawn once and kept in ``latents.npz``."""
    file = out_dir / "latents.npz"
    cached = _load_npz(file)
    if cached is not None and cached["z"].shape[0] == num:
        return cached["z"]
    parts = []
    for b, i0 in enumerate(range(0, num, batch_size)):
        n = min(batch_size, num - i0)
        cond = None if condition is None else condition(i0, n)
        parts.append(module.sample(n, condition_points=cond, seed=seed + b, sampler=sampler).float().cpu().numpy())
    z = np.concatenate(parts).astype(np.float32)
    _save_npz(file, z=z)
    return z


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def load_scored_points(out_dir) -> Dict[str, np.ndarray]:
    """The finished per-sample files of ``out_dir/samples``: ``points`` (S', T, P, 3) of the decoded samples,
    ``indices`` (S',) of those samples, ``failed`` (F,) indices of the samples with no surface."""
    files = sorted(Path(out_dir, "samples").glob("sample_*.npz"))
    pts, idx, failed = [], [], []
    for f in files:
        d = _load_npz(f)
        if d is None:
            continue
        i = int(f.stem.split("_")[1])
        if bool(d["ok"]):
            pts.append(d["points"])
            idx.append(i)
        else:
            failed.append(i)
    return {"points": np.stack(pts) if pts else np.zeros((0, 0, 0, 3), np.float32),
            "indices": np.asarray(idx, np.int64), "failed": np.asarray(failed, np.int64)}


def _write_memorisation(out_dir: Path, report: dict, scored: np.ndarray, train, *, previews: int) -> dict:
    """memorisation.json (per sample: index, nearest training name and distance) and the preview rows; returns
    the summary for metrics.json and the paths."""
    from fourd.data.formats import MeshSequence
    from fourd.io.preview import save_comparison

    per_sample = [{"sample": int(i), "nearest_train": name, "distance": d}
                  for i, name, d in zip(scored, report["nearest_train_name"], report["nearest_train_distance"])]
    file = out_dir / "memorisation.json"
    _write_json(file, dict(report, samples=per_sample))
    folder = out_dir / "memorisation"
    for k in range(min(previews, len(scored))):
        i = int(scored[k])
        d = _load_npz(out_dir / "samples" / f"sample_{i:05d}.npz")
        sample = MeshSequence(d["vertices"], d["faces"]) if "vertices" in d else d["points"]
        j = int(report["nearest_train_index"][k])
        save_comparison(folder / f"sample_{i:05d}.png", [
            (f"sample {i}", sample),
            (f"nearest training sequence: {report['nearest_train_name'][k]} "
             f"(4D distance {report['nearest_train_distance'][k]:.4g})", train.get_mesh(j)),
        ])
    summary = {k: report[k] for k in ("sample_quantiles", "reference_quantiles", "fraction_below_reference_min")}
    return {"memorisation": summary, "memorisation_report": str(file), "memorisation_previews": str(folder)}


def evaluate_generation(
    module,
    reference,
    *,
    out_dir,
    multiple: float = 1.0,
    num_points: int = 2048,
    num_frames: Optional[int] = None,
    resolution: int = 128,
    method: str = "hierarchical",
    normalization: str = "paper",
    chunk_size: Optional[int] = None,
    max_elements: Optional[int] = None,
    sample_batch_size: int = 16,
    sampler: Optional[dict] = None,
    save_meshes: bool = False,
    device=None,
    seed: int = 0,
    progress: bool = True,
    method_name: str = "Ours",
    backend: str = "auto",
    train=None,
    memorisation_previews: int = 8,
) -> dict:
    """Paper Table 1 for one stage-2 model: MMD / COV / 1-NNA of generated sequences against ``reference``.

    Args:
        module: a `fourd.systems.diffusion.LatentDiffusionModule` (anything with its ``sample(n, *,
            condition_points, seed, sampler) -> (n, D)`` and ``decode(z (D,), T, *, resolution, method) ->
            {"sequence": MeshSequence}``); moved to ``device``. A point-cloud-conditional model is conditioned on
            the references' ``condition_points`` in turn (sample i on reference i mod R).
        reference: the reference split, a `fourd.data.datamodule.FourDDataset` (``len``, ``names``,
            ``get_mesh(j) -> MeshSequence`` with vertices (T_ref, N, 3)); must not be empty.
        out_dir: folder of the outputs (see the module docstring); reused to resume.
        multiple: generate ``round(multiple * len(reference))`` sequences (at least 1).
        num_points: surface points per frame (2,048 in the paper).
        num_frames: frames T of every sequence; default the first reference's frame count. References with
            another count are resampled evenly (:func:`reference_frames`).
        resolution, method: mesh extraction grid and method of the frame-0 extraction.
        normalization: ``"paper"`` (default), ``"hyperdiffusion"`` or ``"none"``
            (`fourd.eval.metrics.normalize_sequences`).
        chunk_size, max_elements, backend: the distance computation (`fourd.eval.metrics.pairwise_chamfer`).
        sample_batch_size: latents drawn per ``module.sample`` call.
        sampler: overrides of the module's sampler settings (``{"name", "steps", "eta", "guidance_scale"}``).
        save_meshes: also store each decoded sequence's vertices and faces in its sample file.
        device: where sampling, decoding and distances run; default CUDA when available, else CPU.
        seed: seeds the latents and the surface sampling.
        progress: tqdm progress bars.
        method_name: the row name in ``table1.md``.
        train: optional training split (same interface as ``reference``): adds the memorisation check.
        memorisation_previews: preview PNGs written for the first this many scored samples (0: none).

    Returns:
        dict: ``mmd`` (raw 4D Chamfer units), ``cov``, ``1nna`` (fractions; None when no sample decoded),
        ``time_mean``, ``time_std`` (seconds per sample, mesh extraction + skinning), ``num_samples``,
        ``num_scored``, ``num_refs``, ``failures``, ``failed_indices``, ``normalization``, ``status``, and the
        paths ``metrics``, ``table``, ``tensorboard``; with ``train``, ``memorisation`` (the summary: quantiles and
        ``fraction_below_reference_min``) and the paths ``memorisation_report`` and ``memorisation_previews``.
    """
    if normalization not in NORMALIZATIONS:
        raise ValueError(f"normalization must be one of {NORMALIZATIONS}, got {normalization!r}")
    if len(reference) == 0:
        raise ValueError("reference: the reference split is empty; nothing to evaluate against")
    if not (multiple > 0 and math.isfinite(multiple)):
        raise ValueError(f"multiple must be a positive number, got {multiple}")
    if num_points < 1:
        raise ValueError(f"num_points must be >= 1, got {num_points}")
    if sample_batch_size < 1:
        raise ValueError(f"sample_batch_size must be >= 1, got {sample_batch_size}")
    if train is not None and len(train) == 0:
        raise ValueError("train: the training split is empty; nothing to check memorisation against")
    if memorisation_previews < 0:
        raise ValueError(f"memorisation_previews must be >= 0, got {memorisation_previews}")
    device = torch.device(device) if device is not None else torch.device("cuda" if torch.cuda.is_available() else "cpu")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    R = len(reference)
    S = max(1, int(round(multiple * R)))
    T = int(num_frames) if num_frames is not None else int(reference.get_mesh(0).num_frames)
    if T < 1:
        raise ValueError(f"num_frames must be >= 1, got {T}")
    _check_settings(out_dir, {
        "num_samples": S, "num_refs": R, "num_frames": T, "num_points": num_points, "resolution": resolution,
        "method": method, "seed": seed, "sampler": dict(sampler or {}), "sample_batch_size": sample_batch_size,
        "references": [str(n) for n in getattr(reference, "names", range(R))],
        "checkpoint": str(getattr(module, "checkpoint_path", None)),
    })

    module = module.to(device).eval()
    condition = None
    if getattr(module, "condition_encoder", None) is not None:
        def condition(i0: int, n: int) -> torch.Tensor:
            pts = [torch.as_tensor(reference[(i0 + k) % R]["condition_points"]) for k in range(n)]
            return torch.stack(pts).float().to(device)  # (n, C, 3)

    ref_points = _reference_points(reference, out_dir, num_frames=T, num_points=num_points, seed=seed,
                                   progress=progress)
    train_points = None if train is None else _reference_points(
        train, out_dir, num_frames=T, num_points=num_points, seed=seed, progress=progress, kind="train")
    with torch.inference_mode():
        z = _latents(module, out_dir, S, batch_size=sample_batch_size, seed=seed, condition=condition, sampler=sampler)
        it = range(S)
        if progress:
            from tqdm.auto import tqdm

            it = tqdm(it, desc="generated samples", unit="seq", leave=False)
        for i in it:
            file = out_dir / "samples" / f"sample_{i:05d}.npz"
            if _load_npz(file) is not None:
                continue  # finished in an earlier run
            zi = torch.as_tensor(z[i], device=device)
            _sync(device)
            t0 = time.perf_counter()
            try:
                seq = module.decode(zi, T, resolution=resolution, method=method)
                _sync(device)
                elapsed = time.perf_counter() - t0
            except ValueError as exc:
                log.warning("sample %d decodes no surface (%s): counted as a failure", i, exc)
                _save_npz(file, ok=np.array(False), time=np.array(np.nan), latent=z[i], error=np.array(str(exc)))
                continue
            pts = sample_sequence_points(seq.vertices, seq.faces, num_points, rng=np.random.default_rng([seed, 2, i]))
            extra = {"vertices": seq.vertices, "faces": seq.faces} if save_meshes else {}
            _save_npz(file, ok=np.array(True), time=np.array(elapsed), latent=z[i], points=pts, **extra)

    done = load_scored_points(out_dir)
    keep = done["indices"] < S
    gen_points, scored = done["points"][keep], done["indices"][keep]  # (S', T, P, 3), (S',)
    failed = sorted(int(i) for i in done["failed"] if i < S)
    times = np.array([float(_load_npz(out_dir / "samples" / f"sample_{i:05d}.npz")["time"]) for i in scored])

    result = {"mmd": None, "cov": None, "1nna": None,
              "time_mean": float(times.mean()) if len(times) else None,
              "time_std": float(times.std()) if len(times) else None,
              "num_samples": S, "num_scored": int(len(scored)), "num_refs": R, "num_frames": T,
              "num_points": num_points, "failures": len(failed), "failed_indices": failed,
              "normalization": normalization, "resolution": resolution}
    if len(scored):
        train_names = None if train is None else [str(n) for n in getattr(train, "names", range(len(train)))]
        result.update(generation_metrics(gen_points, ref_points, normalization=normalization, chunk_size=chunk_size,
                                         max_elements=max_elements, device=device, progress=progress,
                                         backend=backend, train=train_points, train_names=train_names))
        if train is not None:
            result.update(_write_memorisation(out_dir, result.pop("memorisation"), scored, train,
                                              previews=memorisation_previews))
        result["status"] = "ok" if not failed else (
            f"{len(failed)} of {S} samples decoded no surface and are excluded from the metrics")
    else:
        result["status"] = f"all {S} samples decoded no surface: no metrics (is the model trained?)"
        log.warning("generation evaluation: %s", result["status"])

    metrics_file, table_file = out_dir / "metrics.json", out_dir / "table1.md"
    _write_json(metrics_file, result)
    row = {"mmd": result["mmd"], "cov": result["cov"], "1nna": result["1nna"], "time": result["time_mean"]}
    table = format_table1({method_name: row})
    note = (f"\n\n{S} samples vs {R} references, {T} frames x {num_points} points, normalization "
            f"{normalization!r}, resolution {resolution}; failures (no surface, excluded): {len(failed)}.\n")
    with atomic_path(table_file, suffix=".md") as tmp:
        tmp.write_text(table + note)

    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(out_dir / "tensorboard"))
    try:
        for tag, key in (("test/mmd", "mmd"), ("test/cov", "cov"), ("test/1nna", "1nna"),
                         ("test/time_per_sample", "time_mean")):
            if result[key] is not None:
                writer.add_scalar(tag, result[key], 0)
        writer.add_scalar("test/failures", len(failed), 0)
        writer.add_text("test/table1", table, 0)
    finally:
        writer.close()
    result.update(metrics=str(metrics_file), table=str(table_file), tensorboard=str(out_dir / "tensorboard"))
    return result
