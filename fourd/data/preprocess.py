"""Preprocessing: raw sequences (``.anime``, D-FAUST hdf5, sequence ``.npz``, mesh folders) -> one cached ``.npz`` per
training item.

An item is a whole sequence with ``num_frames`` frames sampled evenly over it (DeformingThings4D), or one window of
``num_frames`` consecutive frames (D-FAUST completion; item name ``<sequence>__<start:05d>``). Each sequence is first
rotated so that its ``up_axis`` / ``forward_axis`` become +y / +z, then normalised. Each item holds, all in the
sequence's normalised frame (one rotation, centre and scale for all frames, largest side -> ``box_size``):

=====================  ==================  ===========================================================================
key                    shape / dtype       meaning
=====================  ==================  ===========================================================================
``mesh_vertices``      (T, N, 3) float32   every vertex of the sampled frames
``faces``              (F, 3) int64        the shared face list
``vertex_indices``     (V,) int64          vertices sampled for the correspondence loss (same in every frame)
``sdf_points``         (S, P, 3) float32   SDF query points: uniform in the cube + surface points with each noise std
``sdf_values``         (S, P) float32      signed distance, negative inside (S = 1: frame 0)
``condition_points``   (C, 3) float32      surface points of frame 0
``input_points``       (T, I, 3) float32   the same surface points (face + barycentrics) in every frame, plus noise
``occupancy_points``   (T, Q, 3) float32   uniform points per frame
``occupancy``          (T, Q) bool         inside (generalised winding number > 0.5)
``frame_indices``      (T,) int64          frames of the source sequence
``times``              (T,) float32        frame times in [0, 1] within the item
``rotation``           (3, 3) float32      the axis rotation applied to the raw coordinates
``center``, ``scale``  (3,), ()            normalised = (raw @ rotation.T - center) * scale
=====================  ==================  ===========================================================================

The cache lives in ``<cache_dir>/<hash of the settings>/``: ``items/*.npz`` (each written to a temporary file and
renamed), one ``items/<sequence>.json`` manifest per finished sequence (its items with their size and sha256),
``settings.json``, ``report.json`` (bad inputs with reasons, damaged items rebuilt, warnings such as meshes that
are not watertight) and ``index.json``. A rerun
checks each finished item against its manifest (``dataset.verify_cache``), rebuilds damaged ones and skips the rest;
a killed run loses at most the sequences in flight. One run at a time holds ``<cache>/.lock``; a second run on the same
cache waits for it instead of deleting its temporary files. The train/val/test split is ``<cache_dir>/split.json``,
made once and reused; sequences found later (added, or fixed after being skipped) join it without moving any sequence
already assigned. ``dataset.split.lists`` reads a protocol's split lists instead (D-FAUST: Occupancy Flow / CaDeX).
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import logging
import multiprocessing as mp
import os
import stat
import sys
import time
import zlib
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from fourd.config import DATASET_LAYOUTS, ConfigError, DatasetConfig, PreprocessConfig  # noqa: F401  (ConfigError re-exported)
from fourd.data.formats import (
    MESH_SUFFIXES,
    FormatError,
    MeshSequence,
    atomic_path,
    link_note,
    list_dfaust,
    not_regular,
    read_anime,
    read_dfaust,
    read_mesh_folder,
    read_npz_sequence,
)
from fourd.data.split import DatasetError, assign_group, load_or_make_split, make_split  # noqa: F401  (re-exported)
from fourd.ops.mesh_sdf import boundary_edges, interpolate_surface, mesh_signed_distance, sample_surface, winding_number

log = logging.getLogger(__name__)

CACHE_VERSION = 2
ITEM_KEYS = (
    "mesh_vertices",
    "faces",
    "vertex_indices",
    "sdf_points",
    "sdf_values",
    "condition_points",
    "input_points",
    "occupancy_points",
    "occupancy",
    "frame_indices",
    "times",
    "rotation",
    "center",
    "scale",
)


class NoUsableDataError(DatasetError):
    """Every sequence found was skipped; the message names the report that lists why."""


@dataclass(frozen=True)
class SequenceRef:
    """One raw sequence of ``fmt``: ``key`` is the hdf5 dataset for D-FAUST files, None otherwise."""

    name: str
    path: str
    key: Optional[str] = None
    fmt: str = "anime"

    @property
    def identity(self) -> str:
        # DeformingThings4D "<identity>_<action>", D-FAUST "<subject>_<motion>"
        return self.name.split("_", 1)[0]

    def load(self, root=None, max_bytes: Optional[int] = None) -> MeshSequence:
        if self.fmt == "dfaust":
            return read_dfaust(self.path, self.key, root=root, max_bytes=max_bytes)
        reader = {"anime": read_anime, "npz": read_npz_sequence, "mesh_folder": read_mesh_folder}[self.fmt]
        return reader(self.path, max_bytes=max_bytes)


def as_dataset_config(cfg) -> DatasetConfig:
    """A checked `DatasetConfig` from a dataclass, a DictConfig or a plain dict. Unknown keys, values of the wrong
    type, missing values (``???``) and interpolations that do not resolve are a `fourd.config.ConfigError` naming
    the key and its value as written, like out-of-range values."""
    if not isinstance(cfg, DatasetConfig):
        given = cfg
        try:
            if OmegaConf.is_config(cfg):
                missing = _missing_keys(OmegaConf.to_container(cfg, resolve=False))
                if missing:
                    key = f"dataset.{missing[0]}"
                    raise ConfigError(key, "???", f"is not set; give it ({key}=<value>)")
                # resolve interpolations such as ${dataset.data_dir} while the root is attached
                cfg = OmegaConf.to_container(cfg, resolve=True)
            cfg = OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DatasetConfig), cfg))
        except OmegaConfBaseException as exc:
            raise _config_error(exc, given) from exc
    cfg.check()
    return cfg


def _missing_keys(node, prefix: str = "") -> List[str]:
    """Dotted keys of the ``???`` values in a plain (unresolved) config container, in order."""
    if isinstance(node, dict):
        return [k for key, value in node.items() for k in _missing_keys(value, f"{prefix}{key}.")]
    return [prefix[:-1]] if node == "???" else []


def _config_error(exc: OmegaConfBaseException, given) -> ConfigError:
    """``exc`` (from reading dataset config ``given``) as a `ConfigError`: its key under ``dataset.``, the value as
    written (interpolations unresolved) and the first line of OmegaConf's message."""
    key = str(getattr(exc, "full_key", None) or "")
    parts = [p for p in key.split(".") if p]
    if parts and parts[0] == "dataset" and not (OmegaConf.is_config(given) and "dataset" in given):
        parts = parts[1:]
    value = OmegaConf.to_container(given, resolve=False) if OmegaConf.is_config(given) else given
    for part in parts:
        value = value.get(part, "<missing>") if isinstance(value, dict) else "<missing>"
    problem = str(exc).split("\n", 1)[0]
    return ConfigError(".".join(["dataset", *parts]), value, problem)


