"""Encoding dataset splits into stage-2 latents with a frozen `Stage1` (reading and writing the file:
`fourd.data.latent_file`)."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Dict, Sequence

import numpy as np
import torch

from fourd.data.latent_file import latents_match, write_latents

__all__ = ["encode_dataset", "ensure_latents"]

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


def ensure_latents(path, stage1, datamodule, *, splits: Sequence[str] = ("train", "val", "test"),
                   batch_size: int = 8) -> Path:
    """Encode ``splits`` of ``datamodule`` with ``stage1`` into ``path``, unless the file there was encoded by the
    same stage-1 checkpoints (their sha256s)."""
    fingerprint = stage1.fingerprint()
    if latents_match(path, fingerprint):
        return Path(path)
    datamodule.setup()
    encoded = {s: encode_dataset(stage1, datamodule.dataset(s), batch_size=batch_size) for s in splits
               if len(datamodule.dataset(s))}
    log.info("encoded latents %s into %s", {k: len(v["names"]) for k, v in encoded.items()}, path)
    return write_latents(path, encoded, stage1=fingerprint)
