"""``command=retarget``: animate one or more shapes with one motion (fourd.pipeline.retarget).

Sources (``shape``: one or a list; ``motion``: one), each one of:

* a dataset item name (e.g. ``quadruped003_walk``) of the dataset (``dataset_source``), its normalised mesh sequence;
* ``sample:<index>``: ``<samples_dir>/<sample subdir>/sample_<index:03d>.npz`` of a ``command=sample`` run;
* a ``.npz`` with ``vertices`` (T, N, 3) and ``faces`` (F, 3) (what ``command=sample`` exports);
* for ``shape`` only: a mesh file (.obj/.ply/.off/.stl/.glb), normalised into the training cube and mapped back.

A generated motion (``sample:<i>`` or its npz) uses the sample's own motion latent from ``<name>_latent.npz`` when
``motion_from_latent`` is true; otherwise a motion sequence is encoded like a training item.

Writes per shape, as each finishes: ``retarget/<shape>__<motion>.glb`` ... (``formats``), ``previews/<same>.png``
(rows: source, target motion, result) and ``.gif``, a line in ``retarget.jsonl``; returns the summary.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Optional, Tuple

import numpy as np
import torch

from fourd.data.formats import MeshSequence, read_npz_sequence
from fourd.io.export import MESH_EXTENSIONS, load_mesh
from fourd.pipeline.commands import command_device
from fourd.pipeline.commands.sample import append_jsonl, check_resolution, command_dataset, write_item
from fourd.pipeline.retarget import retarget
from fourd.stage1 import Stage1


class _Items:
    """Dataset items by name, opened lazily."""

    def __init__(self, cfg, checkpoint_config):
        self.cfg, self.checkpoint_config, self.index = cfg, checkpoint_config, None

    def get(self, name: str) -> MeshSequence:
        if self.index is None:
            from fourd.data.datamodule import SPLITS, FourDDataModule

            dm = FourDDataModule(command_dataset(self.cfg, self.checkpoint_config), seed=self.cfg.seed, progress=False)
            self.index = {n: (dm.dataset(s), i) for s in SPLITS for i, n in enumerate(dm.dataset(s).names)}
        if name not in self.index:
            some = sorted(self.index)[:5]
            raise ValueError(f"{name!r} is not a file, a 'sample:<index>' or an item of the dataset (e.g. {some})")
        ds, i = self.index[name]
        return ds.get_mesh(i)


def _resolve(spec: str, c, items: _Items, *,
             allow_mesh: bool) -> Tuple[str, object, Optional[MeshSequence], Optional[torch.Tensor]]:
    """-> (label, source for `retarget` (MeshSequence or mesh path), sequence for the preview, motion latent or None)."""
    spec = str(spec)
    latent = None
    m = re.fullmatch(r"sample:(\d+)", spec)
    if m:
        if not c.samples_dir:
            raise ValueError(f"{spec!r} needs command.samples_dir (a command=sample run folder)")
        path = Path(c.samples_dir) / c.samples_subdir / f"sample_{int(m.group(1)):03d}.npz"
        if not path.is_file():
            raise ValueError(f"{spec!r}: {path} does not exist (did that sample decode to a surface?)")
        label = f"sample{int(m.group(1)):03d}"
    else:
        path = Path(spec)
        label = path.stem if path.suffix else spec
    if path.suffix.lower() == ".npz":
        if not path.is_file():
            raise ValueError(f"{spec!r}: no such file")
        seq = read_npz_sequence(path)
        lat = path.with_name(f"{path.stem}_latent.npz")
        if c.motion_from_latent and lat.is_file():
            with np.load(lat, allow_pickle=False) as data:
                latent = torch.as_tensor(data["motion"])
        return label, seq, seq, latent
    if path.suffix.lower() in MESH_EXTENSIONS:
        if not allow_mesh:
            raise ValueError(f"command.motion={spec!r}: a single mesh has no motion; give an item name, "
                             "'sample:<index>' or a sequence .npz")
        if not path.is_file():
            raise ValueError(f"{spec!r}: no such mesh file")
        v, f = load_mesh(path)
        return label, str(path), MeshSequence(v[None], f), None
    seq = items.get(spec)
    return label, seq, seq, None


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    check_resolution(c)
    if "rigged_glb" in c.formats:
        raise ValueError("command.formats: rigged_glb is only written by command=sample so far; use glb here")
    stage1 = Stage1.from_checkpoints(c.sdf or None, c.deformation, device=command_device(cfg), prefer=c.prefer)
    trained_on = stage1.sources["deformation"].get("dataset") or {}
    motion_frames = c.motion_frames
    if motion_frames is None:  # encode motions with as many frames as the deformation net was trained on
        motion_frames = (trained_on.get("preprocess") or {}).get("num_frames")
    items = _Items(cfg, {"dataset": trained_on} if trained_on else None)
    m_label, _, m_seq, m_latent = _resolve(c.motion, c, items, allow_mesh=False)
    shapes = list(c.shape) if not isinstance(c.shape, str) else [c.shape]
    if not shapes:
        raise ValueError("command.shape: give at least one shape")
    run_dir = Path(run_dir)
    records, used = [], set()
    for spec in shapes:
        s_label, source, s_seq, _ = _resolve(spec, c, items, allow_mesh=True)
        name = f"{s_label}__{m_label}"
        for k in range(2, len(shapes) + 2):  # a/bear.obj and b/bear.obj: bear__walk, bear_2__walk
            if name not in used:
                break
            name = f"{s_label}_{k}__{m_label}"
        used.add(name)
        result = retarget(stage1, shape_source=source,
                          motion_source=m_latent if m_latent is not None else m_seq,
                          num_frames=c.num_frames if c.num_frames is not None else m_seq.num_frames,
                          resolution=int(c.resolution), normalize=c.normalize, box_size=float(c.box_size),
                          motion_points=int(c.motion_points), motion_frames=motion_frames, seed=int(c.seed))
        rows = [(f"source: {s_label}", s_seq.select_frames([0])), (f"motion: {m_label}", m_seq), (f"result: {name}", result)]
        rec = {"name": name, "shape": str(spec), "motion": str(c.motion), "num_vertices": result.num_vertices,
               "num_faces": int(len(result.faces)), "num_frames": result.num_frames,
               "motion_from_latent": m_latent is not None, "files": write_item(run_dir, name, result, rows, c)}
        append_jsonl(run_dir / "retarget.jsonl", rec)
        records.append(rec)
    return {"sdf": (stage1.sources.get("sdf") or {}).get("path"), "deformation": stage1.sources["deformation"]["path"],
            "motion": str(c.motion), "results": records}