def max_bytes(ds: DatasetConfig) -> int:
    return int(ds.max_sequence_gib * 2**30)


# ------------------------------------------------------------------------------------------------------ discovery
#: file suffixes of each format, matched in any case (``seq.Npz``)
_SUFFIXES = {"anime": (".anime",), "dfaust": (".hdf5",), "npz": (".npz",), "mesh_folder": MESH_SUFFIXES}


def _search_roots(ds: DatasetConfig) -> List[Path]:
    root = Path(ds.data_dir)
    return [root / s for s in ds.subsets] if ds.subsets else [root]


def _candidates(ds: DatasetConfig) -> List[Path]:
    """Files under the searched folders with the format's suffixes (in any case), outside the cache, sorted."""
    cache = Path(os.path.realpath(ds.cache_dir))
    found = set()
    for root in _search_roots(ds):
        if root.is_dir():
            found.update(p for p in root.rglob("*") if p.suffix.lower() in _SUFFIXES[ds.format])
    return sorted(p for p in found if cache != Path(os.path.realpath(p)) and cache not in Path(os.path.realpath(p)).parents)


def layout_error(ds: DatasetConfig, problem: str) -> FileNotFoundError:
    where = f" (looked in {', '.join(f'{s}/' for s in ds.subsets)})" if ds.subsets else ""
    return FileNotFoundError(
        f"dataset.data_dir {ds.data_dir!r} {problem}{where} for dataset {ds.name!r} (format {ds.format!r}); "
        f"expected {DATASET_LAYOUTS[ds.format]}. Point dataset.data_dir at the data"
        + ("; if data_dir is already one subset's folder, set dataset.subsets=null" if ds.subsets else "")
    )


