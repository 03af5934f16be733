"""Ground-truth geometry of triangle meshes: signed distance, winding number, surface sampling.

Sign comes from the generalised winding number (libigl ``fast_winding_number``), distance from the exact
point-to-triangle distance (libigl ``point_mesh_squared_distance``). Unlike libigl's winding-number modes of
``signed_distance`` this keeps exact distances on open meshes (DeformingThings4D meshes often are).
Negative inside, positive outside. The sign is only meaningful inside a closed surface: `boundary_edges` counts the
edges of an open one.
"""

from __future__ import annotations

import numpy as np

__all__ = ["winding_number", "mesh_signed_distance", "sample_surface", "interpolate_surface", "boundary_edges"]


def _mesh_arrays(vertices, faces):
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"vertices must be (N, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise ValueError(f"faces must be (F, 3) with F > 0, got {f.shape}")
    return v, f


def _points(points):
    p = np.ascontiguousarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (P, 3), got {p.shape}")
    return p


def winding_number(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Generalised winding number of ``points`` (P, 3) w.r.t. the mesh (vertices (N, 3), faces (F, 3)).

    Returns (P,) float64: about 1 inside a closed mesh, 0 outside, fractional near holes.
    """
    import igl

    v, f = _mesh_arrays(vertices, faces)
    return igl.fast_winding_number(v, f, _points(points))


def mesh_signed_distance(
    vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, *, chunk: int = 262_144
) -> np.ndarray:
    """Signed distance (P,) float32 of ``points`` (P, 3) to the mesh; negative where winding number > 0.5."""
    import igl

    v, f = _mesh_arrays(vertices, faces)
    p = _points(points)
    out = np.empty(len(p), dtype=np.float32)
    for s in range(0, len(p), chunk):
        q = p[s : s + chunk]
        sq, _, _ = igl.point_mesh_squared_distance(q, v, f)
        w = igl.fast_winding_number(v, f, q)
        out[s : s + chunk] = np.where(w > 0.5, -1.0, 1.0) * np.sqrt(sq)
    return out


def sample_surface(
    vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform points on the surface: ``(face_index (P,) int64, barycentric (P, 3) float32)``.

    Use :func:`interpolate_surface` to place them on any frame of a sequence with the same faces, so the
    same surface points follow the motion.
    """
    v, f = _mesh_arrays(vertices, faces)
    if count < 0:
        raise ValueError(f"count must be >= 0, got {count}")
    tri = v[f]  # (F, 3, 3)
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=-1)
    total = area.sum()
    if not np.isfinite(total) or total <= 0:
        raise ValueError("mesh has zero surface area")
    face_index = rng.choice(len(f), size=count, p=area / total)
    r1, r2 = rng.random(count), rng.random(count)
    s1 = np.sqrt(r1)
    bary = np.stack([1 - s1, s1 * (1 - r2), s1 * r2], axis=-1).astype(np.float32)
    return face_index.astype(np.int64), bary


def interpolate_surface(
    vertices: np.ndarray, faces: np.ndarray, face_index: np.ndarray, barycentric: np.ndarray
) -> np.ndarray:
    """Points (..., P, 3) at ``barycentric`` (P, 3) in faces ``face_index`` (P,) of vertices (..., N, 3)."""
    corners = vertices[..., faces[face_index], :]  # (..., P, 3, 3)
    return np.einsum("...pij,pi->...pj", corners, barycentric.astype(vertices.dtype))


def boundary_edges(faces: np.ndarray) -> int:
    """Edges used by exactly one triangle of ``faces`` (F, 3) int: 0 for a watertight surface, the length of its
    holes' rims and open borders (in edges) otherwise. Edges are undirected; an edge of a degenerate triangle between a
    vertex and itself is not counted."""
    f = np.asarray(faces)
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise ValueError(f"faces must be (F, 3) integers, got {f.shape} {f.dtype}")
    if not len(f):
        return 0
    if f.min() < 0:
        raise ValueError(f"faces must be >= 0, got min {int(f.min())}")
    f = f.astype(np.int64)
    edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    key = edges[:, 0] * (int(f.max()) + 1) + edges[:, 1]
    _, counts = np.unique(key, return_counts=True)
    return int((counts == 1).sum())
