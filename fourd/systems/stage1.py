"""Frozen stage-1 systems: loading a checkpoint strictly, encoding 4D shapes into (s, m), and decoding latents back
to a `MeshSequence` (one frame-0 mesh extraction, then skinning for every t)."""

from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Dict, Optional

import hydra
import numpy as np
import torch

from fourd.data.formats import MeshSequence
from fourd.systems.deformation import deform_mesh
from fourd.systems.sdf import latent_mesh


def checkpoint_file(path, *, prefer: str = "best") -> Path:
    """A ``.ckpt`` file, or a run folder's ``checkpoints/best-*.ckpt`` (``prefer="best"``) or ``last.ckpt``."""
    p = Path(path)
    if p.is_dir():
        ckdir = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        best = sorted(ckdir.glob("best-*.ckpt"), key=lambda f: f.stat().st_mtime)
        last = ckdir / "last.ckpt"
        p = best[-1] if prefer == "best" and best else last
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r}: {p} does not exist")
    return p


def file_hash(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def load_module(path, *, expected: Optional[type] = None, device="cpu", prefer: str = "best"):
    """Rebuild a system from the config stored in its checkpoint, load its weights strictly (``weights_only``),
    freeze it and put it in eval mode. A missing, foreign or mismatched checkpoint is a clear error."""
    file = checkpoint_file(path, prefer=prefer)
    try:
        ckpt = torch.load(file, map_location=device, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad file
        raise ValueError(f"{file}: not a readable checkpoint ({exc})") from exc
    config = ckpt.get("fourd_config") if isinstance(ckpt, dict) else None
    if config is None or "state_dict" not in ckpt:
        raise ValueError(f"{file}: not a fourd checkpoint (no 'fourd_config' / 'state_dict')")
    module = hydra.utils.instantiate(config["model"])
    if expected is not None and not isinstance(module, expected):
        raise ValueError(f"{file}: holds a {type(module).__name__}, expected a {expected.__name__}")
    try:
        module.load_state_dict(ckpt["state_dict"], strict=True)
    except RuntimeError as exc:
        raise ValueError(f"{file}: weights do not match the network its config builds: {exc}") from exc
    module.fourd_config = config
    module.checkpoint_path = str(file)
    module.to(device).eval().requires_grad_(False)
    return module


@torch.inference_mode()
def encode_items(sdf_net, deformation_net, vertices: torch.Tensor, *, motion_points: Optional[torch.Tensor] = None):
    """Latents of a batch: vertices (B, T, V, 3) -> shape (B, Ds), motion (B, K, Dm).

    ``motion_points`` (B, T, I, 3): encode the motion from these tracks instead (completion inputs); the part
    centres still come from the frame-0 points the skinning predictor sees.
    """
    v0 = vertices[:, 0]
    shape = sdf_net.encode(v0)
    weights = deformation_net.skinning_weights(v0)
    centers = deformation_net.part_centers(v0, weights)
    if motion_points is None:
        motion = deformation_net.encode_motion(vertices, centers, weights=weights)
    else:
        motion = deformation_net.encode_motion(motion_points, centers)
    return shape, motion


def extract_surface(sdf_net, shape: torch.Tensor, *, resolution: int = 128, method: str = "hierarchical",
                    batch_points: int = 65536, precision: str = "fp32"):
    """The zero level set of the SDF of shape vector (Ds,): (vertices (N, 3) tensor on shape's device,
    faces (F, 3) int64 numpy, seconds). No surface inside the cube raises ValueError."""
    t0 = time.perf_counter()
    v, f = latent_mesh(sdf_net, shape, resolution=resolution, method=method, batch_points=batch_points,
                       precision=precision)
    seconds = time.perf_counter() - t0
    if len(f) == 0:
        raise ValueError("the decoded SDF has no zero level set inside the cube: no surface to extract")
    return torch.as_tensor(v, device=shape.device), np.asarray(f, dtype=np.int64), seconds


@torch.inference_mode()
def decode_latent(sdf_net, deformation_net, shape: torch.Tensor, motion: torch.Tensor, times: torch.Tensor, *,
                  resolution: int = 128, method: str = "hierarchical", batch_points: int = 65536,
                  precision: str = "fp32") -> Dict[str, object]:
    """shape (Ds,), motion (K, Dm), times (T,) in [0, 1] ->
    ``{"sequence": MeshSequence, "weights": (N, K), "extract_seconds": float}``.

    One mesh is extracted for frame 0; its vertices get skinning weights and part centres, and the transforms at
    every t skin it. An empty level set gives a ValueError.
    """
    v0, f, seconds = extract_surface(sdf_net, shape, resolution=resolution, method=method,
                                     batch_points=batch_points, precision=precision)
    verts, weights = deform_mesh(deformation_net, v0, motion, times.to(shape.device))
    return {"sequence": MeshSequence(verts.cpu().numpy(), f), "weights": weights.cpu().numpy(),
            "extract_seconds": seconds}