def discover_sequences(ds: DatasetConfig) -> Tuple[List[SequenceRef], List[dict]]:
    """All sequences of dataset ``ds``, sorted by name, and the unusable files as report entries (never a hang:
    FIFOs, sockets and devices are skipped by their file type)."""
    root = Path(ds.data_dir)
    if not root.is_dir():
        raise layout_error(ds, "does not exist" if not root.exists() else "is not a folder")
    refs, bad = [], []
    folders = {}
    for path in _candidates(ds):
        try:
            mode = path.stat().st_mode
        except OSError as exc:
            bad.append({"sequence": path.stem, "path": str(path),
                        "error": f"cannot stat: {exc.strerror or exc}{link_note(path)}"})
            continue
        if not stat.S_ISREG(mode):
            if not (ds.format == "mesh_folder" and stat.S_ISDIR(mode)):
                bad.append({"sequence": path.stem, "path": str(path), "error": not_regular(path, mode)})
            continue
        if ds.format == "mesh_folder":
            folders.setdefault(path.parent, None)
        elif ds.format == "dfaust":
            try:
                keys = list_dfaust(path)
            except FormatError as exc:
                bad.append({"sequence": path.stem, "path": str(path), "error": exc.problem})
                continue
            refs.extend(SequenceRef(k, str(path), k, "dfaust") for k in keys)
        else:
            refs.append(SequenceRef(path.name[: -len(path.suffix)], str(path), None, ds.format))
    refs.extend(SequenceRef(folder.name, str(folder), None, "mesh_folder") for folder in folders)
    names = [r.name for r in refs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        paths = [r.path for r in refs if r.name == dupes[0]]
        raise DatasetError(f"sequence names are not unique under {root}: {dupes[:5]} (e.g. {paths[:2]}); sequences "
                           "are named by file or folder name, so rename one or narrow dataset.subsets")
    refs.sort(key=lambda r: r.name)
    return refs, bad


def has_raw_data(ds: DatasetConfig) -> bool:
    return bool(_candidates(ds))


# ----------------------------------------------------------------------------------------------------------- items
def frame_selections(num_source_frames: int, cfg: PreprocessConfig) -> List[Tuple[str, np.ndarray]]:
    """(item suffix, frame indices (T,)) for every item of a sequence with ``num_source_frames`` frames."""
    cfg.check()
    if cfg.frame_sampling == "even":
        return [("", np.round(np.linspace(0, num_source_frames - 1, cfg.num_frames)).astype(np.int64))]
    span = (cfg.num_frames - 1) * cfg.frame_step + 1
    starts = list(range(cfg.window_offset, num_source_frames - span + 1, cfg.window_stride))
    if cfg.max_windows is not None:
        starts = starts[: cfg.max_windows]
    return [(f"__{s:05d}", s + cfg.frame_step * np.arange(cfg.num_frames)) for s in starts]


def axis_vector(axis: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(axis[-1])] = -1.0 if axis.startswith("-") else 1.0
    return v


def axis_rotation(up_axis: str, forward_axis: str) -> np.ndarray:
    """The rotation (3, 3) taking the source's ``up_axis`` to +y and ``forward_axis`` to +z (det +1)."""
    up, forward = axis_vector(up_axis), axis_vector(forward_axis)
    return np.stack([np.cross(up, forward), up, forward])


def normalise(vertices: np.ndarray, box_size: float) -> Tuple[np.ndarray, np.ndarray, float]:
    """One centre and scale for all frames (T, N, 3): bounding-box centre to 0, largest side to ``box_size``.
    Computed in float64, so a sequence spanning more than float32's range still normalises."""
    v = vertices.reshape(-1, 3).astype(np.float64)
    lo, hi = v.min(0), v.max(0)
    center = (lo + hi) / 2
    extent = float((hi - lo).max())
    if not extent > 0:
        raise ValueError("sequence has zero extent")
    scale = box_size / extent
    return ((vertices.astype(np.float64) - center) * scale).astype(np.float32), center.astype(np.float32), float(scale)


def sdf_samples(
    vertices: np.ndarray, faces: np.ndarray, cfg: PreprocessConfig, rng: np.random.Generator
) -> Tuple[np.ndarray, np.ndarray]:
    """The paper's SDF samples of one frame: uniform in the cube, then surface points + N(0, std) per noise level.

    Returns points (P, 3) float32 and signed distances (P,) float32, P = num_uniform + num_surface * len(stds).
    """
    parts = [rng.uniform(-0.5, 0.5, size=(cfg.num_uniform, 3))]
    for std in cfg.surface_noise_std:
        fi, bary = sample_surface(vertices, faces, cfg.num_surface, rng)
        surface = interpolate_surface(vertices.astype(np.float64), faces, fi, bary)
        parts.append(surface + rng.normal(0.0, std, size=surface.shape))
    points = np.concatenate(parts).astype(np.float32)
    return points, mesh_signed_distance(vertices, faces, points)


def item_rng(seed: int, name: str) -> np.random.Generator:
    return np.random.default_rng([seed, zlib.crc32(name.encode())])


def build_item(seq: MeshSequence, frames: np.ndarray, name: str, cfg: PreprocessConfig) -> Dict[str, np.ndarray]:
    """Every cached array of one item (see the module docstring)."""
    rng = item_rng(cfg.seed, name)
    rotation = axis_rotation(cfg.up_axis, cfg.forward_axis)
    verts, center, scale = normalise(seq.vertices[frames].astype(np.float64) @ rotation.T, cfg.box_size)
    faces = seq.faces
    T, N = verts.shape[:2]
    vertex_indices = rng.choice(N, size=cfg.num_vertices, replace=N < cfg.num_vertices).astype(np.int64)

    sdf = [sdf_samples(verts[0], faces, cfg, rng)]  # frame 0's: (S = 1, P, 3)

    fi, bary = sample_surface(verts[0], faces, cfg.num_condition_points, rng)
    condition = interpolate_surface(verts[0], faces, fi, bary)

    fi, bary = sample_surface(verts[0], faces, cfg.num_input_points, rng)
    tracks = interpolate_surface(verts, faces, fi, bary)  # (T, I, 3): same surface points in every frame
    inputs = tracks + rng.normal(0.0, cfg.input_noise_std, size=tracks.shape)

    occ_points = rng.uniform(-0.5, 0.5, size=(T, cfg.num_occupancy_points, 3)).astype(np.float32)
    occupancy = np.stack([winding_number(verts[t], faces, occ_points[t]) > 0.5 for t in range(T)])

    return {
        "mesh_vertices": verts,
        "faces": faces.astype(np.int64),
        "vertex_indices": vertex_indices,
        "sdf_points": np.stack([p for p, _ in sdf]),
        "sdf_values": np.stack([v for _, v in sdf]),
        "condition_points": condition.astype(np.float32),
        "input_points": inputs.astype(np.float32),
        "occupancy_points": occ_points,
        "occupancy": occupancy,
        "frame_indices": frames.astype(np.int64),
        "times": np.linspace(0.0, 1.0, T, dtype=np.float32) if T > 1 else np.zeros(1, np.float32),
        "rotation": rotation.astype(np.float32),
        "center": center,
        "scale": np.float32(scale),
    }


def save_item(path: Path, arrays: Dict[str, np.ndarray]) -> dict:
    """Write one item atomically; returns its manifest entry ``{"bytes", "sha256"}``."""
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    data = buf.getvalue()
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
    return {"bytes": len(data), "sha256": hashlib.sha256(data).hexdigest()}


def item_shapes(cfg: PreprocessConfig) -> Dict[str, tuple]:
    """Expected shape of each item array; None is any size, "T" / "N" / "S" name the item's own sizes."""
    P = cfg.num_uniform + cfg.num_surface * len(cfg.surface_noise_std)
    return {
        "mesh_vertices": ("T", "N", 3), "faces": (None, 3), "vertex_indices": (cfg.num_vertices,),
        "sdf_points": ("S", P, 3), "sdf_values": ("S", P), "condition_points": (cfg.num_condition_points, 3),
        "input_points": ("T", cfg.num_input_points, 3), "occupancy_points": ("T", cfg.num_occupancy_points, 3),
        "occupancy": ("T", cfg.num_occupancy_points), "frame_indices": ("T",), "times": ("T",),
        "rotation": (3, 3), "center": (3,), "scale": (),
    }


def check_item(path, arrays: Dict[str, np.ndarray], cfg: PreprocessConfig) -> None:
    """Raise `FormatError` naming ``path`` when an array of the item has the wrong shape for ``cfg``."""
    sizes = {"T": cfg.num_frames, "S": 1}
    if "mesh_vertices" in arrays and arrays["mesh_vertices"].ndim == 3:
        sizes["N"] = arrays["mesh_vertices"].shape[1]
    shapes = item_shapes(cfg)
    for key, array in arrays.items():
        want = shapes.get(key)
        if want is None:
            continue
        want = tuple(sizes.get(d, d) if isinstance(d, str) else d for d in want)
        if array.ndim != len(want) or any(w is not None and not isinstance(w, str) and a != w
                                          for a, w in zip(array.shape, want)):
            raise FormatError(path, f"damaged cache item: {key!r} has shape {array.shape}, expected "
                                    f"{tuple('any' if w is None else w for w in want)}; rerun preprocessing to rebuild it")
    if "faces" in arrays and "N" in sizes and arrays["faces"].size and arrays["faces"].max() >= sizes["N"]:
        raise FormatError(path, "damaged cache item: face indices beyond the vertices; rerun preprocessing to rebuild it")


def load_item(path, keys: Optional[Sequence[str]] = None, *, check: Optional[PreprocessConfig] = None
              ) -> Dict[str, np.ndarray]:
    """Arrays of one cached item (no pickles); a damaged file (truncated, bad CRC, a missing key, or with ``check``
    a wrong shape) raises `FormatError` naming it."""
    try:
        with np.load(path, allow_pickle=False) as data:
            missing = [k for k in (keys or ITEM_KEYS) if k not in data.files]
            if missing:
                raise FormatError(path, f"damaged cache item: missing {missing}; rerun preprocessing to rebuild it")
            arrays = {k: data[k] for k in (keys or data.files)}
    except FormatError:
        raise
    except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile) as exc:
        raise FormatError(path, f"damaged cache item ({type(exc).__name__}: {exc}); rerun preprocessing to rebuild it"
                          ) from exc
    if check is not None:
        check_item(path, arrays, check)
    return arrays


