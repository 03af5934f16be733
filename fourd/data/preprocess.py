"""Preprocessing: raw sequences (``.anime`` / D-FAUST hdf5) -> one cached ``.npz`` per training item.

An item is a whole sequence with ``num_frames`` frames sampled evenly over it (DeformingThings4D), or one window of
``num_frames`` consecutive frames (D-FAUST completion; item name ``<sequence>__<start:05d>``). Each item holds, all in
the sequence's normalised frame (one centre and scale for all frames, largest side -> ``box_size``):

=====================  ==================  ===========================================================================
key                    shape / dtype       meaning
=====================  ==================  ===========================================================================
``mesh_vertices``      (T, N, 3) float32   every vertex of the sampled frames
``faces``              (F, 3) int64        the shared face list
``vertex_indices``     (V,) int64          vertices sampled for the correspondence loss (same in every frame)
``sdf_points``         (S, P, 3) float32   SDF query points: uniform in the cube + surface points with each noise std
``sdf_values``         (S, P) float32      signed distance, negative inside (S = 1: frame 0; S = T: every frame)
``condition_points``   (C, 3) float32      surface points of frame 0
``input_points``       (T, I, 3) float32   the same surface points (face + barycentrics) in every frame, plus noise
``occupancy_points``   (T, Q, 3) float32   uniform points per frame
``occupancy``          (T, Q) bool         inside (generalised winding number > 0.5)
``frame_indices``      (T,) int64          frames of the source sequence
``times``              (T,) float32        frame times in [0, 1] within the item
``center``, ``scale``  (3,), ()            normalised = (raw - center) * scale
=====================  ==================  ===========================================================================

The cache lives in ``<cache_dir>/<hash of the settings>/``: ``items/*.npz`` (each written to a temporary file and
renamed), one ``items/<sequence>.json`` manifest per finished sequence, ``settings.json``, ``report.json`` (bad
inputs with reasons) and ``index.json``. A rerun skips finished sequences; a killed run loses at most the sequences in
flight. The train/val/test split is ``<cache_dir>/split.json``, made once and reused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing as mp
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from omegaconf import OmegaConf

from fourd.config import DatasetConfig, PreprocessConfig, SplitConfig
from fourd.data.formats import FormatError, MeshSequence, atomic_path, list_dfaust, read_anime, read_dfaust
from fourd.ops.mesh_sdf import interpolate_surface, mesh_signed_distance, sample_surface, winding_number

log = logging.getLogger(__name__)

CACHE_VERSION = 1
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
    "center",
    "scale",
)


@dataclass(frozen=True)
class SequenceRef:
    """One raw sequence: ``key`` is the hdf5 dataset for D-FAUST files, None for ``.anime``."""

    name: str
    path: str
    key: Optional[str] = None

    @property
    def identity(self) -> str:
        # DeformingThings4D "<identity>_<action>", D-FAUST "<subject>_<motion>"
        return self.name.split("_", 1)[0]

    def load(self) -> MeshSequence:
        return read_dfaust(self.path, self.key) if self.key is not None else read_anime(self.path)


def as_dataset_config(cfg) -> DatasetConfig:
    """A `DatasetConfig` from a dataclass, a DictConfig or a plain dict; unknown keys are an error naming them."""
    if isinstance(cfg, DatasetConfig):
        return cfg
    if OmegaConf.is_config(cfg):  # resolve interpolations such as ${dataset.data_dir} while the root is attached
        cfg = OmegaConf.to_container(cfg, resolve=True)
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DatasetConfig), cfg))


# ------------------------------------------------------------------------------------------------------ discovery
def discover_sequences(data_dir, fmt: str) -> Tuple[List[SequenceRef], List[dict]]:
    """All sequences under ``data_dir``, sorted by name, and the unreadable files as report entries."""
    root = Path(data_dir)
    if not root.is_dir():
        raise FileNotFoundError(f"dataset.data_dir {str(root)!r} does not exist")
    refs, bad = [], []
    if fmt == "anime":
        for path in sorted(root.rglob("*.anime")):
            refs.append(SequenceRef(path.stem, str(path)))
    elif fmt == "dfaust":
        for path in sorted(root.rglob("*.hdf5")):
            try:
                keys = list_dfaust(path)
            except FormatError as exc:
                bad.append({"sequence": path.stem, "path": str(path), "reason": exc.problem})
                continue
            refs.extend(SequenceRef(k, str(path), k) for k in keys)
    else:
        raise ValueError(f"dataset.format must be 'anime' or 'dfaust', got {fmt!r}")
    names = [r.name for r in refs]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ValueError(f"sequence names are not unique under {root}: {dupes[:5]}")
    refs.sort(key=lambda r: r.name)
    return refs, bad


def has_raw_data(data_dir, fmt: str) -> bool:
    root = Path(data_dir)
    pattern = "*.anime" if fmt == "anime" else "*.hdf5"
    return root.is_dir() and any(root.rglob(pattern))


# ----------------------------------------------------------------------------------------------------------- items
def frame_selections(num_source_frames: int, cfg: PreprocessConfig) -> List[Tuple[str, np.ndarray]]:
    """(item suffix, frame indices (T,)) for every item of a sequence with ``num_source_frames`` frames."""
    if cfg.num_frames < 1:
        raise ValueError(f"preprocess.num_frames must be >= 1, got {cfg.num_frames}")
    if cfg.frame_sampling == "even":
        return [("", np.round(np.linspace(0, num_source_frames - 1, cfg.num_frames)).astype(np.int64))]
    if cfg.frame_sampling == "window":
        span = (cfg.num_frames - 1) * cfg.frame_step + 1
        starts = list(range(0, num_source_frames - span + 1, cfg.window_stride))
        if cfg.max_windows is not None:
            starts = starts[: cfg.max_windows]
        return [(f"__{s:05d}", s + cfg.frame_step * np.arange(cfg.num_frames)) for s in starts]
    raise ValueError(f"preprocess.frame_sampling must be 'even' or 'window', got {cfg.frame_sampling!r}")


def normalise(vertices: np.ndarray, box_size: float) -> Tuple[np.ndarray, np.ndarray, float]:
    """One centre and scale for all frames (T, N, 3): bounding-box centre to 0, largest side to ``box_size``."""
    lo, hi = vertices.reshape(-1, 3).min(0), vertices.reshape(-1, 3).max(0)
    center = (lo + hi) / 2
    extent = float((hi - lo).max())
    if extent <= 0:
        raise ValueError("sequence has zero extent")
    scale = box_size / extent
    return ((vertices - center) * scale).astype(np.float32), center.astype(np.float32), float(scale)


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
    verts, center, scale = normalise(seq.vertices[frames], cfg.box_size)
    faces = seq.faces
    T, N = verts.shape[:2]
    vertex_indices = rng.choice(N, size=cfg.num_vertices, replace=N < cfg.num_vertices).astype(np.int64)

    sdf_frames = range(T) if cfg.sdf_all_frames else [0]
    sdf = [sdf_samples(verts[t], faces, cfg, rng) for t in sdf_frames]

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
        "center": center,
        "scale": np.float32(scale),
    }


def save_item(path: Path, arrays: Dict[str, np.ndarray]) -> None:
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)


def load_item(path, keys: Optional[Sequence[str]] = None) -> Dict[str, np.ndarray]:
    """Arrays of one cached item (no pickles); a damaged file raises `FormatError` naming it."""
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in (keys or data.files)}
    except (OSError, ValueError, KeyError, EOFError) as exc:
        raise FormatError(path, f"damaged cache item ({exc}); delete it and rerun preprocessing") from exc


# ----------------------------------------------------------------------------------------------------------- cache
def settings_dict(ds: DatasetConfig) -> dict:
    return {"version": CACHE_VERSION, "format": ds.format, "preprocess": dataclasses.asdict(ds.preprocess)}


def cache_root(ds: DatasetConfig) -> Path:
    digest = hashlib.sha256(json.dumps(settings_dict(ds), sort_keys=True).encode()).hexdigest()[:12]
    return Path(ds.cache_dir) / digest


def _manifest(items_dir: Path, name: str) -> Path:
    return items_dir / f"{name}.json"


def sequence_done(items_dir: Path, name: str) -> Optional[List[str]]:
    """Item names of a finished sequence, or None when it still needs work."""
    path = _manifest(items_dir, name)
    if not path.exists():
        return None
    try:
        items = json.loads(path.read_text())["items"]
    except (ValueError, KeyError):
        return None
    return items if all((items_dir / f"{i}.npz").exists() for i in items) else None


def process_sequence(ref: SequenceRef, items_dir: Path, cfg: PreprocessConfig) -> dict:
    """Preprocess one sequence into its items; returns ``{"sequence", "items"}`` or ``{"sequence", "error"}``."""
    try:
        seq = ref.load()
        selections = frame_selections(seq.num_frames, cfg)
        if not selections:
            span = (cfg.num_frames - 1) * cfg.frame_step + 1
            raise FormatError(ref.path, f"sequence {ref.name!r} has {seq.num_frames} frames, fewer than a window of {span}")
        names = []
        for suffix, frames in selections:
            item = ref.name + suffix
            path = items_dir / f"{item}.npz"
            if not path.exists():
                save_item(path, build_item(seq, frames, item, cfg))
            names.append(item)
        with atomic_path(_manifest(items_dir, ref.name)) as tmp:
            tmp.write_text(json.dumps({"items": names, "path": ref.path, "key": ref.key, "frames": seq.num_frames}))
        return {"sequence": ref.name, "identity": ref.identity, "items": names}
    except (FormatError, ValueError) as exc:
        reason = exc.problem if isinstance(exc, FormatError) else str(exc)
        return {"sequence": ref.name, "path": ref.path, "error": reason}


def _worker(args):
    return process_sequence(*args)


def preprocess_dataset(ds, *, progress: bool = True) -> Path:
    """Make sure the cache of dataset config ``ds`` is complete; returns its folder.

    Generates the synthetic data first when ``ds.generate`` is set and ``data_dir`` holds no data files.
    """
    ds = as_dataset_config(ds)
    ensure_raw_data(ds)
    root = cache_root(ds)
    items_dir = root / "items"
    items_dir.mkdir(parents=True, exist_ok=True)
    for stale in items_dir.glob(".*.tmp"):  # left by a run that was killed while writing
        stale.unlink(missing_ok=True)
    settings = root / "settings.json"
    if not settings.exists():
        with atomic_path(settings) as tmp:
            tmp.write_text(json.dumps(settings_dict(ds), indent=2, sort_keys=True))

    refs, bad = discover_sequences(ds.data_dir, ds.format)
    if ds.max_sequences is not None:
        refs = refs[: ds.max_sequences]
    if not refs:
        raise FileNotFoundError(f"no {ds.format} sequences found under dataset.data_dir {ds.data_dir!r}")

    results, todo = [], []
    for ref in refs:
        done = sequence_done(items_dir, ref.name)
        if done is None:
            todo.append(ref)
        else:
            results.append({"sequence": ref.name, "identity": ref.identity, "items": done})
    skipped = len(results)

    start = time.perf_counter()
    if todo:
        from tqdm import tqdm

        jobs = [(ref, items_dir, ds.preprocess) for ref in todo]
        bar = tqdm(total=len(jobs), desc=f"preprocess {ds.name}", unit="seq", disable=not progress)
        if ds.preprocess_workers > 1 and len(jobs) > 1:
            ctx = mp.get_context("spawn")
            with ctx.Pool(min(ds.preprocess_workers, len(jobs))) as pool:
                for res in pool.imap_unordered(_worker, jobs):
                    results.append(res)
                    bar.update()
        else:
            for job in jobs:
                results.append(_worker(job))
                bar.update()
        bar.close()
    seconds = time.perf_counter() - start

    bad += [{k: r[k] for k in ("sequence", "path", "error")} for r in results if "error" in r]
    good = sorted((r for r in results if "error" not in r), key=lambda r: r["sequence"])
    index = {
        "sequences": [{"name": r["sequence"], "identity": r["identity"], "items": r["items"]} for r in good],
    }
    with atomic_path(root / "index.json") as tmp:
        tmp.write_text(json.dumps(index, indent=1))
    summary = {
        "sequences": len(good),
        "items": sum(len(r["items"]) for r in good),
        "processed": len(todo) - sum("error" in r for r in results),
        "already_done": skipped,
        "bad": len(bad),
        "seconds": round(seconds, 2),
    }
    with atomic_path(root / "report.json") as tmp:
        tmp.write_text(json.dumps({"summary": summary, "bad": bad}, indent=1))
    log.info("preprocess %s: %s (cache %s)", ds.name, summary, root)
    for b in bad:
        log.warning("skipped %s (%s): %s", b["sequence"], b["path"], b.get("error", b.get("reason")))
    return root


def ensure_raw_data(ds: DatasetConfig) -> None:
    """Generate the synthetic dataset into ``ds.data_dir`` when configured and no data files are there yet."""
    if has_raw_data(ds.data_dir, ds.format):
        return
    if ds.generate is None:
        raise FileNotFoundError(
            f"dataset.data_dir {ds.data_dir!r} holds no {'.anime' if ds.format == 'anime' else '.hdf5'} files "
            f"(dataset {ds.name!r}); point dataset.data_dir at the data"
        )
    from fourd.data.synthetic import SyntheticConfig, generate_dataset

    gen = ds.generate
    config = SyntheticConfig.preset(gen.preset, seed=gen.seed, animals=gen.animals, humans=gen.humans, **dict(gen.overrides))
    log.info("generating synthetic data (%s) into %s", gen.preset, ds.data_dir)
    generate_dataset(ds.data_dir, config)


# ----------------------------------------------------------------------------------------------------------- split
def make_split(groups: Sequence[str], cfg: SplitConfig) -> Dict[str, List[str]]:
    """Seeded split of group names into train/val/test by the configured fractions (each non-empty when possible)."""
    total = cfg.train + cfg.val + cfg.test
    if abs(total - 1.0) > 1e-6 or min(cfg.train, cfg.val, cfg.test) < 0:
        raise ValueError(f"split fractions must be >= 0 and sum to 1, got {cfg.train}/{cfg.val}/{cfg.test}")
    groups = sorted(set(groups))
    order = np.random.default_rng(cfg.seed).permutation(len(groups))
    n = len(groups)
    n_val = int(round(cfg.val * n))
    n_test = int(round(cfg.test * n))
    if n >= 3:
        n_val = max(n_val, 1 if cfg.val > 0 else 0)
        n_test = max(n_test, 1 if cfg.test > 0 else 0)
    n_train = n - n_val - n_test
    shuffled = [groups[i] for i in order]
    return {
        "train": sorted(shuffled[:n_train]),
        "val": sorted(shuffled[n_train : n_train + n_val]),
        "test": sorted(shuffled[n_train + n_val :]),
    }


def load_or_make_split(ds: DatasetConfig, index: dict) -> Dict[str, List[str]]:
    """Split of the sequences in ``index`` (by sequence or identity), read from ``<cache_dir>/split.json`` when
    it exists, else made and written there. Returns ``{split: [sequence names]}``."""
    cfg = ds.split
    if cfg.group_by not in ("sequence", "identity"):
        raise ValueError(f"dataset.split.group_by must be 'sequence' or 'identity', got {cfg.group_by!r}")
    key = "name" if cfg.group_by == "sequence" else "identity"
    path = Path(ds.cache_dir) / "split.json"
    settings = dataclasses.asdict(cfg)
    groups = sorted({s[key] for s in index["sequences"]})
    if path.exists():
        stored = json.loads(path.read_text())
        if stored.get("settings") != settings:
            raise ValueError(
                f"{path} was made with split settings {stored.get('settings')}, not {settings}; "
                "delete it to make a new split"
            )
        assigned = {g for part in stored["groups"].values() for g in part}
        new = [g for g in groups if g not in assigned]
        if new:
            raise ValueError(f"{path} does not assign {len(new)} groups found in the data (e.g. {new[:3]}); delete it to re-split")
        split_groups = stored["groups"]
    else:
        split_groups = make_split(groups, cfg)
        with atomic_path(path) as tmp:
            tmp.write_text(json.dumps({"settings": settings, "groups": split_groups}, indent=1))
    lookup = {g: part for part, gs in split_groups.items() for g in gs}
    out = {"train": [], "val": [], "test": []}
    for s in index["sequences"]:
        if s[key] in lookup:
            out[lookup[s[key]]].append(s["name"])
    return out


# ------------------------------------------------------------------------------------------------------ command line
def run(cfg) -> dict:
    """Generate (if configured), preprocess, split, and write a preview strip into the current run folder."""
    ds = as_dataset_config(cfg.dataset)
    root = preprocess_dataset(ds)
    index = json.loads((root / "index.json").read_text())
    split = load_or_make_split(ds, index)
    report = json.loads((root / "report.json").read_text())
    out = {"cache": str(root), "split": {k: len(v) for k, v in split.items()}, **report["summary"]}
    if cfg.preview_sequences > 0 and index["sequences"]:
        from fourd.io.preview import save_strip

        picks = np.linspace(0, len(index["sequences"]) - 1, min(cfg.preview_sequences, len(index["sequences"])))
        names = [index["sequences"][int(i)]["items"][0] for i in np.unique(np.round(picks).astype(int))]
        seqs = [MeshSequence(*(load_item(root / "items" / f"{n}.npz", ["mesh_vertices", "faces"]).values())) for n in names]
        run_dir = _run_dir()
        out["preview"] = str(run_dir / "preview.png")
        save_strip(out["preview"], seqs, num_frames=cfg.preview_frames, titles=names)
    log.info("%s", json.dumps(out))
    print(json.dumps(out, indent=1))
    return out


def _run_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else Path.cwd()


def main() -> None:
    import hydra

    import fourd.config  # noqa: F401  (registers the schemas)

    hydra.main(config_path="../../conf", config_name="preprocess", version_base="1.3")(run)()


if __name__ == "__main__":
    main()
