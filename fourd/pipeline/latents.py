"""Latents for stage 2: encode splits with frozen stage-1 checkpoints into z = [s | m], store them with their
normalisation statistics and the checkpoints' paths and hashes, and detect stale files."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Dict, Sequence

import numpy as np
import torch

from fourd.data.formats import atomic_path
from fourd.systems.stage1 import checkpoint_file, encode_items, file_hash, load_module

log = logging.getLogger(__name__)


def encode_dataset(sdf_module, deformation_module, dataset, *, batch_size: int = 8, device="cpu") -> Dict[str, np.ndarray]:
    """Encode every item of a `FourDDataset`: ``{"names" (N,) str, "shape" (N, Ds), "motion" (N, K, Dm)}``."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    names, shapes, motions = [], [], []
    for batch in loader:
        s, m = encode_items(sdf_module.net, deformation_module.net, batch["vertices"].to(device))
        names += list(batch["name"])
        shapes.append(s.cpu().numpy())
        motions.append(m.cpu().numpy())
    return {"names": np.array(names), "shape": np.concatenate(shapes).astype(np.float32),
            "motion": np.concatenate(motions).astype(np.float32)}


def write_latents(path, splits: Dict[str, Dict[str, np.ndarray]], *, sdf_checkpoint, deformation_checkpoint) -> Path:
    """Store latents of several splits with per-dimension statistics of the training split's z = [s | m]
    (used for normalisation) and the stage-1 checkpoints' paths and hashes (to detect stale latents)."""
    arrays = {}
    for split, enc in splits.items():
        arrays[f"{split}/names"] = enc["names"].astype(str)
        arrays[f"{split}/shape"] = enc["shape"]
        arrays[f"{split}/motion"] = enc["motion"]
    train = splits["train"]
    z = np.concatenate([train["shape"], train["motion"].reshape(len(train["motion"]), -1)], axis=1)
    arrays["mean"] = z.mean(0).astype(np.float32)
    arrays["std"] = np.maximum(z.std(0), 1e-6).astype(np.float32)
    meta = {
        "sdf_checkpoint": str(sdf_checkpoint), "sdf_hash": file_hash(sdf_checkpoint),
        "deformation_checkpoint": str(deformation_checkpoint), "deformation_hash": file_hash(deformation_checkpoint),
        "shape_dim": int(train["shape"].shape[1]), "num_parts": int(train["motion"].shape[1]),
        "motion_dim": int(train["motion"].shape[2]), "splits": sorted(splits),
    }
    arrays["meta"] = np.array(json.dumps(meta))
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
    return Path(path)


def read_latents(path, *, check_checkpoints: bool = True) -> Dict[str, object]:
    """Read a latents file; with ``check_checkpoints`` a stage-1 checkpoint that changed since is an error."""
    from fourd.data.formats import FormatError

    try:
        with np.load(path, allow_pickle=False) as data:
            out = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise FormatError(path, f"not a readable latents file ({exc})") from exc
    meta = json.loads(str(out.pop("meta")))
    if check_checkpoints:
        for key in ("sdf", "deformation"):
            ck = meta[f"{key}_checkpoint"]
            if not Path(ck).is_file() or file_hash(ck) != meta[f"{key}_hash"]:
                raise ValueError(f"{path}: stale latents: the {key} checkpoint {ck} is missing or changed since encoding")
    out["meta"] = meta
    return out


def latents_are_current(path, sdf_checkpoint, deformation_checkpoint) -> bool:
    if not Path(path).is_file():
        return False
    try:
        meta = read_latents(path)["meta"]
    except (ValueError, OSError):
        return False
    return (meta["sdf_hash"] == file_hash(sdf_checkpoint) and meta["deformation_hash"] == file_hash(deformation_checkpoint))


def ensure_latents(path, sdf_path, deformation_path, datamodule, *, splits: Sequence[str] = ("train", "val", "test"),
                   batch_size: int = 8, device="cpu") -> Path:
    """Encode ``splits`` of ``datamodule`` with the frozen stage-1 checkpoints into ``path`` unless it is current."""
    from fourd.systems.deformation import DeformationModule
    from fourd.systems.sdf import SDFModule

    sdf_file, def_file = checkpoint_file(sdf_path), checkpoint_file(deformation_path)
    if latents_are_current(path, sdf_file, def_file):
        return Path(path)
    sdf = load_module(sdf_file, expected=SDFModule, device=device)
    dfm = load_module(def_file, expected=DeformationModule, device=device)
    datamodule.setup()
    encoded = {s: encode_dataset(sdf, dfm, datamodule.dataset(s), batch_size=batch_size, device=device) for s in splits
               if len(datamodule.dataset(s))}
    log.info("encoded latents %s into %s", {k: len(v["names"]) for k, v in encoded.items()}, path)
    return write_latents(path, encoded, sdf_checkpoint=sdf_file, deformation_checkpoint=def_file)