# ----------------------------------------------------------------------------------------------------------- cache
#: settings of earlier caches that no longer exist, at the value every cache had: part of the digest so that the
#: caches made before they went keep their folders
RETIRED_SETTINGS = {"sdf_all_frames": False}


def settings_dict(ds: DatasetConfig) -> dict:
    return {"version": CACHE_VERSION, "format": ds.format,
            "preprocess": {**dataclasses.asdict(ds.preprocess), **RETIRED_SETTINGS}}


def cache_root(ds: DatasetConfig) -> Path:
    digest = hashlib.sha256(json.dumps(settings_dict(ds), sort_keys=True).encode()).hexdigest()[:12]
    return Path(ds.cache_dir) / digest


def _manifest(items_dir: Path, name: str) -> Path:
    return items_dir / f"{name}.json"


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def sequence_done(items_dir: Path, name: str, verify: str = "hash") -> Tuple[Optional[List[str]], List[str]]:
    """(item names of a finished sequence or None when it needs work, the damaged items found and deleted).

    Each item is checked against the size (and with ``verify="hash"`` the sha256) its manifest recorded."""
    path = _manifest(items_dir, name)
    if not path.exists():
        return None, []
    try:
        manifest = json.loads(path.read_text())
        items, files = manifest["items"], manifest["files"]
    except (ValueError, KeyError, TypeError):
        path.unlink(missing_ok=True)
        return None, [path.name]
    damaged = []
    for item in items:
        f = items_dir / f"{item}.npz"
        expect = files.get(item, {})
        try:
            ok = f.stat().st_size == expect.get("bytes") and (verify != "hash" or file_sha256(f) == expect.get("sha256"))
        except OSError:
            ok = False
        if not ok:
            damaged.append(f.name)
            f.unlink(missing_ok=True)
    if damaged:
        path.unlink(missing_ok=True)
        return None, damaged
    return items, []


