"""What made a resumable output: its settings file, and the refusal to resume with other inputs.

A command that resumes into an existing folder (``command.out``, a rerun into the same run folder) records
everything that determines its results in a JSON file there (checkpoint sha256s, the dataset's preprocessing, split
and cache, the command's own settings) and compares it on every rerun: any difference is an `InputError` that names
the first differing entries, old and new, instead of results silently mixed from two setups.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Dict, List

from fourd.config import InputError
from fourd.data.formats import atomic_path

__all__ = ["differences", "check_settings_file", "dataset_provenance", "write_json"]


def _flat(value: Any, prefix: str = "") -> Dict[str, Any]:
    if isinstance(value, dict) and value:
        out = {}
        for key, sub in value.items():
            out.update(_flat(sub, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix or "<root>": value}


def differences(old: Any, new: Any, *, limit: int = 3) -> List[str]:
    """``["key: old -> new", ...]`` for the first ``limit`` dotted keys whose values differ (nested dicts flattened;
    long values shortened)."""
    a, b = _flat(json.loads(json.dumps(old, default=str))), _flat(json.loads(json.dumps(new, default=str)))

    def short(v):
        text = "(absent)" if v is _ABSENT else json.dumps(v)
        return text if len(text) <= 80 else text[:77] + "..."

    keys = [k for k in sorted(set(a) | set(b)) if a.get(k, _ABSENT) != b.get(k, _ABSENT)]
    out = [f"{k}: {short(a.get(k, _ABSENT))} -> {short(b.get(k, _ABSENT))}" for k in keys[:limit]]
    if len(keys) > limit:
        out.append(f"and {len(keys) - limit} more")
    return out


_ABSENT = object()


def write_json(path: Path, value: Any) -> None:
    """``value`` as JSON at ``path``, atomically (its folder is made)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".json") as tmp:
        tmp.write_text(json.dumps(value, indent=1, default=str))


def check_settings_file(path, settings: Dict[str, Any], what: str) -> None:
    """Resume only what ``settings`` made: when ``path`` exists it must record the same settings, else an
    `InputError` naming the differences; when it does not, ``settings`` are written there."""
    path = Path(path)
    if path.exists():
        try:
            old = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: not a readable settings file ({exc}); use a fresh output folder") from None
        diff = differences(old, settings)
        if diff:
            raise InputError(f"{path.parent} holds {what} made with other settings ({'; '.join(diff)}); use a fresh "
                             "output folder, or the same settings to resume")
        return
    write_json(path, settings)


def dataset_provenance(ds) -> Dict[str, Any]:
    """What of a `fourd.config.DatasetConfig` decides its items: the format, the data and cache folders (resolved),
    the selection, the preprocessing and the split settings."""
    from fourd.data.preprocess import cache_root

    return {"name": ds.name, "format": ds.format, "data_dir": str(Path(ds.data_dir).resolve()),
            "cache": str(cache_root(ds).resolve()), "subsets": ds.subsets, "max_sequences": ds.max_sequences,
            "preprocess": dataclasses.asdict(ds.preprocess), "split": dataclasses.asdict(ds.split)}
