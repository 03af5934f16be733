"""Whether point-cloud-conditional samples follow their condition.

The figure is the frame-0 Chamfer-L1 (`fourd.eval.reconstruction.chamfer_l1`) between points sampled on a sequence's
frame-0 surface and the condition's points. For one condition it is measured for
- the conditional sample;
- the same model's unconditional output: the same seed at guidance scale 0 (the null condition of classifier-free
  guidance, `fourd.diffusion.gaussian.GaussianDiffusion.guided_prediction`), which tells what the figure is for a
  sample that ignores the condition;
- the stage-1 reconstruction of the condition's own item (its frame-0 shape encoded and decoded), which tells what
  the figure is for the best stage 2 can do through this stage 1.

A sample that follows its condition scores near the reconstruction and well below the unconditional output.
Frame 0 is the SDF's extraction alone (motion moves later frames only), so each figure costs one extraction.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

from fourd.eval.reconstruction import chamfer_l1
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface

__all__ = ["surface_chamfer", "shape_chamfer", "condition_references", "summarise"]


def surface_chamfer(vertices: np.ndarray, faces: np.ndarray, condition: np.ndarray, *, num_points: int,
                    seed: int) -> float:
    """Chamfer-L1 between ``num_points`` area-uniform points on a mesh (V, 3), (F, 3) and condition points (C, 3)."""
    v = np.asarray(vertices, dtype=np.float64)
    fi, bary = sample_surface(v, np.asarray(faces), int(num_points), np.random.default_rng(seed))
    return chamfer_l1(interpolate_surface(v, np.asarray(faces), fi, bary), np.asarray(condition, np.float64))


def shape_chamfer(stage1, shape: torch.Tensor, condition: np.ndarray, *, resolution: int, num_points: int,
                  seed: int, **extract) -> Optional[float]:
    """`surface_chamfer` of the frame-0 surface of shape vector (Ds,) (`Stage1.extract`); None when it has no
    surface."""
    try:
        v, f, _ = stage1.extract(shape, resolution=resolution, **extract)
    except ValueError:
        return None
    return surface_chamfer(v.cpu().numpy(), f, condition, num_points=num_points, seed=seed)


def condition_references(module, conditions: np.ndarray, *, seed: int, sampler: dict, resolution: int,
                         num_points: int, items: Optional[Sequence[np.ndarray]] = None, **extract) -> List[dict]:
    """Per condition (``conditions`` (M, C, 3)): ``unconditional``, the figure of the model's output at guidance
    scale 0 for the same seed (one batch of M latents at ``seed``), and ``reconstruction``, that of the stage-1
    reconstruction of the condition's item when ``items`` gives its frame-0 vertices (M arrays (N, 3); else None).
    ``module`` is a conditional `LatentDiffusionModule`."""
    cond = torch.as_tensor(np.asarray(conditions, np.float32), device=module.device)
    z = module.sample(len(cond), condition_points=cond, seed=seed, sampler={**sampler, "guidance_scale": 0.0})
    shapes, _ = module.split_latent(z)
    out = []
    for i, points in enumerate(np.asarray(conditions)):
        row = {"unconditional": shape_chamfer(module.stage1, shapes[i], points, resolution=resolution,
                                              num_points=num_points, seed=seed + i, **extract),
               "reconstruction": None}
        if items is not None:
            v0 = torch.as_tensor(np.asarray(items[i], np.float32), device=module.device)
            with torch.inference_mode():
                shape = module.stage1.sdf.encode(v0[None])[0]
            row["reconstruction"] = shape_chamfer(module.stage1, shape, points, resolution=resolution,
                                                  num_points=num_points, seed=seed + i, **extract)
        out.append(row)
    return out


def summarise(conditional: Sequence[Optional[float]], references: Sequence[dict]) -> Dict[str, object]:
    """The means of the three figures over the conditions that have them, and how many had a surface; the ratio of
    the conditional mean to the reconstruction's (the aim: at most 2) and to the unconditional output's."""
    def mean(values):
        kept = [float(v) for v in values if v is not None]
        return (float(np.mean(kept)) if kept else None), len(kept)

    cond, n_cond = mean(conditional)
    unc, n_unc = mean(r["unconditional"] for r in references)
    rec, n_rec = mean(r["reconstruction"] for r in references)
    return {"conditional": cond, "unconditional": unc, "reconstruction": rec,
            "counts": {"conditional": n_cond, "unconditional": n_unc, "reconstruction": n_rec},
            "conditional_over_reconstruction": cond / rec if cond is not None and rec else None,
            "conditional_over_unconditional": cond / unc if cond is not None and unc else None}
