"""Encoding dataset splits into stage-2 latents with a frozen `Stage1` (reading and writing the file:
`fourd.data.latent_file`)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Dict, Sequence

import numpy as np
import torch

from fourd.config import InputError
from fourd.data.formats import FormatError
from fourd.data.latent_file import read_latents, write_latents

__all__ = ["encode_dataset", "ensure_latents", "latents_inputs"]

log = logging.getLogger(__name__)


def encode_dataset(stage1, dataset, *, batch_size: int = 8) -> Dict[str, np.ndarray]:
    """Encode every item of a `FourDDataset` with `Stage1.encode`:
    ``{"names" (N,) str, "shape" (N, Ds), "motion" (N, K, Dm)}``."""
    loader = torch.utils.data.DataLoader(dataset, batch_size=batch_size, shuffle=False)
    names, shapes, motions = [], [], []
    for batch in loader:
        s, m = stage1.encode(batch["vertices"].to(stage1.device))
        names += list(batch["name"])
        shapes.append(s.cpu().numpy())
        motions.append(m.cpu().numpy())
    return {"names": np.array(names), "shape": np.concatenate(shapes).astype(np.float32),
            "motion": np.concatenate(motions).astype(np.float32)}


def latents_inputs(stage1, datamodule, splits: Sequence[str]) -> dict:
    """What determines a latents file: the stage-1 checkpoints' sha256, the dataset's settings and cache, the
    splits asked for."""
    from fourd.pipeline.provenance import dataset_provenance

    return {"stage1": stage1.fingerprint(), "dataset": dataset_provenance(datamodule.cfg), "splits": sorted(splits)}


def ensure_latents(path, stage1, datamodule, *, splits: Sequence[str] = ("train", "val", "test"),
                   batch_size: int = 8, on_mismatch: str = "encode") -> Path:
    """Encode ``splits`` of ``datamodule`` with ``stage1`` into ``path``, unless the file there was made from the
    same inputs (`latents_inputs`). A file made from other inputs is encoded again (``on_mismatch="encode"``: the
    stage-2 run's own latents) or refused with an `InputError` naming the difference (``"refuse"``: a file the user
    named)."""
    from fourd.pipeline.provenance import differences

    if on_mismatch not in ("encode", "refuse"):
        raise ValueError(f"on_mismatch must be 'encode' or 'refuse', got {on_mismatch!r}")
    want = latents_inputs(stage1, datamodule, splits)
    path = Path(path)
    if path.exists():
        try:
            meta = read_latents(path)["meta"]
            have = meta.get("inputs") or {"stage1": meta.get("stage1"), "dataset": None, "splits": meta.get("splits")}
        except FormatError as exc:
            if on_mismatch == "refuse":
                raise InputError(f"{path}: exists and is not a latents file ({exc}); name another file") from None
            have = None
        diff = differences(have, want) if have is not None else ["not a latents file"]
        if not diff:
            return path
        if on_mismatch == "refuse":
            raise InputError(f"{path} holds latents made from other inputs ({'; '.join(diff)}); name another file, "
                             "or delete it to encode again")
        log.info("%s was made from other inputs (%s): encoding again", path, "; ".join(diff))
    datamodule.setup()
    encoded = {s: encode_dataset(stage1, datamodule.dataset(s), batch_size=batch_size) for s in splits
               if len(datamodule.dataset(s))}
    log.info("encoded latents %s into %s", {k: len(v["names"]) for k, v in encoded.items()}, path)
    return write_latents(path, encoded, stage1=want["stage1"], inputs=want)
