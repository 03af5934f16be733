"""The cards of each kind of run folder: ``command=sample``, ``generation_metrics``, ``retarget``, ``completion``
and the quickstart (`collect`). Each card holds the sequence and beside it what it is compared with; a comparison
whose file (or dataset item) is absent becomes a view that says why."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Callable, Dict, Optional

import numpy as np

from fourd.data.formats import MeshSequence
from fourd.gallery.cards import Card, Model, RunPage, Section, View
from fourd.gallery.sources import (DatasetItems, dataset_from_config, glb_sequence, has_event_files, load_npz,
                                   locate, read_config, read_json, read_jsonl)

RUN_KINDS = ("quickstart", "sample", "generation_metrics", "retarget", "completion")

# the file that marks each kind of run folder (the quickstart: summary.json with "stages")
_MARKERS = (("sample", "samples.jsonl"), ("retarget", "retarget.jsonl"),
            ("generation_metrics", "generation_config.json"), ("completion", "completion_config.json"))


def detect_kind(run_dir: Path) -> str:
    """Which of `RUN_KINDS` made ``run_dir``; a ValueError naming the folder when none did."""
    if not run_dir.is_dir():
        raise ValueError(f"gallery run folder {run_dir}: no such folder")
    for kind, marker in _MARKERS:
        if (run_dir / marker).is_file():
            return kind
    summary = read_json(run_dir / "summary.json") or {}
    if "stages" in summary and (run_dir / "samples").is_dir():
        return "quickstart"
    raise ValueError(f"gallery run folder {run_dir}: not a run of the quickstart or of evaluate.py command=sample, "
                     f"generation_metrics, retarget or completion (it has none of summary.json with 'stages', "
                     f"{', '.join(m for _, m in _MARKERS)})")


def data_folder(run_dir: Path) -> Path:
    """Where a run's outputs are: the folder itself, or for an evaluate.py run folder whose command wrote to
    ``command.out`` elsewhere, the folder of the ``metrics_file`` / ``metrics`` its summary.json names."""
    if any((run_dir / m).is_file() for _, m in _MARKERS):
        return run_dir
    summary = read_json(run_dir / "summary.json") or {}
    for key in ("metrics_file", "metrics"):
        path = locate(run_dir, summary.get(key)) if isinstance(summary.get(key), str) else None
        if path is not None and any((path.parent / m).is_file() for _, m in _MARKERS):
            return path.parent
    return run_dir


def collect(run_dir, *, dataset=None, dataset_origin: str = "evaluate.py dataset=...") -> RunPage:
    """The `RunPage` of ``run_dir``. ``dataset``: a dataset config to read comparison items from (ground truth,
    condition points, retargeting sources) instead of the one the run recorded; None: the run's own."""
    run_dir = data_folder(Path(run_dir))
    kind = detect_kind(run_dir)
    page = RunPage(kind=kind, run_dir=run_dir, summary=read_json(run_dir / "summary.json"))
    page.tensorboard = run_dir if has_event_files(run_dir) else None
    for rel in (".hydra/config.yaml", ".hydra/overrides.yaml", "config.yaml", "generation_config.json",
                "completion_config.json"):
        if (run_dir / rel).is_file():
            page.configs.append((rel, (run_dir / rel).read_text()))
    if dataset is not None:
        items = DatasetItems(dataset, dataset_origin)
    elif kind == "quickstart":
        stage = next((s for s in ("diffusion", "diffusion_conditional", "sdf") if (run_dir / s / "config.yaml").is_file()),
                     "diffusion")
        items = DatasetItems(*dataset_from_config(run_dir / stage / "config.yaml"))
    else:
        items = DatasetItems(*dataset_from_config(run_dir / ".hydra" / "config.yaml"))
    _COLLECTORS[kind](page, items)
    return page


# --------------------------------------------------------------------------------------------------- helpers
def _exported_view(label: str, role: str, files: Dict[str, Path]) -> View:
    """A command's exported sequence: its animated GLB, else its npz (written as a GLB by the gallery)."""
    from fourd.data.formats import FormatError, read_npz_sequence

    if "glb" in files:
        return View(label, role, Model(glb=files["glb"]))
    if "npz" in files:
        try:
            return View(f"{label} (from its npz)", role, Model(sequence=read_npz_sequence(files["npz"])))
        except (FormatError, ValueError, OSError) as exc:
            return View(label, role, missing=f"{files['npz'].name} does not load ({exc})")
    return View(label, role, missing="no animated GLB or npz in the run folder (command.formats)")