def frames_needed(cfg: PreprocessConfig) -> int:
    """Fewest source frames that give an item: ``num_frames`` (even sampling), one window (window sampling)."""
    if cfg.frame_sampling == "even":
        return cfg.num_frames
    return (cfg.num_frames - 1) * cfg.frame_step + 1 + cfg.window_offset


def sequence_problem(ds: DatasetConfig, num_frames: int, open_edges: int) -> Optional[str]:
    """Why a sequence of ``num_frames`` frames whose mesh has ``open_edges`` boundary edges is refused under ``ds``,
    or None: fewer frames than `frames_needed` (even sampling would repeat frames; no window fits), or not watertight
    with ``non_watertight=refuse``."""
    cfg = ds.preprocess
    need = frames_needed(cfg)
    if num_frames < need and cfg.frame_sampling == "even":
        return (f"has {num_frames} frames, fewer than dataset.preprocess.num_frames={need}; sampling that many would "
                "repeat frames (lower num_frames, or leave this sequence out)")
    if num_frames < need:
        return (f"has {num_frames} frames, fewer than a window of {need} "
                f"(dataset.preprocess.num_frames={cfg.num_frames})")
    if open_edges and ds.non_watertight == "refuse":
        return f"is not watertight: {open_edges} boundary edges (dataset.non_watertight=refuse)"
    return None


