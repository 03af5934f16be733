"""Rigs: a skeleton carrying implicit primitives, their marching-cubes surface, skinning weights, and the
rigged rest-pose :class:`Creature` built from them."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np

from fourd.data.synthetic.config import SyntheticConfig

# ------------------------------------------------------------------------------------------- rig and surface
def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


class _Rig:
    """Skeleton plus the implicit primitives that each joint carries."""

    def __init__(self):
        self.names: List[str] = []
        self.pos: List[np.ndarray] = []
        self.parents: List[int] = []
        self.caps: List[tuple] = []  # (a, b, ra, rb, joint)
        self.ells: List[tuple] = []  # (centre, frame (3,3) rows = axes, radii (3,), joint)

    def joint(self, name: str, pos, parent: Optional[str]) -> str:
        if name in self.names:
            raise ValueError(f"duplicate joint {name}")
        self.names.append(name)
        self.pos.append(np.asarray(pos, dtype=np.float64))
        self.parents.append(-1 if parent is None else self.names.index(parent))
        return name

    def p(self, name: str) -> np.ndarray:
        return self.pos[self.names.index(name)]

    def capsule(self, joint: str, a, b, ra: float, rb: Optional[float] = None):
        self.caps.append((np.asarray(a, float), np.asarray(b, float), float(ra), float(ra if rb is None else rb),
                          self.names.index(joint)))

    def ellipsoid(self, joint: str, centre, radii, axis=(0, 0, 1), up=(0, 1, 0)):
        """Ellipsoid with radii (along ``axis``, along ``up`` made orthogonal, along axis x up)."""
        e1 = _unit(axis)
        e2 = np.asarray(up, float) - np.dot(up, e1) * e1
        e2 = _unit(e2)
        e3 = np.cross(e1, e2)
        self.ells.append((np.asarray(centre, float), np.stack([e1, e2, e3]), np.asarray(radii, float),
                          self.names.index(joint)))


def _primitive_distances(rig: _Rig, points: np.ndarray, min_radius: float) -> Tuple[np.ndarray, np.ndarray]:
    """Approximate signed distances (M, P) of points (P, 3) to every primitive and their joints (M,)."""
    out, owner = [], []
    if rig.caps:
        a = np.stack([c[0] for c in rig.caps])[:, None]  # (Mc, 1, 3)
        b = np.stack([c[1] for c in rig.caps])[:, None]
        ra = np.maximum([c[2] for c in rig.caps], min_radius)[:, None]
        rb = np.maximum([c[3] for c in rig.caps], min_radius)[:, None]
        ab = b - a
        pa = points[None] - a  # (Mc, P, 3)
        s = np.clip(np.sum(pa * ab, -1) / np.maximum(np.sum(ab * ab, -1), 1e-12), 0.0, 1.0)  # (Mc, P)
        d = np.linalg.norm(pa - s[..., None] * ab, axis=-1) - (ra + s * (rb - ra))
        out.append(d)
        owner += [c[4] for c in rig.caps]
    if rig.ells:
        c = np.stack([e[0] for e in rig.ells])
        F = np.stack([e[1] for e in rig.ells])
        r = np.maximum(np.stack([e[2] for e in rig.ells]), min_radius)[:, None]  # (Me, 1, 3)
        q = np.einsum("mab,mpb->mpa", F, points[None] - c[:, None])  # (Me, P, 3) local coordinates
        k0 = np.linalg.norm(q / r, axis=-1)
        k1 = np.linalg.norm(q / (r * r), axis=-1)
        out.append(k0 * (k0 - 1.0) / np.maximum(k1, 1e-12))
        owner += [e[3] for e in rig.ells]
    return np.concatenate(out, axis=0), np.asarray(owner)


def _smooth_union(d: np.ndarray, k: float) -> np.ndarray:
    """Log-sum-exp smooth minimum over axis 0 of (M, P) distances with blend radius ``k``."""
    m = d.min(axis=0)
    return m - k * np.log(np.exp(-(d - m) / k).sum(axis=0))


def _bounds(rig: _Rig, min_radius: float) -> Tuple[np.ndarray, np.ndarray]:
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for a, b, ra, rb, _ in rig.caps:
        r = max(ra, rb, min_radius)
        lo, hi = np.minimum(lo, np.minimum(a, b) - r), np.maximum(hi, np.maximum(a, b) + r)
    for c, _, rad, _ in rig.ells:
        r = max(rad.max(), min_radius)
        lo, hi = np.minimum(lo, c - r), np.maximum(hi, c + r)
    return lo, hi


def _extract(rig: _Rig, h: float, blend: float, min_radius_voxels: float, smoothing: int, chunk: int = 32768):
    """Marching cubes of the smooth union at voxel size ``h``; largest component, outward faces."""
    import trimesh
    from skimage.measure import marching_cubes

    min_r = min_radius_voxels * h
    lo, hi = _bounds(rig, min_r)
    pad = 3 * blend + 2 * h
    lo, hi = lo - pad, hi + pad
    shape = np.ceil((hi - lo) / h).astype(int) + 1
    axes = [lo[i] + h * np.arange(shape[i]) for i in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    sdf = np.empty(len(grid), dtype=np.float32)
    for s in range(0, len(grid), chunk):
        d, _ = _primitive_distances(rig, grid[s : s + chunk], min_r)
        sdf[s : s + chunk] = _smooth_union(d, blend)
    verts, faces, _, _ = marching_cubes(sdf.reshape(shape), level=0.0, spacing=(h, h, h))
    mesh = trimesh.Trimesh(verts + lo, faces, process=True)
    parts = mesh.split(only_watertight=False)
    if len(parts) > 1:
        mesh = max(parts, key=lambda m: (len(m.faces), m.area))
    if smoothing > 0:
        trimesh.smoothing.filter_taubin(mesh, iterations=smoothing)
    if mesh.volume < 0:
        mesh.invert()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int64)


def _mesh_rig(rig: _Rig, scale: float, target: int, lo_count: int, hi_count: int, cfg: SyntheticConfig):
    """Extract a surface with a vertex count in [lo_count, hi_count] (aiming at ``target``)."""
    blend = cfg.blend * scale
    lo, hi = _bounds(rig, 0.0)
    h = float(np.max(hi - lo)) / 40.0  # coarse first pass: calibrates vertices per unit area
    best = None
    for _ in range(max(1, cfg.max_mesh_passes)):
        v, f = _extract(rig, h, blend, cfg.min_radius_voxels, cfg.smoothing_iterations)
        n = len(v)
        if best is None or abs(math.log(n / target)) < abs(math.log(len(best[0]) / target)):
            best = (v, f)
        if lo_count <= n <= hi_count:
            return v, f
        h *= math.sqrt(n / target)
    return best


def _skin_weights(rig: _Rig, vertices: np.ndarray, falloff: float, min_weight: float, min_radius: float):
    """(N, J) float32 weights: softmax over joints of -distance to the joint's nearest primitive / falloff."""
    J = len(rig.names)
    d, owner = _primitive_distances(rig, vertices, min_radius)
    dj = np.full((J, len(vertices)), np.inf)
    for j in range(J):
        if np.any(owner == j):
            dj[j] = d[owner == j].min(axis=0)
    dmin = dj.min(axis=0)
    w = np.exp(-(dj - dmin) / falloff).T  # (N, J)
    w /= w.sum(axis=1, keepdims=True)
    w[w < min_weight] = 0.0
    w = w.astype(np.float32)
    return w / w.sum(axis=1, keepdims=True)


