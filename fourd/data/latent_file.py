"""The latents file of stage 2, read and written in one place.

One ``.npz`` (no pickles) holds, per split, ``<split>/names`` (N,) str, ``<split>/shape`` (N, Ds) float32 and
``<split>/motion`` (N, K, Dm) float32; ``mean`` / ``std`` (D,) float32, the per-dimension statistics of the
training split's z = [s | m] that stage 2 normalises by; and ``meta``, a JSON string with the latent layout and
the sha256 of the stage-1 checkpoints that encoded them (``stage1``), so a stale file is detected.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Dict, Optional

import numpy as np

from fourd.data.formats import FormatError, atomic_path

__all__ = ["write_latents", "read_latents", "latent_splits", "latents_match"]

SPLITS = ("train", "val", "test")


def write_latents(path, splits: Dict[str, Dict[str, np.ndarray]], *, stage1: Dict[str, Optional[str]],
                  inputs: Optional[dict] = None) -> Path:
    """Store ``{split: {"names", "shape", "motion"}}`` with the training split's statistics and ``stage1``
    (``{"sdf": sha256, "deformation": sha256}``) in ``meta``, atomically; ``inputs``: a JSON-able record of
    everything else that made the file (dataset settings, splits asked for), kept as ``meta["inputs"]``."""
    if "train" not in splits:
        raise ValueError("write_latents: the training split is needed for the normalisation statistics")
    arrays = {}
    for split, enc in splits.items():
        arrays[f"{split}/names"] = np.asarray(enc["names"]).astype(str)
        arrays[f"{split}/shape"] = np.asarray(enc["shape"], np.float32)
        arrays[f"{split}/motion"] = np.asarray(enc["motion"], np.float32)
    train = splits["train"]
    z = np.concatenate([train["shape"], train["motion"].reshape(len(train["motion"]), -1)], axis=1)
    arrays["mean"] = z.mean(0).astype(np.float32)
    arrays["std"] = np.maximum(z.std(0), 1e-6).astype(np.float32)
    meta = {"stage1": dict(stage1), "shape_dim": int(train["shape"].shape[1]),
            "num_parts": int(train["motion"].shape[1]), "motion_dim": int(train["motion"].shape[2]),
            "splits": sorted(splits)}
    if inputs is not None:
        meta["inputs"] = inputs
    arrays["meta"] = np.array(json.dumps(meta))
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    return Path(path)


def read_latents(path) -> Dict[str, object]:
    """Every array of a latents file, and ``meta`` (a dict). A missing or malformed file is a `FormatError`."""
    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
        meta = json.loads(str(out.pop("meta")))
        for key in ("mean", "std"):
            out[key] = np.asarray(out[key], np.float32)
    except (OSError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        raise FormatError(path, f"not a readable latents file ({type(exc).__name__}: {exc})") from None
    out["meta"] = meta
    return out


def latent_splits(latents: Dict[str, object]) -> Dict[str, tuple]:
    """``{split: (names list, z (N, D) float32)}`` for the splits a read latents file holds."""
    out = {}
    for split in SPLITS:
        if f"{split}/names" in latents:
            shape, motion = latents[f"{split}/shape"], latents[f"{split}/motion"]
            out[split] = (list(latents[f"{split}/names"]),
                          np.concatenate([shape, motion.reshape(len(motion), -1)], 1).astype(np.float32))
    return out


def latents_match(path, stage1: Dict[str, Optional[str]]) -> bool:
    """Whether ``path`` exists, reads, and was encoded by the stage-1 checkpoints with these sha256s."""
    if not Path(path).is_file():
        return False
    try:
        meta = read_latents(path)["meta"]
    except FormatError:
        return False
    return meta.get("stage1") == dict(stage1)
