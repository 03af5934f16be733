"""``command=encode``: latents of dataset splits from frozen stage-1 checkpoints, plus a decode round trip.

An existing ``command.out`` is reused only when it was encoded from the same inputs (the stage-1 checkpoints'
sha256, the dataset's settings and cache, the splits asked for); any difference is refused, naming it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from fourd.config import ConfigError
from fourd.data.datamodule import SPLITS, FourDDataModule
from fourd.data.latent_file import read_latents
from fourd.eval.reconstruction import chamfer_l1
from fourd.io.preview import save_comparison
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface
from fourd.pipeline.commands import check_count, check_resolution, command_device
from fourd.pipeline.encoding import ensure_latents
from fourd.stage1 import Stage1


def check(cfg) -> None:
    """The settings of ``command=encode``, before any checkpoint or file is read."""
    c = cfg.command
    check_resolution(cfg)
    check_count("command.batch_size", c.batch_size)
    check_count("command.decode_items", c.decode_items, low=0)
    splits = list(c.splits) if not isinstance(c.splits, str) else [c.splits]
    if not splits or len(set(splits)) != len(splits) or not set(splits) <= set(SPLITS):
        raise ConfigError("command.splits", splits, f"must be distinct splits of {', '.join(SPLITS)}")
    if "train" not in splits:
        raise ConfigError("command.splits", splits, "must include train (its statistics normalise the latents)")


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    out = Path(c.out) if c.out else run_dir / "latents.npz"
    dm = FourDDataModule(cfg.dataset, seed=cfg.seed)
    stage1 = Stage1.from_checkpoints(c.sdf, c.deformation, device=command_device(cfg))
    ensure_latents(out, stage1, dm, splits=list(c.splits), batch_size=c.batch_size, on_mismatch="refuse")
    latents = read_latents(out)
    result = {"latents": str(out), "counts": {s: int(len(latents[f"{s}/names"])) for s in c.splits
                                               if f"{s}/names" in latents}, "decoded": []}
    if c.decode_items:
        split = c.splits[0]
        names = list(latents[f"{split}/names"])
        ds = dm.dataset(split)
        rng = np.random.default_rng(cfg.seed)
        rows = []
        for i in range(min(c.decode_items, len(names))):
            gt = ds.get_mesh(ds.names.index(names[i]))
            times = torch.linspace(0, 1, gt.num_frames)
            seq = stage1.decode(torch.as_tensor(latents[f"{split}/shape"][i], device=stage1.device),
                                torch.as_tensor(latents[f"{split}/motion"][i], device=stage1.device), times,
                                resolution=c.resolution)
            errs = []
            for t in range(gt.num_frames):
                a = interpolate_surface(seq.vertices[t].astype(np.float64), seq.faces, *sample_surface(seq.vertices[t], seq.faces, 5000, rng))
                b = interpolate_surface(gt.vertices[t].astype(np.float64), gt.faces, *sample_surface(gt.vertices[t], gt.faces, 5000, rng))
                errs.append(chamfer_l1(a, b))
            result["decoded"].append({"name": names[i], "chamfer_l1_mean_over_frames": float(np.mean(errs))})
            rows += [(f"{names[i]}: decoded", seq), ("ground truth", gt)]
        result["preview"] = str(save_comparison(run_dir / "decoded.png", rows, num_frames=6, size=160))
    return result