def _exported_sequence(files: Dict[str, Path]) -> Optional[MeshSequence]:
    """The sequence of `_exported_view`, for a strip the gallery renders."""
    from fourd.data.formats import FormatError, read_npz_sequence

    if "glb" in files:
        return glb_sequence(files["glb"])
    try:
        return read_npz_sequence(files["npz"]) if "npz" in files else None
    except (FormatError, ValueError, OSError):
        return None


def _item_view(label: str, role: str, value, reason: Optional[str]) -> View:
    if value is None:
        return View(label, role, missing=reason)
    return View(label, role, Model(points=value) if isinstance(value, np.ndarray) else Model(sequence=value))


def _first_frame(seq: Optional[MeshSequence]) -> Optional[MeshSequence]:
    return None if seq is None else seq.select_frames([0])


def _files(run_dir: Path, recorded: Dict[str, object]) -> Dict[str, Path]:
    out = {}
    for key, value in recorded.items():
        if isinstance(value, str):
            path = locate(run_dir, value)
            if path is not None:
                out[key] = path
    return out


def _inside(run_dir: Path, recorded) -> str:
    """A recorded path shown relative to the run folder when it lies inside it."""
    if not recorded:
        return ""
    try:
        return str(Path(recorded).resolve().relative_to(run_dir.resolve()))
    except ValueError:
        path = locate(run_dir, recorded)
        return str(path.relative_to(run_dir)) if path is not None else str(recorded)


def _rows(*rows) -> Callable[[], list]:
    """Strip rows, each (label, thunk returning a MeshSequence / points or None); rows whose thunk gives None are
    left out, and no strip is made when none is left."""
    def make():
        out = []
        for label, thunk in rows:
            value = thunk()
            if value is not None:
                out.append((label, value))
        return out
    return make


# --------------------------------------------------------------------------------------------------- sample
def _sample(page: RunPage, items: DatasetItems) -> None:
    run_dir = page.run_dir
    cards = []
    for rec in read_jsonl(run_dir / "samples.jsonl"):
        name = str(rec.get("name"))
        files = _files(run_dir, dict(rec.get("files") or {}, latent=rec.get("latent_file")))
        metrics = {k: rec[k] for k in ("extract_seconds", "total_seconds", "num_vertices", "num_faces", "num_frames")
                   if rec.get(k) is not None}
        if rec.get("error"):
            cards.append(Card(name, [View("sample", "sample", missing=f"no surface: {rec['error']}")],
                              metrics=metrics, files=files, failed=True))
            continue
        views = [_exported_view("sample", "sample", files)]
        if rec.get("condition") is not None:
            latent = load_npz(files.get("latent"))
            label = f"condition: {rec['condition']} (points)"
            if latent is not None and "condition" in latent:
                views.append(View(label, "condition", Model(points=latent["condition"])))
            else:
                views.append(View(label, "condition", missing=f"no condition points: {name}_latent.npz is absent"))
            metrics["condition"] = rec["condition"]
        cards.append(Card(name, views, strip=files.get("png"), metrics=metrics, files=files,
                          strip_rows=_rows((name, lambda f=files: _exported_sequence(f)))))
    conditional = any(c.metrics.get("condition") is not None for c in cards)
    intro = ("Each sample beside its condition points." if conditional else
             "Unconditional samples. Their nearest training sequences come from evaluate.py "
             "command=generation_metrics (memorisation.json); command=sample does not compute them.")
    page.sections.append(Section("Conditional samples" if conditional else "Samples", cards, intro))


