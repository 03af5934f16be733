"""``command=retarget``: animate one or more shapes with one motion (fourd.pipeline.retarget).

Sources (``shape``: one or a list; ``motion``: one), each one of:

* a dataset item name (e.g. ``quadruped003_walk``) of the dataset (``dataset_source``), its normalised mesh sequence;
* ``sample:<index>``: ``<samples_dir>/<sample subdir>/sample_<index:03d>.npz`` of a ``command=sample`` run;
* a ``.npz`` with ``vertices`` (T, N, 3) and ``faces`` (F, 3) (what ``command=sample`` exports);
* for ``shape`` only: a mesh file (.obj/.ply/.off/.stl/.glb), normalised into the training cube and mapped back.

A generated motion (``sample:<i>`` or its npz) uses the sample's own motion latent from ``<name>_latent.npz`` when
``motion_from_latent`` is true; otherwise a motion sequence is encoded like a training item.

Writes per shape, as each finishes: ``retarget/<shape>__<motion>.glb`` ... (``formats``), ``previews/<same>.png``
(rows: source, target motion, result) and ``.gif``, its line in ``retarget.jsonl`` (one line per result name, a
rerun's replacing the earlier one); returns the summary. Files named as sources are checked before anything is
read (regular files, declared sizes within ``dataset.max_sequence_gib``), a motion latent read from a file must be
finite, of the deformation network's shape and within ``limits.latent_abs``.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional, Tuple

import numpy as np
import torch

from fourd.checkpoints import CheckpointError
from fourd.config import ConfigError, InputError, check_size
from fourd.data.formats import MeshSequence, read_npz_sequence
from fourd.io.export import MESH_EXTENSIONS, load_mesh
from fourd.pipeline.commands import (check_choice, check_count, check_formats, check_number, check_resolution,
                                     command_device, read_jsonl, user_array_cap, user_file, write_jsonl)
from fourd.pipeline.commands.sample import DATASET_SOURCES, check_export_settings, command_dataset, write_item
from fourd.pipeline.retarget import retarget
from fourd.stage1 import Stage1


class _Items:
    """Dataset items by name, opened lazily."""

    def __init__(self, cfg, checkpoint_config, source: str):
        self.cfg, self.checkpoint_config, self.source, self.index = cfg, checkpoint_config, source, None

    def get(self, name: str, key: str) -> MeshSequence:
        if self.index is None:
            from fourd.data.datamodule import SPLITS, FourDDataModule

            dataset = command_dataset(self.cfg, self.checkpoint_config, self.source)
            dm = FourDDataModule(dataset, seed=self.cfg.seed, progress=False)
            self.index = {n: (dm.dataset(s), i) for s in SPLITS for i, n in enumerate(dm.dataset(s).names)}
        if name not in self.index:
            some = sorted(self.index)[:5]
            raise InputError(f"{key}={name!r}: not a file, a 'sample:<index>' or an item of the dataset (e.g. {some})")
        ds, i = self.index[name]
        return ds.get_mesh(i)


def _source_path(spec: str, c, key: str) -> Tuple[Optional[Path], str]:
    """(the file a source names, or None for a dataset item name; its label)."""
    m = re.fullmatch(r"sample:(\d+)", spec)
    if m:
        if not c.samples_dir:
            raise ConfigError("command.samples_dir", None, f"{key}={spec!r} needs a command=sample run folder")
        path = Path(c.samples_dir) / c.samples_subdir / f"sample_{int(m.group(1)):03d}.npz"
        if not path.exists():
            raise InputError(f"{key}={spec!r}: {path} does not exist (did that sample decode to a surface?)")
        return path, f"sample{int(m.group(1)):03d}"
    path = Path(spec)
    if path.suffix.lower() == ".npz" or path.suffix.lower() in MESH_EXTENSIONS:
        return path, path.stem
    return None, spec


def _motion_latent(path: Path, stage1, cfg) -> torch.Tensor:
    """The motion latent (K, Dm) stored beside a generated sequence, checked: a regular file within the size cap,
    an array ``motion`` of the deformation network's shape, finite and within ``limits.latent_abs``."""
    user_file(path, "the motion latent", suffixes=(".npz",), max_bytes=user_array_cap(cfg))
    want = (int(stage1.deformation.num_parts), int(stage1.deformation.latent_dim))
    try:
        with np.load(path, allow_pickle=False) as data:
            motion = np.asarray(data["motion"])
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"{path}: not a readable motion latent ({type(exc).__name__}: {exc})") from None
    if motion.shape != want or motion.dtype.kind != "f":
        raise InputError(f"{path}: its motion latent has shape {motion.shape} ({motion.dtype}), the deformation "
                         f"network's is {want} float")
    limit = float(cfg.limits.latent_abs)
    if not np.isfinite(motion).all() or float(np.abs(motion).max()) > limit:
        raise InputError(f"{path}: its motion latent has values up to {float(np.nanmax(np.abs(motion))):.3g}, beyond "
                         f"limits.latent_abs={limit:g} (not a latent the network made)")
    return torch.as_tensor(motion, dtype=torch.float32)


