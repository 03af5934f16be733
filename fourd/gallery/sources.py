"""Reading a run folder for the gallery: recorded paths, JSON files, the run's config, and dataset items by name.

Nothing here raises on an absent file: each reader returns None (or the reason) so the card can say what is absent.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Dict, List, Optional, Tuple, Union

import numpy as np

from fourd.data.formats import MeshSequence

log = logging.getLogger(__name__)


def locate(run_dir: Path, recorded: Union[str, Path, None]) -> Optional[Path]:
    """The file a run recorded as ``recorded`` (absolute, or relative to the directory the run started in), found
    by its trailing path parts under ``run_dir`` (so a moved or copied run folder shows its own files); None when
    the run folder does not hold it."""
    if not recorded:
        return None
    path = Path(recorded)
    parts = path.parts[1:] if path.is_absolute() else path.parts
    for k in range(len(parts)):
        candidate = run_dir.joinpath(*parts[k:])
        if candidate.is_file():
            return candidate
    return None


def read_json(path: Path) -> Optional[dict]:
    """A JSON object file, or None when absent or unreadable (with a warning naming the file)."""
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        log.warning("gallery: %s is unreadable (%s); left out", path, exc)
        return None
    return value if isinstance(value, dict) else None


def read_jsonl(path: Path) -> List[dict]:
    """The JSON-object lines of ``path`` (a line that does not parse is skipped with a warning; later lines with the
    same ``name`` replace earlier ones, as a resumed run appends)."""
    rows: Dict[str, dict] = {}
    if not path.is_file():
        return []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except ValueError:
            log.warning("gallery: %s line %d is not JSON; skipped", path, n)
            continue
        if isinstance(row, dict):
            rows[str(row.get("name", f"line {n}"))] = row
    return list(rows.values())


def load_npz(path: Optional[Path]) -> Optional[Dict[str, np.ndarray]]:
    """Every array of an ``.npz`` (no pickles), or None when absent or unreadable."""
    if path is None or not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        log.warning("gallery: %s is unreadable (%s); left out", path, exc)
        return None


def read_config(path: Path):
    """A YAML config file as an OmegaConf object, or None when absent or unreadable."""
    from omegaconf import OmegaConf

    if not path.is_file():
        return None
    try:
        return OmegaConf.load(path)
    except Exception as exc:  # YAML errors come in several types
        log.warning("gallery: %s is unreadable (%s); left out", path, exc)
        return None


def glb_sequence(path: Optional[Path]) -> Optional[MeshSequence]:
    """The `MeshSequence` of a fourd animated GLB (`fourd.io.gltf.read_animated_glb`), for strips; None if unreadable."""
    from fourd.data.formats import FormatError
    from fourd.io.gltf import read_animated_glb

    if path is None:
        return None
    try:
        return read_animated_glb(path)[0]
    except (FormatError, ValueError, OSError) as exc:
        log.warning("gallery: %s is not a readable fourd GLB (%s); no strip from it", path, exc)
        return None


class DatasetItems:
    """Items of a dataset by name (every split), read from its existing preprocessed cache: nothing is generated or
    preprocessed. ``dataset``: a dataset config (dict or DictConfig) or None; ``origin`` names where it came from.
    `mesh` / `arrays` return ``(value, None)`` or ``(None, reason)``."""

    def __init__(self, dataset, origin: str):
        self.dataset, self.origin = dataset, origin
        self._index: Optional[Dict[str, Tuple[object, int]]] = None
        self._reason: Optional[str] = None if dataset is not None else f"no dataset config ({origin})"

    def _open(self) -> Optional[str]:
        if self._index is not None or self._reason is not None:
            return self._reason
        from fourd.data.datamodule import SPLITS, FourDDataModule
        from fourd.data.preprocess import as_dataset_config, cache_root

        try:
            cfg = as_dataset_config(self.dataset)
        except Exception as exc:  # a config from another version, unresolvable interpolations ...
            self._reason = f"the dataset config of {self.origin} does not load ({type(exc).__name__}: {exc})"
            return self._reason
        root = cache_root(cfg)
        if not (root / "index.json").is_file():
            self._reason = f"the dataset cache {root} ({self.origin}) is not on this machine"
            return self._reason
        try:
            dm = FourDDataModule(cfg, progress=False)
            self._index = {n: (dm.dataset(s), i) for s in SPLITS for i, n in enumerate(dm.dataset(s).names)}
        except Exception as exc:
            self._reason = f"the dataset cache {root} does not open ({type(exc).__name__}: {exc})"
        return self._reason

    def _find(self, name: str):
        reason = self._open()
        if reason:
            return None, reason
        if name not in self._index:
            return None, f"no item {name!r} in the dataset of {self.origin}"
        return self._index[name], None

    def mesh(self, name: str) -> Tuple[Optional[MeshSequence], Optional[str]]:
        found, reason = self._find(name)
        return (found[0].get_mesh(found[1]), None) if found else (None, reason)

    def arrays(self, name: str) -> Tuple[Optional[Dict[str, np.ndarray]], Optional[str]]:
        found, reason = self._find(name)
        return (found[0].get_arrays(found[1]), None) if found else (None, reason)


def dataset_from_config(path: Path) -> Tuple[Optional[dict], str]:
    """The ``dataset`` section of a saved run config (``config.yaml``, ``.hydra/config.yaml``) as a plain dict, and
    the origin string; None when the file or the section is absent or does not resolve."""
    from omegaconf import OmegaConf

    cfg = read_config(path)
    origin = str(path)
    if cfg is None or "dataset" not in cfg:
        return None, origin
    try:
        return OmegaConf.to_container(cfg.dataset, resolve=True), origin
    except Exception as exc:
        log.warning("gallery: the dataset section of %s does not resolve (%s)", path, exc)
        return None, origin


def has_event_files(folder: Path) -> bool:
    """Whether TensorBoard would find anything under ``folder``."""
    return next(folder.rglob("events.out.tfevents*"), None) is not None
