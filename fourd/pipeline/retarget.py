"""Motion retargeting (paper Sec. 4, "motion transfer"): animate one shape with another sequence's motion.

The output animates the SOURCE's own mesh (its vertices, faces and coordinate frame are kept):

1. source mesh V0 (N, 3), F: frame 0 of a `MeshSequence`, a user's mesh file, or the mesh extracted from a shape
   latent s (Ds,);
2. user files are normalised into the cube the networks were trained in (`normalise_mesh`: bounding-box centre to
   0, largest side to ``box_size`` = the preprocessing's 0.9); sequences and latents are already in it;
3. motion m (K, Dm): a motion latent as given, or encoded from a target `MeshSequence` exactly like the training
   items (``motion_points`` vertices subsampled, the same in every frame; skinning weights and part centres of ITS
   frame 0; `Stage1.encode_motion` of the subsampled vertex tracks);
4. `Stage1.animate` of the SOURCE vertices: their own rig (skinning weights, part centres), the transforms at
   t = linspace(0, 1, T), LBS;
5. the result is mapped back with the inverse of step 2 (``x / scale + center``), so the user gets their mesh in
   their own coordinates.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional, Tuple, Union

import numpy as np
import torch

from fourd.data.formats import MeshSequence
from fourd.io.export import load_mesh

__all__ = ["retarget", "normalise_mesh", "denormalise", "encode_sequence_motion"]

Source = Union[MeshSequence, str, Path, torch.Tensor, np.ndarray]


def normalise_mesh(vertices: np.ndarray, *, box_size: float = 0.9) -> Tuple[np.ndarray, np.ndarray, float]:
    """vertices (N, 3) float -> (normalised (N, 3) float32, center (3,) float64, scale float) with
    ``normalised = (vertices - center) * scale``: bounding-box centre to 0, largest side to ``box_size``.
    Invert with :func:`denormalise`."""
    v = np.asarray(vertices, dtype=np.float64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise ValueError(f"vertices must have shape (N, 3) with N >= 1, got {v.shape}")
    if not (0 < box_size <= 1):
        raise ValueError(f"box_size must be in (0, 1], got {box_size}")
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise ValueError("vertices: the mesh has zero extent; cannot normalise it")
    center = (lo + hi) / 2
    scale = box_size / extent
    return ((v - center) * scale).astype(np.float32), center, scale


def denormalise(vertices: np.ndarray, center: np.ndarray, scale: float) -> np.ndarray:
    """The inverse of :func:`normalise_mesh`: vertices (..., 3) -> ``vertices / scale + center`` float32."""
    return (np.asarray(vertices, dtype=np.float64) / scale + np.asarray(center, dtype=np.float64)).astype(np.float32)


@torch.inference_mode()
def encode_sequence_motion(stage1, seq: MeshSequence, *, motion_points: int = 4096,
                           motion_frames: Optional[int] = None, seed: int = 0) -> torch.Tensor:
    """Motion latent m (K, Dm) of a vertex sequence (vertices (T, N, 3), in the training cube), as in training:
    ``motion_points`` vertices subsampled with a seeded generator (the same indices in every frame; with
    replacement only when N is smaller), frames resampled evenly to ``motion_frames`` (None: all T)."""
    if not isinstance(seq, MeshSequence):
        raise ValueError(f"seq must be a MeshSequence, got {type(seq).__name__}")
    if motion_points < 1:
        raise ValueError(f"motion_points must be >= 1, got {motion_points}")
    verts = seq.vertices
    if motion_frames is not None:
        if motion_frames < 1:
            raise ValueError(f"motion_frames must be >= 1 or None, got {motion_frames}")
        verts = verts[np.round(np.linspace(0, seq.num_frames - 1, motion_frames)).astype(np.int64)]
    rng = np.random.default_rng(seed)
    n = verts.shape[1]
    idx = rng.choice(n, size=motion_points, replace=n < motion_points)
    tracks = torch.as_tensor(np.ascontiguousarray(verts[:, idx]), device=stage1.device)[None]  # (1, T, V, 3)
    return stage1.encode_motion(tracks)[0]  # (K, Dm)


def _source_mesh(stage1, shape_source: Source, *, resolution: int, method: str):
    """-> (vertices (N, 3) float32, faces (F, 3) int64, is_user_file)."""
    if isinstance(shape_source, MeshSequence):
        return shape_source.vertices[0], shape_source.faces, False
    if isinstance(shape_source, (str, Path)):
        v, f = load_mesh(shape_source)
        return v, f, True
    if isinstance(shape_source, (torch.Tensor, np.ndarray)):
        if stage1.sdf is None:
            raise ValueError("shape_source is a shape latent, which needs a Stage1 with an SDF network")
        s = torch.as_tensor(shape_source, dtype=torch.float32, device=stage1.device)
        if s.ndim != 1 or s.shape[0] != stage1.sdf.latent_dim:
            raise ValueError(f"shape_source latent must have shape ({stage1.sdf.latent_dim},), got {tuple(s.shape)}")
        try:
            v, f, _ = stage1.extract(s, resolution=resolution, method=method)
        except ValueError as exc:
            raise ValueError(f"shape_source: {exc}") from None
        return v.cpu().numpy().astype(np.float32), f, False
    raise ValueError(f"shape_source must be a MeshSequence, a mesh file path or a shape latent (D,), "
                     f"got {type(shape_source).__name__}")


def _motion_latent(stage1, motion_source, *, motion_points: int, motion_frames: Optional[int], seed: int):
    if isinstance(motion_source, MeshSequence):
        return encode_sequence_motion(stage1, motion_source, motion_points=motion_points,
                                      motion_frames=motion_frames, seed=seed)
    if isinstance(motion_source, (torch.Tensor, np.ndarray)):
        m = torch.as_tensor(motion_source, dtype=torch.float32, device=stage1.device)
        want = (stage1.deformation.num_parts, stage1.deformation.latent_dim)
        if tuple(m.shape) != want:
            raise ValueError(f"motion_source latent must have shape {want} (K, Dm), got {tuple(m.shape)}")
        return m
    raise ValueError(f"motion_source must be a MeshSequence or a motion latent (K, Dm), "
                     f"got {type(motion_source).__name__}")


@torch.inference_mode()
def retarget(stage1, *, shape_source: Source, motion_source, num_frames: Optional[int] = None,
             resolution: int = 128, method: str = "hierarchical", normalize: Optional[bool] = None,
             box_size: float = 0.9, motion_points: int = 4096, motion_frames: Optional[int] = None,
             seed: int = 0) -> MeshSequence:
    """Animate ``shape_source``'s mesh with ``motion_source``'s motion (see the module docstring).

    Args:
        stage1: the frozen `fourd.stage1.Stage1` (its SDF is only used for a shape latent and may be None).
        shape_source: a `MeshSequence` (frame 0 is used), a mesh file (.obj/.ply/.off/...), or s (Ds,) float.
        motion_source: a `MeshSequence` (vertices (T', N', 3), in the training cube) or m (K, Dm) float.
        num_frames: T of the output; None: the motion sequence's T', or 16 for a motion latent.
        resolution, method: mesh extraction for a shape latent.
        normalize: map the source into the training cube and back; None: only for a mesh file.
        box_size: side of that cube's fitted box (the preprocessing ``box_size``).
        motion_points, motion_frames, seed: how a motion sequence is encoded (`encode_sequence_motion`).
    Returns:
        `MeshSequence` (T, N, 3) with the source's N vertices, faces and coordinate frame.
    """
    if num_frames is not None and num_frames < 1:
        raise ValueError(f"num_frames must be >= 1 or None, got {num_frames}")
    v, faces, is_file = _source_mesh(stage1, shape_source, resolution=resolution, method=method)
    normalize = is_file if normalize is None else bool(normalize)
    center, scale = np.zeros(3), 1.0
    if normalize:
        v, center, scale = normalise_mesh(v, box_size=box_size)
    motion = _motion_latent(stage1, motion_source, motion_points=motion_points,
                            motion_frames=motion_frames, seed=seed)
    if num_frames is None:
        num_frames = motion_source.num_frames if isinstance(motion_source, MeshSequence) else 16
    times = torch.linspace(0, 1, num_frames, device=motion.device)
    out = stage1.animate(np.asarray(v, np.float32), motion, times).cpu().numpy()  # (T, N, 3)
    if normalize:
        out = denormalise(out, center, scale)
    if not np.isfinite(out).all():
        raise ValueError("retarget: the skinned vertices contain NaN or inf")
    return MeshSequence(out, faces)