def open_surface_warning(open_edges: int) -> str:
    return (f"not watertight: {open_edges} boundary edges, so its SDF has no reliable inside (points are signed by "
            "winding number); dataset.non_watertight=refuse leaves such sequences out")


def process_sequence(ref: SequenceRef, items_dir: Path, ds: DatasetConfig) -> dict:
    """Preprocess one sequence into its items; returns ``{"sequence", "identity", "items", "boundary_edges"}`` or
    ``{"sequence", "path", "error", "frames"}`` (frames: the sequence's, when it was read)."""
    cfg = ds.preprocess
    frames_read = None
    try:
        seq = ref.load(root=ds.data_dir, max_bytes=max_bytes(ds))
        frames_read = seq.num_frames
        open_edges = boundary_edges(seq.faces)
        problem = sequence_problem(ds, seq.num_frames, open_edges)
        if problem:
            raise FormatError(ref.path, f"sequence {ref.name!r} {problem}")
        names, files = [], {}
        for suffix, frames in frame_selections(seq.num_frames, cfg):
            item = ref.name + suffix
            path = items_dir / f"{item}.npz"
            files[item] = _reuse(path, cfg) or save_item(path, build_item(seq, frames, item, cfg))
            names.append(item)
        with atomic_path(_manifest(items_dir, ref.name)) as tmp:
            tmp.write_text(json.dumps({"items": names, "files": files, "path": ref.path, "key": ref.key,
                                       "frames": seq.num_frames}))
        return {"sequence": ref.name, "identity": ref.identity, "items": names, "boundary_edges": open_edges}
    except (FormatError, ValueError) as exc:
        reason = str(exc)
        if isinstance(exc, FormatError) and exc.path == str(ref.path):
            reason = exc.problem  # the report's "path" already names the file; a frame file of a folder stays named
        return {"sequence": ref.name, "path": ref.path, "error": reason, "frames": frames_read}


def check_cached(items_dir: Path, ref: SequenceRef, items: List[str], ds: DatasetConfig) -> dict:
    """A finished sequence's result, after `sequence_problem` under this run's settings (the frame count from its
    manifest, the boundary edges from its first item's faces): ``process_sequence``'s dict either way, or None when
    the cached files cannot tell (the sequence is then processed again)."""
    try:
        frames = int(json.loads(_manifest(items_dir, ref.name).read_text())["frames"])
        open_edges = boundary_edges(load_item(items_dir / f"{items[0]}.npz", ["faces"])["faces"])
    except (OSError, ValueError, KeyError, TypeError, IndexError):  # FormatError is a ValueError
        return None
    problem = sequence_problem(ds, frames, open_edges)
    if problem:
        return {"sequence": ref.name, "path": ref.path, "error": f"sequence {ref.name!r} {problem}", "frames": frames}
    return {"sequence": ref.name, "identity": ref.identity, "items": items, "boundary_edges": open_edges}


def _reuse(path: Path, cfg: PreprocessConfig) -> Optional[dict]:
    """The manifest entry of an item left by a run killed before its manifest, when it loads and checks cleanly."""
    if not path.exists():
        return None
    try:
        load_item(path, check=cfg)
    except FormatError:
        path.unlink(missing_ok=True)
        return None
    return {"bytes": path.stat().st_size, "sha256": file_sha256(path)}