def _resolve(spec: str, c, cfg, items: _Items, stage1, *, key: str,
             allow_mesh: bool) -> Tuple[str, object, Optional[MeshSequence], Optional[torch.Tensor]]:
    """-> (label, source for `retarget` (MeshSequence or mesh path), sequence for the preview, motion latent or None)."""
    spec = str(spec)
    path, label = _source_path(spec, c, key)
    if path is None:
        seq = items.get(spec, key)
        return label, seq, seq, None
    if path.suffix.lower() in MESH_EXTENSIONS and not allow_mesh:
        raise InputError(f"{key}={spec!r}: a single mesh has no motion; give an item name, 'sample:<index>' or a "
                         "sequence .npz")
    user_file(path, key, suffixes=(".npz", *MESH_EXTENSIONS), max_bytes=user_array_cap(cfg))
    if path.suffix.lower() == ".npz":
        seq = read_npz_sequence(path, max_bytes=user_array_cap(cfg))
        lat = path.with_name(f"{path.stem}_latent.npz")
        latent = _motion_latent(lat, stage1, cfg) if c.motion_from_latent and lat.exists() else None
        return label, seq, seq, latent
    v, f = load_mesh(path)
    return label, str(path), MeshSequence(v[None], f), None


def check(cfg) -> None:
    """The settings of ``command=retarget``, before any checkpoint or file is read."""
    c, limits = cfg.command, cfg.limits
    check_resolution(cfg)
    check_formats("command.formats", c.formats, allowed=("glb", "obj", "ply", "anime", "npz"))
    check_size("command.num_frames", c.num_frames, int(limits.frames), "limits.frames", optional=True)
    check_size("command.motion_frames", c.motion_frames, int(limits.frames), "limits.frames", optional=True)
    check_size("command.motion_points", c.motion_points, int(limits.points), "limits.points")
    check_number("command.box_size", c.box_size, high=1.0)
    check_choice("command.prefer", c.prefer, ("best", "last"))
    check_choice("command.dataset_source", c.dataset_source, DATASET_SOURCES)
    if c.normalize is not None and not isinstance(c.normalize, bool):
        raise ConfigError("command.normalize", c.normalize, "must be true, false or null")
    check_export_settings(c)
    shapes = [c.shape] if isinstance(c.shape, str) else list(c.shape)
    if not shapes:
        raise ConfigError("command.shape", shapes, "give at least one shape")
    check_count("command.seed", c.seed, low=0)


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    stage1 = Stage1.from_checkpoints(c.sdf or None, c.deformation, device=command_device(cfg), prefer=c.prefer)
    source = stage1.sources["deformation"]["path"]
    trained_on = stage1.sources["deformation"].get("dataset") or {}
    motion_frames = c.motion_frames
    if motion_frames is None:  # encode motions with as many frames as the deformation net was trained on
        motion_frames = (trained_on.get("preprocess") or {}).get("num_frames") if isinstance(trained_on, dict) else None
        try:
            check_size("dataset.preprocess.num_frames", motion_frames, int(cfg.limits.frames), "limits.frames",
                       optional=True)
        except ConfigError as exc:
            raise CheckpointError(f"{source}: {exc}") from None
    items = _Items(cfg, {"dataset": trained_on} if trained_on else None, source)
    m_label, _, m_seq, m_latent = _resolve(c.motion, c, cfg, items, stage1, key="command.motion", allow_mesh=False)
    shapes = list(c.shape) if not isinstance(c.shape, str) else [c.shape]
    resolved = [_resolve(spec, c, cfg, items, stage1, key="command.shape", allow_mesh=True) for spec in shapes]
    num_frames = c.num_frames if c.num_frames is not None else m_seq.num_frames
    check_size("the motion's frame count", num_frames, int(cfg.limits.frames), "limits.frames")
    # ---- every input is read and checked: from here on the run folder is written
    run_dir = Path(run_dir)
    log_file = run_dir / "retarget.jsonl"
    lines = {r["name"]: r for r in read_jsonl(log_file) if "name" in r}
    records, used = [], set()
    for spec, (s_label, source_obj, s_seq, _) in zip(shapes, resolved):
        name = f"{s_label}__{m_label}"
        for k in range(2, len(shapes) + 2):  # a/bear.obj and b/bear.obj: bear__walk, bear_2__walk
            if name not in used:
                break
            name = f"{s_label}_{k}__{m_label}"
        used.add(name)
        try:
            result = retarget(stage1, shape_source=source_obj,
                              motion_source=m_latent if m_latent is not None else m_seq, num_frames=num_frames,
                              resolution=int(c.resolution), normalize=c.normalize, box_size=float(c.box_size),
                              motion_points=int(c.motion_points), motion_frames=motion_frames, seed=int(c.seed))
        except ValueError as exc:  # the sources' content: a flat mesh, a motion that blows the vertices up
            raise InputError(f"command.shape={str(spec)!r} with command.motion={str(c.motion)!r}: {exc}") from None
        rows = [(f"source: {s_label}", s_seq.select_frames([0])), (f"motion: {m_label}", m_seq), (f"result: {name}", result)]
        rec = {"name": name, "shape": str(spec), "motion": str(c.motion), "num_vertices": result.num_vertices,
               "num_faces": int(len(result.faces)), "num_frames": result.num_frames,
               "motion_from_latent": m_latent is not None, "files": write_item(run_dir, name, result, rows, c)}
        lines[name] = rec
        write_jsonl(log_file, lines.values())
        records.append(rec)
    return {"sdf": (stage1.sources.get("sdf") or {}).get("path"), "deformation": stage1.sources["deformation"]["path"],
            "motion": str(c.motion), "results": records}