# --------------------------------------------------------------------------------------------------- generation
def _generation_metrics(page: RunPage, items: DatasetItems) -> None:
    run_dir = page.run_dir
    metrics = read_json(run_dir / "metrics.json") or {}
    keys = ("mmd", "cov", "1nna", "time_mean", "time_std", "num_samples", "num_scored", "num_refs", "failures",
            "normalization", "status")
    if metrics:
        page.tables.append(("Generation metrics (metrics.json)", ["metric", "value"],
                            [[k, metrics[k]] for k in keys if k in metrics]))
    mem = read_json(run_dir / "memorisation.json")
    nearest: Dict[int, dict] = {}
    ref_min = None
    if mem is not None:
        for k, row in enumerate(mem.get("samples", [])):
            index = (mem.get("nearest_train_index") or [None] * (k + 1))[k]
            nearest[int(row["sample"])] = dict(row, train_index=index)
        ref = mem.get("reference_nearest_train_distance") or []
        ref_min = min(ref) if ref else None
        page.tables.append(("Memorisation (memorisation.json)", ["", "value"], [
            ["samples nearer to a training sequence than any test sequence is",
             mem.get("fraction_below_reference_min")],
            *[[f"sample distance {q}", v] for q, v in (mem.get("sample_quantiles") or {}).items()],
            *[[f"test-split distance {q}", v] for q, v in (mem.get("reference_quantiles") or {}).items()]]))
    cards = []
    for path in sorted((run_dir / "samples").glob("sample_*.npz")):
        i = int(path.stem.split("_")[1])
        d = load_npz(path)
        if d is None:
            continue
        title = f"sample {i}"
        if not bool(d.get("ok", False)):
            cards.append(Card(title, [View("sample", "sample", missing=f"no surface: {d.get('error', '')}")],
                              failed=True, files={"npz": path}))
            continue
        if "vertices" in d:
            sample = Model(sequence=MeshSequence(d["vertices"], d["faces"]))
            label, value = "sample", sample.sequence
        else:
            sample = Model(points=d["points"])
            label, value = "sample (its surface points; command.save_meshes=false keeps no mesh)", d["points"]
        views = [View(label, "sample", sample)]
        card_metrics = {"decode seconds (extraction + skinning)": float(d["time"])}
        near, train_pts = nearest.get(i), None
        if mem is None:
            views.append(View("nearest training sequence", "train",
                              missing="no memorisation.json (command.memorisation_split was null)"))
        elif near is None:
            views.append(View("nearest training sequence", "train", missing=f"sample {i} is not in memorisation.json"))
        else:
            tr = load_npz(run_dir / "train" / f"train_{int(near['train_index']):05d}.npz") \
                if near.get("train_index") is not None else None
            nlabel = f"nearest training sequence: {near['nearest_train']} (its surface points)"
            if tr is not None and "points" in tr:
                train_pts = tr["points"]
                views.append(View(nlabel, "train", Model(points=train_pts)))
            else:
                views.append(View(nlabel, "train", missing=f"train/train_{near.get('train_index')}.npz is absent"))
            card_metrics["4D distance to the nearest training sequence"] = near["distance"]
            if ref_min is not None:
                card_metrics["nearer than any test sequence is"] = "yes" if near["distance"] < ref_min else "no"
        strip = run_dir / "memorisation" / f"sample_{i:05d}.png"
        cards.append(Card(title, views, strip=strip if strip.is_file() else None, metrics=card_metrics,
                          files={"npz": path},
                          strip_rows=_rows((title, lambda v=value: v),
                                           ("nearest training sequence", lambda t=train_pts: t))))
    page.sections.append(Section("Samples and their nearest training sequences", cards,
                                 "Each sample beside the training sequence nearest to it in 4D distance (the "
                                 "memorisation check). Points are the surface samples the distances were computed on."))