def _worker(args):
    return process_sequence(*args)


def _in_workers(jobs, workers: int, bar) -> List[dict]:
    """`_worker` over ``jobs`` in ``workers`` spawned processes, results as they finish. A worker that dies (killed,
    out of memory, or unable to start: a main script read from stdin cannot be imported again) is a `ConfigError` on
    ``dataset.preprocess_workers``, not a pool that starts new workers for ever; the items already written stay."""
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    results = []
    with ProcessPoolExecutor(min(workers, len(jobs)), mp_context=mp.get_context("spawn")) as pool:
        futures = [pool.submit(_worker, job) for job in jobs]
        try:
            for future in as_completed(futures):
                results.append(future.result())
                bar.update()
        except BrokenProcessPool as exc:
            raise ConfigError("dataset.preprocess_workers", workers,
                              f"a preprocessing worker process died ({exc}); {len(results)} of {len(jobs)} "
                              "sequences were written and are kept. Run from a script file, or set "
                              "dataset.preprocess_workers=1") from None
    return results


class _CacheLock:
    """An exclusive ``flock`` on ``<root>/.lock`` for one preprocessing run; a second run waits for the first."""

    def __init__(self, root: Path):
        self.path = root / ".lock"

    def __enter__(self):
        import fcntl

        self.fh = open(self.path, "a")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.warning("another preprocessing run holds %s; waiting for it to finish", self.path)
            fcntl.flock(self.fh, fcntl.LOCK_EX)
        return self

    def __exit__(self, *exc):
        self.fh.close()  # releases the lock
        return False


def preprocess_dataset(ds, *, progress: bool = True) -> Path:
    """Make sure the cache of dataset config ``ds`` is complete; returns its folder.

    Generates the synthetic data first when ``ds.generate`` is set and ``data_dir`` holds no data files. Raises
    `NoUsableDataError` (after writing ``report.json``) when every sequence found had to be skipped.
    """
    ds = as_dataset_config(ds)
    ensure_raw_data(ds)
    root = cache_root(ds)
    items_dir = root / "items"
    items_dir.mkdir(parents=True, exist_ok=True)
    with _CacheLock(root):
        return _preprocess_locked(ds, root, items_dir, progress)


