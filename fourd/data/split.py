"""The train/val/test split of a preprocessed dataset: seeded and stored, grown without reshuffling, or read from a
protocol's split lists (D-FAUST: Occupancy Flow / CaDeX ``train.lst`` / ``val.lst`` / ``test.lst``).

The seeded split is ``<cache_dir>/split.json`` (shared by every preprocessing setting of the dataset), made once with
exact fractions; a group (sequence or identity) that appears later is assigned by a seeded hash of its name alone
(`assign_group`), so no assigned group ever moves and the test set only grows.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from pathlib import Path
from typing import Dict, List, Sequence

import numpy as np

from fourd.config import ConfigError, DatasetConfig, SplitConfig
from fourd.data.formats import FormatError, atomic_path, open_regular

log = logging.getLogger(__name__)


class DatasetError(ValueError):
    """The data as a whole cannot be used as configured (names not unique, a split file that disagrees)."""


def make_split(groups: Sequence[str], cfg: SplitConfig) -> Dict[str, List[str]]:
    """Seeded split of group names into train/val/test by the configured fractions (each non-empty when possible)."""
    cfg.check()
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


def assign_group(group: str, cfg: SplitConfig) -> str:
    """The split of a group that joins after the split was made: a seeded hash of its name, uniform in [0, 1),
    against the fractions; it depends on nothing else, so existing assignments never move."""
    u = int(hashlib.sha256(f"{cfg.seed}/{group}".encode()).hexdigest()[:13], 16) / 16**13
    return "train" if u < cfg.train else "val" if u < cfg.train + cfg.val else "test"


def _split_settings(cfg: SplitConfig) -> dict:
    return {k: getattr(cfg, k) for k in ("train", "val", "test", "seed", "group_by")}


def read_split_lists(cfg: SplitConfig) -> Dict[str, List[str]]:
    """``{split: [names]}`` from the list files in ``cfg.lists`` (one name per line, ``#`` comments)."""
    folder = Path(cfg.lists)
    out = {}
    for part in ("train", "val", "test"):
        path = folder / cfg.list_files[part]
        if not os.path.lexists(path):
            raise ConfigError("dataset.split.lists", cfg.lists, f"has no {cfg.list_files[part]} ({path} is missing)")
        try:
            with open_regular(path) as fh:  # a FIFO or a device is refused without blocking
                text = fh.read().decode("utf-8")
        except FormatError as exc:
            raise ConfigError("dataset.split.lists", cfg.lists, str(exc)) from exc
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError("dataset.split.lists", cfg.lists, f"{path} cannot be read as UTF-8 text ({exc})") from exc
        lines = (line.split("#", 1)[0].strip() for line in text.splitlines())
        out[part] = [line for line in lines if line]
    return out


def split_from_lists(cfg: SplitConfig, index: dict) -> Dict[str, List[str]]:
    """Sequences by the protocol's lists: an entry names a sequence (``50002_chicken_wings``) or a whole subject
    (``50002``). Sequences in no list are left out, names in a list but not in the data are logged."""
    lists = read_split_lists(cfg)
    out = {"train": [], "val": [], "test": []}
    used = set()
    for s in index["sequences"]:
        parts = [p for p, names in lists.items() if s["name"] in names or s["identity"] in names]
        if len(parts) > 1:
            raise DatasetError(f"dataset.split.lists {cfg.lists!r}: sequence {s['name']!r} is in {parts}; one list each")
        if parts:
            out[parts[0]].append(s["name"])
            used.update({s["name"], s["identity"]})
    unused = {p: [n for n in names if n not in used] for p, names in lists.items()}
    for part, names in unused.items():
        if names:
            log.warning("split list %s names %d sequences not in the data (e.g. %s)", cfg.list_files[part], len(names),
                        names[:3])
    left = [s["name"] for s in index["sequences"] if s["name"] not in used]
    if left:
        log.warning("%d sequences are in none of the split lists and are left out (e.g. %s)", len(left), left[:3])
    return out


def _read_split_file(path: Path) -> dict:
    """``{"settings", "groups": {split: [groups]}}`` of a stored split; a damaged one is a `DatasetError` naming it."""
    try:
        with open_regular(path) as fh:
            stored = json.loads(fh.read().decode("utf-8"))
        groups = stored["groups"]
        if not (isinstance(groups, dict) and set(groups) == {"train", "val", "test"}
                and all(isinstance(g, list) and all(isinstance(n, str) for n in g) for g in groups.values())):
            raise ValueError("'groups' must map train, val and test to lists of names")
    except (FormatError, OSError, ValueError, KeyError, TypeError) as exc:  # JSON and UTF-8 errors are ValueErrors
        raise DatasetError(f"{path} is not a readable split file ({exc}); delete it to make a new split") from exc
    return stored


def load_or_make_split(ds: DatasetConfig, index: dict) -> Dict[str, List[str]]:
    """Split of the sequences in ``index`` (by sequence or identity), read from ``<cache_dir>/split.json`` when
    it exists, else made and written there; groups the file does not know yet are added with `assign_group` and
    the file rewritten. With ``dataset.split.lists`` the lists decide. Returns ``{split: [sequence names]}``."""
    cfg = ds.split
    cfg.check()
    if cfg.lists is not None:
        return split_from_lists(cfg, index)
    key = "name" if cfg.group_by == "sequence" else "identity"
    path = Path(ds.cache_dir) / "split.json"
    settings = _split_settings(cfg)
    groups = sorted({s[key] for s in index["sequences"]})
    if not groups:
        raise DatasetError(f"no sequences to split for dataset {ds.name!r}; {path} left as it is")
    if path.exists():
        stored = _read_split_file(path)
        if stored.get("settings") != settings:
            raise DatasetError(
                f"{path} was made with split settings {stored.get('settings')}, not {settings}; "
                "delete it to make a new split"
            )
        split_groups = stored["groups"]
        assigned = {g for part in split_groups.values() for g in part}
        new = [g for g in groups if g not in assigned]
        if new:
            for g in new:
                split_groups[assign_group(g, cfg)].append(g)
            split_groups = {k: sorted(v) for k, v in split_groups.items()}
            log.info("split %s: %d new groups added (%s), existing assignments kept", path, len(new),
                     {k: sum(assign_group(g, cfg) == k for g in new) for k in split_groups})
            with atomic_path(path) as tmp:
                tmp.write_text(json.dumps({"settings": settings, "groups": split_groups}, indent=1))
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