# --------------------------------------------------------------------------------------------------- retarget
def _source(spec: str, items: DatasetItems, hydra_cfg, *, shape: bool):
    """(label, value or None, reason): what a retarget source spec was: ``sample:<i>``, a sequence .npz, a mesh file
    (shape only) or a dataset item."""
    from fourd.data.formats import FormatError, read_npz_sequence
    from fourd.io.export import MESH_EXTENSIONS, load_mesh

    m = re.fullmatch(r"sample:(\d+)", spec)
    if m:
        command = (hydra_cfg or {}).get("command", {}) if hydra_cfg is not None else {}
        samples_dir = command.get("samples_dir") if command else None
        if not samples_dir:
            return spec, None, f"{spec}: the run's command.samples_dir is unknown (no .hydra/config.yaml)"
        base = Path(samples_dir) / str(command.get("samples_subdir", "samples")) / f"sample_{int(m.group(1)):03d}"
        if not shape and base.with_suffix(".glb").is_file():
            return spec, base.with_suffix(".glb"), None
        spec = str(base.with_suffix(".npz"))
    path = Path(spec)
    if path.suffix.lower() == ".npz" or (shape and path.suffix.lower() in MESH_EXTENSIONS):
        if not path.is_file():
            return spec, None, f"{spec} is not on this machine"
        try:
            if path.suffix.lower() == ".npz":
                seq = read_npz_sequence(path)
            else:
                v, f = load_mesh(path)
                seq = MeshSequence(v[None], f)
        except (FormatError, ValueError) as exc:
            return spec, None, f"{spec} does not load ({exc})"
        return spec, _first_frame(seq) if shape else seq, None
    seq, reason = items.mesh(spec)
    return spec, _first_frame(seq) if shape else seq, reason


def _value_view(label: str, role: str, value, reason) -> View:
    if isinstance(value, Path):
        return View(label, role, Model(glb=value))
    return _item_view(label, role, value, reason)


def _retarget(page: RunPage, items: DatasetItems) -> None:
    run_dir = page.run_dir
    hydra_cfg = read_config(run_dir / ".hydra" / "config.yaml")
    cards = []
    for rec in read_jsonl(run_dir / "retarget.jsonl"):
        name = str(rec.get("name"))
        files = _files(run_dir, dict(rec.get("files") or {}))
        _, motion, m_reason = _source(str(rec.get("motion")), items, hydra_cfg, shape=False)
        _, shape, s_reason = _source(str(rec.get("shape")), items, hydra_cfg, shape=True)
        views = [_exported_view("retargeted", "result", files),
                 _value_view(f"source motion: {rec.get('motion')}", "motion", motion, m_reason),
                 _value_view(f"target shape: {rec.get('shape')}", "shape", shape, s_reason)]
        metrics = {k: rec[k] for k in ("num_vertices", "num_faces", "num_frames", "motion_from_latent") if k in rec}
        cards.append(Card(name, views, strip=files.get("png"), metrics=metrics, files=files,
                          strip_rows=_rows(("retargeted", lambda f=files: _exported_sequence(f)))))
    page.sections.append(Section("Retargeting", cards, "Each result beside the motion it copies and the shape it "
                                                       "animates (frame 0)."))


# --------------------------------------------------------------------------------------------------- completion
def _completion(page: RunPage, items: DatasetItems) -> None:
    run_dir = page.run_dir
    metrics = read_json(run_dir / "metrics.json") or {}
    if metrics:
        page.tables.append(("Completion metrics (metrics.json)", ["metric", "value"],
                            [[k, metrics[k]] for k in ("iou", "chamfer_l1", "correspondence", "num_items",
                                                       "num_completed", "num_empty") if k in metrics]))
    cards = []
    for row in read_jsonl(run_dir / "items.jsonl"):
        name = str(row.get("name"))
        preview = run_dir / "previews" / f"{name}.png"
        preview = preview if preview.is_file() else None
        card_metrics = {k: row[k] for k in ("iou", "chamfer_l1", "correspondence", "num_vertices", "num_frames")
                        if k in row}
        arrays, a_reason = items.arrays(name)
        inputs = None if arrays is None else arrays.get("input_points")
        truth, t_reason = items.mesh(name)
        completed = ("command=completion keeps no completed meshes" +
                     ("; the strip shows this one" if preview else " (nor a strip for this item: command.previews)"))
        if row.get("error"):
            completed = f"no surface: {row['error']}"
        views = [View("completed", "result", missing=completed),
                 _item_view("input points", "input", inputs, a_reason or "the cache item has no input_points"),
                 _item_view("ground truth", "truth", truth, t_reason)]
        cards.append(Card(name, views, strip=preview, metrics=card_metrics, failed=bool(row.get("error")),
                          strip_rows=_rows(("input points", lambda p=inputs: p), ("ground truth", lambda t=truth: t))))
    page.sections.append(Section("Completion", cards, "Each item's noisy input points and its ground truth, with its "
                                                      "metrics (IoU, Chamfer-L1, correspondence error)."))