def _preprocess_locked(ds: DatasetConfig, root: Path, items_dir: Path, progress: bool) -> Path:
    for folder in (items_dir, root):  # temporary files left by a run that was killed while writing
        for stale in folder.glob(".*.tmp"):
            stale.unlink(missing_ok=True)
    settings = root / "settings.json"
    if not settings.exists():
        with atomic_path(settings) as tmp:
            tmp.write_text(json.dumps(settings_dict(ds), indent=2, sort_keys=True))

    refs, bad = discover_sequences(ds)
    if ds.max_sequences is not None:
        refs = refs[: ds.max_sequences]
    if not refs:
        if bad:
            _write_report(root, {"sequences": 0, "items": 0, "processed": 0, "already_done": 0, "bad": len(bad),
                                 "rebuilt": 0, "warnings": 0, "seconds": 0.0}, bad, [], [])
            raise NoUsableDataError(f"no usable sequence under dataset.data_dir {ds.data_dir!r}: all {len(bad)} "
                                    f"candidates were skipped (first: {bad[0]['path']}: {bad[0]['error']}); see "
                                    f"{root / 'report.json'}")
        raise layout_error(ds, "holds no sequences")

    results, todo, rebuilt = [], [], []
    for ref in refs:
        done, damaged = sequence_done(items_dir, ref.name, ds.verify_cache)
        rebuilt.extend(damaged)
        cached = check_cached(items_dir, ref, done, ds) if done is not None else None
        if cached is None:
            todo.append(ref)
        else:
            results.append(cached)
    for name in rebuilt:
        log.warning("cache item %s is damaged (size or hash differs from its manifest); rebuilding it", items_dir / name)
    skipped = sum("error" not in r for r in results)

    start = time.perf_counter()
    if todo:
        from tqdm import tqdm

        jobs = [(ref, items_dir, ds) for ref in todo]
        # a bar on a terminal only: redrawn into a log file or a pipe it becomes one long line (the summary below
        # is logged either way)
        bar = tqdm(total=len(jobs), desc=f"preprocess {ds.name}", unit="seq",
                   disable=not progress or not sys.stderr.isatty())
        if ds.preprocess_workers > 1 and len(jobs) > 1:
            results.extend(_in_workers(jobs, ds.preprocess_workers, bar))
        else:
            for job in jobs:
                results.append(_worker(job))
                bar.update()
        bar.close()
    seconds = time.perf_counter() - start

    failed = [r for r in results if "error" in r]
    bad += [{k: r[k] for k in ("sequence", "path", "error")} for r in failed]
    good = sorted((r for r in results if "error" not in r), key=lambda r: r["sequence"])
    paths = {ref.name: ref.path for ref in refs}
    fresh = {ref.name for ref in todo}
    warnings = [{"sequence": r["sequence"], "path": paths[r["sequence"]],
                 "warning": open_surface_warning(r["boundary_edges"])} for r in good if r["boundary_edges"]]
    summary = {
        "sequences": len(good),
        "items": sum(len(r["items"]) for r in good),
        "processed": sum(r["sequence"] in fresh for r in good),
        "already_done": skipped,
        "bad": len(bad),
        "rebuilt": len(rebuilt),
        "warnings": len(warnings),
        "seconds": round(seconds, 2),
    }
    _write_report(root, summary, bad, rebuilt, warnings)
    log.info("preprocess %s: %s (cache %s)", ds.name, summary, root)
    for b in bad:
        log.warning("skipped %s (%s): %s", b["sequence"], b["path"], b["error"])
    _log_warnings(warnings, root)
    if not good:
        (root / "index.json").unlink(missing_ok=True)
        frames = [r["frames"] for r in failed]
        need = frames_needed(ds.preprocess)
        if failed and len(failed) == len(bad) and all(f is not None and f < need for f in frames):
            raise ConfigError("dataset.preprocess.num_frames", ds.preprocess.num_frames,
                              f"needs {need} frames per sequence, more than any sequence has (the longest of "
                              f"{len(failed)} has {max(frames)}); see {root / 'report.json'}")
        raise NoUsableDataError(f"no usable sequence under dataset.data_dir {ds.data_dir!r}: all {len(bad)} were "
                                f"skipped (first: {bad[0]['path']}: {bad[0]['error']}); see {root / 'report.json'}")
    index = {
        "sequences": [{"name": r["sequence"], "identity": r["identity"], "items": r["items"]} for r in good],
    }
    with atomic_path(root / "index.json") as tmp:
        tmp.write_text(json.dumps(index, indent=1))
    return root


def _write_report(root: Path, summary: dict, bad: List[dict], rebuilt: List[str], warnings: List[dict]) -> None:
    with atomic_path(root / "report.json") as tmp:
        tmp.write_text(json.dumps({"summary": summary, "bad": bad, "rebuilt": rebuilt, "warnings": warnings}, indent=1))


#: sequence warnings said one by one on the console; the rest are counted (report.json lists them all)
_WARNINGS_SHOWN = 10


def _log_warnings(warnings: List[dict], root: Path) -> None:
    for w in warnings[:_WARNINGS_SHOWN]:
        log.warning("%s (%s): %s", w["sequence"], w["path"], w["warning"])
    if len(warnings) > _WARNINGS_SHOWN:
        log.warning("... and %d more sequences not watertight; all are listed in %s", len(warnings) - _WARNINGS_SHOWN,
                    root / "report.json")


def ensure_raw_data(ds: DatasetConfig) -> None:
    """Generate the synthetic dataset into ``ds.data_dir`` when configured and no data files are there yet."""
    if has_raw_data(ds):
        return
    if ds.generate is None:
        root = Path(ds.data_dir)
        raise layout_error(ds, "does not exist" if not root.exists() else "holds no sequences")
    from fourd.data.synthetic import SyntheticConfig, generate_dataset

    gen = ds.generate
    config = SyntheticConfig.preset(gen.preset, seed=gen.seed, animals=gen.animals, humans=gen.humans, **dict(gen.overrides))
    log.info("generating synthetic data (%s) into %s", gen.preset, ds.data_dir)
    generate_dataset(ds.data_dir, config)