@dataclass
class Creature:
    """A rigged, watertight character in its rest pose (standing on y = 0, facing +z).

    vertices: (N, 3) float32, faces: (F, 3) int64, joints: (J, 3) float32, parents: (J,) int64,
    weights: (N, J) float32 rows summing to 1.
    """

    name: str
    plan: str
    scale: float
    joint_names: List[str]
    joints: np.ndarray
    parents: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray
    weights: np.ndarray

    def index(self, joint_name: str) -> int:
        return self.joint_names.index(joint_name)


def _finish(rig: _Rig, name: str, plan: str, scale: float, target: int, lo: int, hi: int,
            cfg: SyntheticConfig) -> Creature:
    v, f = _mesh_rig(rig, scale, target, lo, hi, cfg)
    # weights use the thinnest radius the final surface resolves, estimated from its mean edge length
    edge = float(np.mean(np.linalg.norm(v[f[:, 0]] - v[f[:, 1]], axis=-1)))
    w = _skin_weights(rig, v, cfg.skin_falloff * scale, cfg.min_weight, cfg.min_radius_voxels * edge)
    shift = np.array([0.0, -v[:, 1].min(), 0.0])
    return Creature(
        name=name, plan=plan, scale=scale, joint_names=list(rig.names),
        joints=(np.stack(rig.pos) + shift).astype(np.float32), parents=np.asarray(rig.parents, dtype=np.int64),
        vertices=(v + shift).astype(np.float32), faces=f, weights=w,
    )