# --------------------------------------------------------------------------------------------------- quickstart
def _quickstart(page: RunPage, items: DatasetItems) -> None:
    run_dir = page.run_dir
    stages = (page.summary or {}).get("stages") or {}
    page.tables.append(("Stages and times", ["stage", "run folder", "checkpoint used", "seconds"],
                        [[name, _inside(run_dir, s.get("run_dir")), _inside(run_dir, s.get("use")), s.get("seconds")]
                         for name, s in stages.items()] +
                        [["whole quickstart (data, training, samples, retargeting)", "", "",
                          (page.summary or {}).get("seconds")]]))
    page.configs = [(f"{name}/config.yaml", (run_dir / name / "config.yaml").read_text())
                    for name in stages if (run_dir / name / "config.yaml").is_file()] + page.configs

    cards = []
    for glb in sorted((run_dir / "samples").glob("sample_*.glb")):
        name = glb.name[:-len(".glb")]
        if name.endswith(".rigged"):
            continue
        files = {k: p for k, p in (("glb", glb), ("rigged_glb", glb.with_name(f"{name}.rigged.glb")),
                                   ("anime", glb.with_suffix(".anime")), ("npz", glb.with_suffix(".npz")),
                                   ("gif", glb.with_suffix(".gif"))) if p.is_file()}
        cards.append(Card(name, [View("sample", "sample", Model(glb=glb))], files=files,
                          strip_rows=_rows((name, lambda g=glb: glb_sequence(g)))))
    page.sections.append(Section("Samples", cards, "Unconditional samples of the quickstart's diffusion model. "
                                 "(Nearest training sequences: evaluate.py command=generation_metrics.)"))

    cards = []
    for glb in sorted((run_dir / "conditional").glob("*__sample.glb")):
        name = glb.name[:-len("__sample.glb")]
        arrays, a_reason = items.arrays(name)
        points = None if arrays is None else arrays.get("condition_points")
        truth, t_reason = items.mesh(name)
        views = [View("sample", "sample", Model(glb=glb)),
                 _item_view(f"condition: {name} (frame-0 points)", "condition", points, a_reason),
                 _item_view(f"ground truth: {name}", "truth", truth, t_reason)]
        cards.append(Card(f"{name}: conditional sample", views, files={"glb": glb},
                          strip_rows=_rows(("condition (frame-0 points)", lambda p=points: None if p is None else p[None]),
                                           ("sample", lambda g=glb: glb_sequence(g)),
                                           ("ground truth", lambda t=truth: t))))
    if cards or (run_dir / "conditional").is_dir():
        page.sections.append(Section("Conditional samples", cards, "Samples of the point-cloud-conditional model "
                                     "beside their condition points and the test item the points came from."))

    cards = []
    for glb in sorted((run_dir / "retarget").glob("*__with__*.glb")):
        shape_name, motion_name = glb.name[:-len(".glb")].split("__with__", 1)
        motion, m_reason = items.mesh(motion_name)
        shape, s_reason = items.mesh(shape_name)
        shape = _first_frame(shape)
        views = [View("retargeted", "result", Model(glb=glb)),
                 _item_view(f"source motion: {motion_name}", "motion", motion, m_reason),
                 _item_view(f"target shape: {shape_name} (frame 0)", "shape", shape, s_reason)]
        cards.append(Card(f"{shape_name} with the motion of {motion_name}", views,
                          files={k: p for k, p in (("glb", glb), ("npz", glb.with_suffix(".npz"))) if p.is_file()},
                          strip_rows=_rows(("source motion", lambda m=motion: m), ("target shape", lambda s=shape: s),
                                           ("retargeted", lambda g=glb: glb_sequence(g)))))
    if cards:
        page.sections.append(Section("Retargeting", cards, "One test sequence's motion on two other shapes."))


_COLLECTORS = {"quickstart": _quickstart, "sample": _sample, "generation_metrics": _generation_metrics,
               "retarget": _retarget, "completion": _completion}
