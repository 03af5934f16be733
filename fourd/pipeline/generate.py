"""Generation (paper Sec. 3.3): noise -> prior -> z = [s | m] -> 4D mesh sequences.

The chain of one sample::

    z (D,) --split--> s (Ds,), m (K, Dm)
    s --SDF decoder--> ONE mesh extraction (frame 0): V0 (N, 3), F (F, 3)
    V0 --skinning predictor--> W (N, K) --Eq. 2--> centres C (K, 3)
    m, t = linspace(0, 1, T), C --transformation decoder--> transforms (T, K, 7)
    V0, W, C, transforms --LBS (Eq. 3)--> vertices (T, N, 3): a `MeshSequence` with one face list.

Any number of frames works: the transformation decoder is continuous in t.

``mode="per_frame"`` exists ONLY as the speed baseline of benchmarks: it extracts the mesh once per frame (what a
4D occupancy / SDF field such as HyperDiffusion's must do, since its surface changes with t) and skins each
extraction with that frame's transforms. Our shape field does not depend on t, so for a deterministic field it gives
the same vertices as ``mode="ours"``, only T times slower in extraction. Do not use it for anything else.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Dict, List, Optional

import numpy as np
import torch

from fourd.data.formats import MeshSequence
from fourd.io.export import RiggedMotion

__all__ = ["Sample", "generate", "decode_sample", "GENERATION_MODES", "check_sampler"]

GENERATION_MODES = ("ours", "per_frame")


def check_sampler(sampler: Dict, diffusion, where: str, *, max_steps: int) -> None:
    """`fourd.config.ConfigError` naming ``<where>.<key>`` unless the sampler settings ``{"name", "steps", "eta",
    "guidance_scale"}`` (missing keys: not checked) can run: a known sampler, ``1 <= steps <=`` the schedule's
    ``num_train_timesteps`` (when discrete) and ``max_steps`` (``limits.sampler_steps``; continuous time has no
    other bound), ``eta >= 0``, a finite ``guidance_scale``."""
    import math

    from fourd.config import ConfigError, check_size
    from fourd.diffusion.gaussian import SAMPLERS

    if "name" in sampler and sampler["name"] not in SAMPLERS:
        raise ConfigError(f"{where}.name", sampler["name"], f"must be one of {', '.join(SAMPLERS)}")
    n = int(getattr(diffusion, "num_train_timesteps", 0) or 0)
    if "steps" in sampler:
        limit, key = (min(n, max_steps), "the schedule's num_train_timesteps" if n <= max_steps else
                      "limits.sampler_steps") if n > 0 else (max_steps, "limits.sampler_steps")
        check_size(f"{where}.steps", sampler["steps"], limit, key)
    for key, low in (("eta", 0.0), ("guidance_scale", None)):
        value = sampler.get(key)
        if key not in sampler:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or (
                low is not None and value < low):
            raise ConfigError(f"{where}.{key}", value, "must be a finite number" + (f" >= {low}" if low is not None
                                                                                     else ""))


@dataclass
class Sample:
    """One generated 4D shape.

    sequence: the `MeshSequence` (vertices (T, N, 3) float32, faces (F, 3) int64), or None when the decoded SDF
        has no surface (then ``error`` says why).
    weights: (N, K) float32 skinning weights of the frame-0 vertices, or None without a surface.
    latent: (D,) float32, the denormalised z = [s | m] the prior sampled.
    extract_seconds: time spent in mesh extraction (one extraction, or T of them in ``per_frame`` mode).
    total_seconds: this sample's share of the diffusion sampling (batch time / num) + extraction + skinning.
    error: None, or the reason there is no sequence.
    rig: the sample's deformation representation (rest vertices, weights, part centres, transforms (T, K, 7)),
        what the rigged GLB export writes as a glTF skin; None without a surface or in ``per_frame`` mode.
    """

    sequence: Optional[MeshSequence]
    weights: Optional[np.ndarray]
    latent: np.ndarray
    extract_seconds: float
    total_seconds: float
    error: Optional[str] = None
    rig: Optional[RiggedMotion] = None


@torch.inference_mode()
def decode_sample(stage1, shape: torch.Tensor, motion: torch.Tensor, times: torch.Tensor, *,
                  resolution: int = 128, method: str = "hierarchical", mode: str = "ours",
                  batch_points: int = 65536, precision: str = "fp32") -> Dict[str, object]:
    """Decode one latent with timing through a `Stage1`: shape (Ds,), motion (K, Dm), times (T,) float in [0, 1] ->
    ``{"sequence": MeshSequence, "weights": (N, K) float32, "extract_seconds": float}`` and, in ``ours`` mode,
    ``"rig"``: the `RiggedMotion` (rest vertices, weights, centres, transforms) that skinned it.

    ``mode="ours"``: one frame-0 extraction, skinned at every t (`Stage1.decode_rigged`: the one decode path).
    ``mode="per_frame"``: the timing baseline, one extraction per frame, each skinned with its own frame's
    transforms. An empty level set raises ValueError.
    """
    if mode not in GENERATION_MODES:
        raise ValueError(f"mode must be one of {GENERATION_MODES}, got {mode!r}")
    if times.ndim != 1 or len(times) < 1:
        raise ValueError(f"times must have shape (T,) with T >= 1, got {tuple(times.shape)}")
    opts = dict(resolution=resolution, method=method, batch_points=batch_points, precision=precision)
    times = times.to(shape.device)
    if mode == "ours":
        dec = stage1.decode_rigged(shape, motion, times, **opts)
        weights = dec.rig.weights.cpu().numpy()
        rigged = RiggedMotion(dec.rest_vertices.cpu().numpy(), weights, dec.rig.centers.cpu().numpy(),
                              dec.transforms.cpu().numpy())
        return {"sequence": dec.sequence, "weights": weights, "extract_seconds": dec.extract_seconds, "rig": rigged}
    frames, seconds, faces0, weights0 = [], 0.0, None, None
    for i in range(len(times)):
        v_t, f_t, s = stage1.extract(shape, **opts)  # a 4D field would be queried at times[i] here
        seconds += s
        rig = stage1.rig(v_t)
        verts = stage1.animate(v_t, motion, times[i : i + 1], rig=rig)  # (1, N_t, 3)
        if faces0 is None:
            faces0, weights0 = f_t, rig.weights
        elif f_t.shape != faces0.shape or not np.array_equal(f_t, faces0):
            raise ValueError(f"per_frame mode: frame {i} extracted a different mesh ({len(f_t)} faces vs "
                             f"{len(faces0)}); such a field cannot form one MeshSequence")
        frames.append(verts[0].cpu().numpy())
    return {"sequence": MeshSequence(np.stack(frames), faces0), "weights": weights0.cpu().numpy(),
            "extract_seconds": seconds}


def generate(module, num: int, *, num_frames: int = 16, resolution: int = 128, seed: int = 0,
             condition_points: Optional[torch.Tensor] = None, method: str = "hierarchical", mode: str = "ours",
             sampler: Optional[Dict] = None, batch_points: int = 65536, precision: str = "fp32") -> List[Sample]:
    """Sample ``num`` 4D shapes from a `LatentDiffusionModule` and decode each with its frozen stage-1 networks.

    Args:
        module: the stage-2 `LatentDiffusionModule` (``module.sample``, ``split_latent``, its frozen ``stage1``).
        num: number of samples (>= 1).
        num_frames: T, frames at t = linspace(0, 1, T) (any T >= 1).
        resolution: marching-cubes grid samples per axis.
        seed: seeds the prior's noise; the same seed gives the same samples.
        condition_points: (num, C, 3) float point clouds, required iff ``module.condition == "pointcloud"``.
        method: ``"hierarchical"`` or ``"dense"`` extraction.
        mode: ``"ours"`` (one extraction per sequence) or ``"per_frame"`` (timing baseline only, see module doc).
        sampler: overrides of ``module.sampler`` (``name``, ``steps``, ``eta``, ``guidance_scale``).
        batch_points, precision: field evaluation chunk size and autocast precision.
    Returns:
        one `Sample` per latent, in order; a latent whose SDF has no surface gives ``sequence=None`` and ``error``.
    """
    if not isinstance(num, (int, np.integer)) or num < 1:
        raise ValueError(f"num must be a positive int, got {num!r}")
    if not isinstance(num_frames, (int, np.integer)) or num_frames < 1:
        raise ValueError(f"num_frames must be a positive int, got {num_frames!r}")
    if mode not in GENERATION_MODES:
        raise ValueError(f"mode must be one of {GENERATION_MODES}, got {mode!r}")
    conditional = getattr(module, "condition", "none") == "pointcloud"
    if conditional:
        if condition_points is None:
            raise ValueError("condition_points: this model is point-cloud conditional; give (num, C, 3) points")
        condition_points = torch.as_tensor(condition_points, dtype=torch.float32, device=module.device)
        if condition_points.ndim != 3 or condition_points.shape[0] != num or condition_points.shape[-1] != 3:
            raise ValueError(f"condition_points must have shape ({num}, C, 3), got {tuple(condition_points.shape)}")
    elif condition_points is not None:
        raise ValueError("condition_points given, but this model is unconditional (model.condition='none')")

    t0 = time.perf_counter()
    z = module.sample(num, condition_points=condition_points, seed=seed, sampler=sampler)  # (num, D)
    sample_share = (time.perf_counter() - t0) / num
    shapes, motions = module.split_latent(z)  # (num, Ds), (num, K, Dm)
    times = torch.linspace(0, 1, num_frames, device=z.device)
    out = []
    for i in range(num):
        t1 = time.perf_counter()
        latent = z[i].detach().cpu().numpy().astype(np.float32)
        try:
            dec = decode_sample(module.stage1, shapes[i], motions[i], times, resolution=resolution,
                                method=method, mode=mode, batch_points=batch_points, precision=precision)
        except ValueError as exc:
            out.append(Sample(None, None, latent, 0.0, sample_share + time.perf_counter() - t1, str(exc)))
            continue
        seq = dec["sequence"]
        error = None if np.isfinite(seq.vertices).all() else "the skinned vertices contain NaN or inf"
        out.append(Sample(seq if error is None else None, dec["weights"] if error is None else None, latent,
                          dec["extract_seconds"], sample_share + time.perf_counter() - t1, error,
                          dec.get("rig") if error is None else None))
    return out
