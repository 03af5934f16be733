"""Procedural 4D dataset: rigged, animated creatures and humanoids, written in the real dataset formats.

The embedded default dataset of fourd. Every animal identity is a body plan (quadruped, biped, bird, snake,
fish) with random proportions; its watertight surface is the zero level set of a smooth union of tapered
capsules and ellipsoids, extracted once with marching cubes (largest component kept, light Taubin
smoothing). A skeleton (a tree of joints, parents before children) carries the shape: every primitive
belongs to one joint, and the skinning weights come from a softmax over the distances of a vertex to the
primitives of each joint. Motions are joint rotations per frame plus a root path, posed by forward
kinematics and skinned with linear blend skinning, so every frame shares one face list.

Layout written by :func:`generate_dataset` (the DeformingThings4D and D-FAUST layouts)::

    <root>/animals/<identity>_<motion>/<identity>_<motion>.anime      (fourd.data.formats.write_anime)
    <root>/animals/<identity>_<motion>/<identity>_<motion>.rig.npz    ground-truth rig, see below
    <root>/humans/registrations.hdf5                                   (fourd.data.formats.write_dfaust)
    <root>/synthetic.json                                              config + list of sequences

The ``.rig.npz`` sidecar holds ``rest_vertices`` (N, 3) float32 (the unposed mesh, same faces), ``joints`` (J, 3)
float32 rest positions, ``joint_names`` (J,) unicode, ``parents`` (J,) int64 (-1 for the
root), ``weights`` (N, J) float32 (rows sum to 1), ``joint_rotations`` (T, J, 4) float32 local rotations as
quaternions (w, x, y, z) relative to the parent (the root's includes the heading), ``root_translation`` (T, 3)
float32 (root position minus its rest position), and ``part_transforms`` (T, J, 7) float32 global
``[tx, ty, tz, qw, qx, qy, qz]`` with frame ``t`` vertex ``v_t = sum_j w_j (R(q_tj)(rest - joints_j) + t_tj)``:
the paper's Eq. 3 with part centres ``c_j = joints_j``.

Conventions: +y up, creatures face +z at frame 0 and stand on y = 0 (the lowest vertex of the rest pose).
Units are metres; creatures are roughly 0.5 - 2.5 m long. Everything is a pure function of the config's seed:
one ``numpy.random.Generator`` per (identity) and per (identity, motion), so a subset of a bigger dataset is
byte-identical to the smaller one.

Command line::

    python -m fourd.data.synthetic --out data/synthetic --preset quickstart [--seed 0] [--no-humans]
        [--no-animals] [--set key=value ...]
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

__all__ = [
    "BODY_PLANS",
    "PLAN_MOTIONS",
    "HUMAN_SUBJECTS",
    "HUMAN_MOTIONS",
    "SyntheticConfig",
    "Creature",
    "Animation",
    "build_creature",
    "build_human_template",
    "human_subject",
    "animate",
    "animate_human",
    "forward_kinematics",
    "skin_vertices",
    "generate_dataset",
    "main",
]

log = logging.getLogger(__name__)

BODY_PLANS: Tuple[str, ...] = ("quadruped", "biped", "bird", "snake", "fish")
#: motion families per body plan; identities cycle through a seeded permutation of these
PLAN_MOTIONS: Dict[str, Tuple[str, ...]] = {
    "quadruped": ("walk", "trot", "gallop", "jump", "idle", "turn"),
    "biped": ("walk", "run", "jump", "wave", "idle"),
    "bird": ("flap", "glide", "hop", "peck"),
    "snake": ("slither", "coil", "rear"),
    "fish": ("swim", "turn", "dart"),
}
#: the ten D-FAUST subject ids (quickstart uses the first few)
HUMAN_SUBJECTS: Tuple[str, ...] = (
    "50002", "50004", "50007", "50009", "50020", "50021", "50022", "50025", "50026", "50027",
)
HUMAN_MOTIONS: Tuple[str, ...] = (
    "jumping_jacks", "punching", "running_on_spot", "squats", "hips", "knees",
    "chicken_wings", "shake_arms", "one_leg_jump", "walking", "light_hopping_stiff",
)


# ------------------------------------------------------------------------------------------------------ config
@dataclass
class SyntheticConfig:
    """Every size and choice of the generator. Build with :meth:`preset` or directly."""

    seed: int = 0
    #: write the animals (DeformingThings4D layout)
    animals: bool = True
    #: write the humanoids (one D-FAUST registrations hdf5)
    humans: bool = True
    #: body plans to build, dealt round-robin to the identities
    body_plans: List[str] = field(default_factory=lambda: list(BODY_PLANS))
    #: animal identities in total (identity i gets body_plans[i % len(body_plans)])
    num_identities: int = 24
    #: sequences per identity (motion families are cycled; repeats get a variant number: walk, walk2, ...)
    motions_per_identity: int = 8
    #: frames per animal sequence, drawn uniformly in [min_frames, max_frames]
    min_frames: int = 20
    max_frames: int = 40
    #: vertices per animal mesh: a target is drawn per identity and the grid refined until inside the range
    min_vertices: int = 1500
    max_vertices: int = 2500
    #: humanoid subjects (the first of HUMAN_SUBJECTS) and their motions (every subject does each)
    num_subjects: int = 6
    human_motions: List[str] = field(default_factory=lambda: list(HUMAN_MOTIONS[:5]))
    #: vertex count of the one humanoid template (met within human_vertex_tolerance)
    human_vertices: int = 2000
    human_vertex_tolerance: float = 0.1
    human_min_frames: int = 32
    human_max_frames: int = 60
    #: frames per second of the animation clock (sets speeds; not stored in the files)
    fps: float = 30.0
    #: overall creature size factor range
    min_scale: float = 0.8
    max_scale: float = 1.3
    #: per-sequence speed / amplitude factors are drawn in [1 - jitter, 1 + jitter]
    speed_jitter: float = 0.25
    amplitude_jitter: float = 0.25
    #: smooth-union radius of the implicit surface, as a fraction of the creature's scale
    blend: float = 0.035
    #: softmax temperature of the skinning weights, as a fraction of the creature's scale
    skin_falloff: float = 0.03
    #: weights below this are dropped before normalising
    min_weight: float = 1e-3
    #: no primitive is thinner than this many voxels (keeps thin parts connected at low resolution)
    min_radius_voxels: float = 0.9
    #: Taubin smoothing iterations on the extracted surface
    smoothing_iterations: int = 6
    #: grid refinement passes at most when matching the vertex range
    max_mesh_passes: int = 5
    #: also write <root>/synthetic.json (config and sequence list)
    write_manifest: bool = True

    def __post_init__(self):
        # Hydra hands over ListConfig / tuples: keep plain lists so the config stays JSON-serialisable
        self.body_plans = [str(p) for p in self.body_plans]
        self.human_motions = [str(m) for m in self.human_motions]
        unknown = [p for p in self.body_plans if p not in PLAN_MOTIONS]
        if unknown:
            raise ValueError(f"body_plans: unknown {unknown}; choose from {list(PLAN_MOTIONS)}")
        bad = [m for m in self.human_motions if m not in _HUMAN_MOTION_FNS]
        if bad:
            raise ValueError(f"human_motions: unknown {bad}; choose from {list(HUMAN_MOTIONS)}")
        if not 1 <= self.min_frames <= self.max_frames:
            raise ValueError(f"need 1 <= min_frames <= max_frames, got {self.min_frames}, {self.max_frames}")
        if not 1 <= self.human_min_frames <= self.human_max_frames:
            raise ValueError(
                f"need 1 <= human_min_frames <= human_max_frames, got {self.human_min_frames}, {self.human_max_frames}"
            )
        if not 100 <= self.min_vertices <= self.max_vertices:
            raise ValueError(f"need 100 <= min_vertices <= max_vertices, got {self.min_vertices}, {self.max_vertices}")
        if self.num_subjects > len(HUMAN_SUBJECTS):
            raise ValueError(f"num_subjects must be <= {len(HUMAN_SUBJECTS)}, got {self.num_subjects}")
        if self.num_identities < 0 or self.motions_per_identity < 0 or self.num_subjects < 0:
            raise ValueError("num_identities, motions_per_identity and num_subjects must be >= 0")

    @classmethod
    def preset(cls, name: str, **overrides) -> "SyntheticConfig":
        """A named preset ("tiny", "quickstart", "dt4d") with field ``overrides``."""
        presets = {
            "tiny": dict(
                num_identities=5, motions_per_identity=2, min_frames=8, max_frames=12,
                min_vertices=500, max_vertices=1000, num_subjects=2,
                human_motions=["jumping_jacks", "squats"], human_vertices=800,
                human_min_frames=17, human_max_frames=20,
            ),
            "quickstart": dict(),
            "dt4d": dict(
                num_identities=60, motions_per_identity=30, min_frames=20, max_frames=80,
                min_vertices=5000, max_vertices=10000, num_subjects=10,
                human_motions=list(HUMAN_MOTIONS[:8]), human_vertices=6890,
                human_min_frames=40, human_max_frames=100,
            ),
        }
        if name not in presets:
            raise ValueError(f"unknown preset {name!r}; choose from {sorted(presets)}")
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - fields)
        if unknown:
            raise ValueError(f"unknown SyntheticConfig field(s) {unknown}")
        return cls(**{**presets[name], **overrides})


# ------------------------------------------------------------------------------------------------ quaternions
def _quat_axis(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation by ``angle`` (...) radians about coordinate axis 0/1/2 as (..., 4) quaternions (w, x, y, z)."""
    angle = np.asarray(angle, dtype=np.float64)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    ).reshape(q.shape[:-1] + (3, 3))


def _matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices to (..., 4) unit quaternions with w >= 0."""
    m = np.asarray(m, dtype=np.float64)
    t = np.stack(
        [
            1 + m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2],
            1 + m[..., 0, 0] - m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] + m[..., 1, 1] - m[..., 2, 2],
            1 - m[..., 0, 0] - m[..., 1, 1] + m[..., 2, 2],
        ],
        axis=-1,
    )
    best = np.argmax(t, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(t, best[..., None], -1)[..., 0], 1e-12)) * 2  # 4 |q_best|
    cands = np.stack(
        [
            np.stack([s / 4, (m[..., 2, 1] - m[..., 1, 2]) / s, (m[..., 0, 2] - m[..., 2, 0]) / s, (m[..., 1, 0] - m[..., 0, 1]) / s], -1),
            np.stack([(m[..., 2, 1] - m[..., 1, 2]) / s, s / 4, (m[..., 0, 1] + m[..., 1, 0]) / s, (m[..., 0, 2] + m[..., 2, 0]) / s], -1),
            np.stack([(m[..., 0, 2] - m[..., 2, 0]) / s, (m[..., 0, 1] + m[..., 1, 0]) / s, s / 4, (m[..., 1, 2] + m[..., 2, 1]) / s], -1),
            np.stack([(m[..., 1, 0] - m[..., 0, 1]) / s, (m[..., 0, 2] + m[..., 2, 0]) / s, (m[..., 1, 2] + m[..., 2, 1]) / s, s / 4], -1),
        ],
        axis=-2,
    )
    q = np.take_along_axis(cands, best[..., None, None], -2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def _euler_quat(pitch: np.ndarray, yaw: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """Local joint rotation yaw(y) * pitch(x) * roll(z): roll is applied first."""
    return _quat_mul(_quat_mul(_quat_axis(1, yaw), _quat_axis(0, pitch)), _quat_axis(2, roll))


# ---------------------------------------------------------------------------------------------- kinematics
def forward_kinematics(
    joints: np.ndarray, parents: np.ndarray, rotations: np.ndarray, root_translation: np.ndarray
) -> Tuple[np.ndarray, np.ndarray]:
    """Global joint rotations and positions per frame.

    joints: (J, 3) float rest positions; parents: (J,) int, parents[j] < j, -1 for the root (index 0);
    rotations: (T, J, 4) float local quaternions (w, x, y, z), normalised here; root_translation: (T, 3) float.
    Returns ``(R (T, J, 3, 3) float64, p (T, J, 3) float64)`` so joint ``j`` moves a point ``x`` of its part to
    ``R_j (x - joints_j) + p_j``.
    """
    joints = np.asarray(joints, dtype=np.float64)
    parents = np.asarray(parents)
    if joints.ndim != 2 or joints.shape[1] != 3:
        raise ValueError(f"joints must be (J, 3), got {joints.shape}")
    J = len(joints)
    if parents.shape != (J,) or parents[0] != -1 or any(not (-1 <= parents[j] < j) for j in range(1, J)):
        raise ValueError(f"parents must be (J,)=({J},) with parents[0] == -1 and parents[j] < j, got {parents}")
    rotations = np.asarray(rotations, dtype=np.float64)
    if rotations.ndim != 3 or rotations.shape[1:] != (J, 4):
        raise ValueError(f"rotations must be (T, {J}, 4), got {rotations.shape}")
    root_translation = np.asarray(root_translation, dtype=np.float64)
    if root_translation.shape != (rotations.shape[0], 3):
        raise ValueError(f"root_translation must be (T, 3)=({rotations.shape[0]}, 3), got {root_translation.shape}")
    local = _quat_to_matrix(rotations)  # (T, J, 3, 3)
    R = np.empty_like(local)
    p = np.empty(rotations.shape[:2] + (3,))
    R[:, 0] = local[:, 0]
    p[:, 0] = joints[0] + root_translation
    for j in range(1, J):
        k = parents[j]
        R[:, j] = R[:, k] @ local[:, j]
        p[:, j] = p[:, k] + np.einsum("tab,b->ta", R[:, k], joints[j] - joints[k])
    return R, p


def skin_vertices(
    vertices: np.ndarray, weights: np.ndarray, joints: np.ndarray, R: np.ndarray, p: np.ndarray
) -> np.ndarray:
    """Linear blend skinning: (T, N, 3) float32 from rest ``vertices`` (N, 3), ``weights`` (N, J),
    ``joints`` (J, 3), global ``R`` (T, J, 3, 3) and ``p`` (T, J, 3) of :func:`forward_kinematics`."""
    vertices = np.asarray(vertices, dtype=np.float64)
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise ValueError(f"vertices must be (N, 3), got {vertices.shape}")
    J = len(joints)
    if weights.shape != (len(vertices), J):
        raise ValueError(f"weights must be (N, J)=({len(vertices)}, {J}), got {weights.shape}")
    if R.ndim != 4 or R.shape[1:] != (J, 3, 3) or p.shape != R.shape[:2] + (3,):
        raise ValueError(f"R must be (T, {J}, 3, 3) and p (T, {J}, 3), got {R.shape}, {p.shape}")
    offset = p - np.einsum("tjab,jb->tja", R, np.asarray(joints, dtype=np.float64))  # (T, J, 3)
    A = np.concatenate([R, offset[..., None]], axis=-1)  # (T, J, 3, 4)
    blended = np.einsum("nj,tjab->tnab", np.asarray(weights, dtype=np.float64), A)  # (T, N, 3, 4)
    out = np.einsum("tnab,nb->tna", blended[..., :3], vertices) + blended[..., 3]
    return out.astype(np.float32)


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


# --------------------------------------------------------------------------------------------- body plans
def _head(rig: _Rig, u, parent: str, base, direction, neck_len, neck_r, head_r, snout_len, ears: bool):
    """Neck, head, snout (and maybe ears or horns) from ``base`` along ``direction``."""
    rig.joint("neck", base, parent)
    head = base + neck_len * _unit(direction)
    rig.joint("head", head, "neck")
    tip = head + (head_r * 0.4 + snout_len) * _unit((0, -0.35, 1))
    rig.joint("head_end", tip, "head")
    rig.capsule("neck", base, head, neck_r, neck_r * 0.85)
    rig.ellipsoid("head", head, (head_r * 1.05, head_r * 0.9, head_r * 0.85))
    rig.capsule("head", head, tip, head_r * 0.62, head_r * u(0.3, 0.5))
    for sx in (1, -1):  # eyes
        rig.ellipsoid("head", head + np.array([sx * head_r * 0.55, head_r * 0.35, head_r * 0.45]),
                      (head_r * 0.22,) * 3)
    if ears:
        ear_len = head_r * u(0.4, 1.4)
        horn = u(0, 1) < 0.25
        for sx in (1, -1):
            a = head + np.array([sx * head_r * 0.5, head_r * 0.6, -head_r * 0.25])
            d = _unit((sx * u(0.2, 0.8), 1.0, -0.3 if not horn else 0.5))
            rig.capsule("head", a, a + ear_len * d, head_r * (0.28 if not horn else 0.2), head_r * 0.1)


def _tail(rig: _Rig, parent: str, start, direction, length, r0, r1, n: int, curl: float):
    rig.joint("tail0", start, parent)
    pts = [np.asarray(start, float)]
    d = _unit(direction)
    for i in range(n):
        c, s = math.cos(curl), math.sin(curl)
        d = _unit((d[0], d[1] * c - d[2] * s, d[1] * s + d[2] * c))  # bend about x by curl per segment
        pts.append(pts[-1] + d * length / n)
        rig.joint(f"tail{i + 1}" if i + 1 < n else "tail_end", pts[-1], f"tail{i}")
    for i in range(n):
        ra, rb = r0 + (r1 - r0) * i / n, r0 + (r1 - r0) * (i + 1) / n
        rig.capsule(f"tail{i}", pts[i], pts[i + 1], ra, rb)
    rig.capsule(parent, rig.p(parent), start, r0 * 1.3, r0)


def _leg(rig: _Rig, prefix: str, parent: str, hip, knee, ankle, toe, r: float, paw: float):
    rig.joint(f"{prefix}hip", hip, parent)
    rig.joint(f"{prefix}knee", knee, f"{prefix}hip")
    rig.joint(f"{prefix}ankle", ankle, f"{prefix}knee")
    rig.joint(f"{prefix}toe", toe, f"{prefix}ankle")
    rig.capsule(f"{prefix}hip", hip, knee, r * 1.35, r)
    rig.capsule(f"{prefix}knee", knee, ankle, r, r * 0.8)
    rig.capsule(f"{prefix}ankle", ankle, toe, r * 0.8, r * 0.85)
    rig.ellipsoid(f"{prefix}ankle", toe, (r * 1.3 * paw, r * 0.6, r * 1.0 * paw))


def _plan_quadruped(rig: _Rig, u, s: float):
    body_len, body_r = s * u(0.55, 1.0), s * u(0.11, 0.18)
    leg_h, leg_r = s * u(0.3, 0.62), body_r * u(0.28, 0.42)
    H = leg_h + body_r * 0.5
    chest_f = u(0.95, 1.25)
    rig.joint("root", (0, H, -body_len / 2), None)
    rig.joint("spine", (0, H + body_r * u(-0.1, 0.1), 0), "root")
    rig.joint("chest", (0, H + body_r * u(0.0, 0.3), body_len / 2), "spine")
    root, spine, chest = rig.p("root"), rig.p("spine"), rig.p("chest")
    rig.capsule("root", root, spine, body_r * u(0.85, 1.0), body_r)
    rig.capsule("spine", spine, chest, body_r, body_r * chest_f)
    rig.ellipsoid("root", root - (0, 0, body_r * 0.15), (body_r * 1.1, body_r, body_r))
    rig.ellipsoid("chest", chest, (body_r * chest_f, body_r * chest_f * 1.05, body_r * chest_f))
    neck_base = chest + np.array([0, body_r * 0.5, body_r * 0.45])
    ang = math.radians(u(25, 65))
    _head(rig, u, "chest", neck_base, (0, math.sin(ang), math.cos(ang)), s * u(0.12, 0.4), body_r * u(0.45, 0.7),
          body_r * u(0.6, 0.95), body_r * u(0.3, 1.4), ears=True)
    rig.capsule("chest", chest, neck_base, body_r * 0.8 * chest_f, body_r * 0.55)
    droop = math.radians(u(-25, 35))
    _tail(rig, "root", root + np.array([0, body_r * 0.3, -body_r * 0.8]), (0, math.sin(droop), -math.cos(droop)),
          s * u(0.1, 0.7), body_r * u(0.15, 0.35), body_r * u(0.06, 0.15), 3, math.radians(u(-15, 15)))
    for pre, parent, z, kz, az in (("f", "chest", body_len / 2 - body_r * 0.2, -0.03, 0.02),
                                   ("h", "root", -body_len / 2 + body_r * 0.2, 0.1, -0.14)):
        for side, sx in (("_l", 1), ("_r", -1)):
            hip = np.array([sx * body_r * 0.6, leg_h, z])
            knee = hip + leg_h * np.array([0, -0.45, kz])
            ankle = knee + leg_h * np.array([0, -0.43, az])
            toe = np.array([hip[0], leg_r * 0.55, ankle[2] + leg_r * 1.2])
            _leg(rig, pre + side[1:] + "_", parent, hip, knee, ankle, toe, leg_r * (1.1 if pre == "h" else 1.0),
                 u(0.9, 1.3))


def _plan_biped(rig: _Rig, u, s: float):
    body_r, leg_h = s * u(0.11, 0.18), s * u(0.35, 0.7)
    torso_len, tilt = s * u(0.25, 0.5), math.radians(u(15, 70))
    rig.joint("root", (0, leg_h + body_r * 0.3, 0), None)
    root = rig.p("root")
    d = np.array([0, math.sin(tilt), math.cos(tilt)])
    rig.joint("spine", root + d * torso_len * 0.5, "root")
    rig.joint("chest", root + d * torso_len, "spine")
    spine, chest = rig.p("spine"), rig.p("chest")
    rig.ellipsoid("root", root, (body_r * 1.15, body_r * 1.05, body_r * 1.1), axis=d)
    rig.capsule("root", root, spine, body_r * 1.05, body_r)
    rig.capsule("spine", spine, chest, body_r, body_r * u(0.75, 1.05))
    neck_base = chest + d * body_r * 0.5
    ang = math.radians(u(10, 60))
    _head(rig, u, "chest", neck_base, (0, math.sin(ang), math.cos(ang)), s * u(0.08, 0.35), body_r * u(0.45, 0.7),
          body_r * u(0.6, 1.0), body_r * u(0.2, 1.6), ears=u(0, 1) < 0.6)
    droop = math.radians(u(-30, 10))
    _tail(rig, "root", root + np.array([0, 0, -body_r * 0.8]), (0, math.sin(droop), -math.cos(droop)),
          s * u(0.15, 0.9), body_r * u(0.35, 0.6), body_r * u(0.06, 0.15), 4, math.radians(u(-8, 12)))
    leg_r = body_r * u(0.3, 0.45)
    arm_len, arm_r = s * u(0.12, 0.4), body_r * u(0.15, 0.3)
    for side, sx in (("l", 1), ("r", -1)):
        hip = np.array([sx * body_r * 0.65, leg_h, 0])
        knee = hip + leg_h * np.array([0, -0.45, 0.14])
        ankle = knee + leg_h * np.array([0, -0.45, -0.18])
        toe = np.array([hip[0], leg_r * 0.5, ankle[2] + leg_r * 2.4])
        _leg(rig, f"{side}_", "root", hip, knee, ankle, toe, leg_r * 1.2, u(1.0, 1.5))
        sh = chest + np.array([sx * body_r * 0.75, -body_r * 0.35, body_r * 0.1])
        el = sh + arm_len * 0.5 * _unit((sx * 0.25, -0.8, 0.45))
        ha = el + arm_len * 0.5 * _unit((0, -0.2, 1.0))
        rig.joint(f"shoulder_{side}", sh, "chest")
        rig.joint(f"elbow_{side}", el, f"shoulder_{side}")
        rig.joint(f"hand_{side}", ha, f"elbow_{side}")
        rig.capsule(f"shoulder_{side}", sh, el, arm_r * 1.2, arm_r)
        rig.capsule(f"elbow_{side}", el, ha, arm_r, arm_r * 0.8)
        rig.ellipsoid(f"elbow_{side}", ha, (arm_r * 1.2, arm_r * 0.8, arm_r * 1.1))


def _plan_bird(rig: _Rig, u, s: float):
    bl = s * u(0.22, 0.4)  # body half-length
    bw, bh = bl * u(0.45, 0.65), bl * u(0.5, 0.7)
    leg_h = s * u(0.1, 0.3)
    rig.joint("root", (0, leg_h + bh * 0.7, 0), None)
    root = rig.p("root")
    tilt = math.radians(u(0, 25))
    rig.ellipsoid("root", root, (bl, bh, bw), axis=(0, math.sin(tilt), math.cos(tilt)))
    neck_base = root + np.array([0, bh * 0.55, bl * 0.65])
    ang = math.radians(u(55, 85))
    rig.joint("neck", neck_base, "root")
    head_r = bh * u(0.4, 0.6)
    head = neck_base + s * u(0.06, 0.25) * np.array([0, math.sin(ang), math.cos(ang)])
    rig.joint("head", head, "neck")
    beak_tip = head + head_r * u(1.2, 2.8) * _unit((0, u(-0.5, 0.0), 1))
    rig.joint("head_end", beak_tip, "head")
    rig.capsule("root", root, neck_base, bh * 0.55, bh * 0.35)
    rig.capsule("neck", neck_base, head, bh * 0.35, head_r * 0.7)
    rig.ellipsoid("head", head, (head_r * 1.1, head_r, head_r * 0.9))
    rig.capsule("head", head + _unit(beak_tip - head) * head_r * 0.6, beak_tip, head_r * 0.4, head_r * 0.06)
    for sx in (1, -1):
        rig.ellipsoid("head", head + np.array([sx * head_r * 0.7, head_r * 0.3, head_r * 0.3]), (head_r * 0.22,) * 3)
    tail = root + np.array([0, bh * 0.25, -bl * 0.85])
    rig.joint("tail0", tail, "root")
    tail_len = bl * u(0.5, 1.3)
    td = _unit((0, math.sin(math.radians(u(-5, 25))), -1))
    rig.joint("tail_end", tail + td * tail_len, "tail0")
    rig.ellipsoid("tail0", tail + td * tail_len * 0.5, (tail_len * 0.55, bh * 0.1, bw * u(0.5, 0.9)), axis=td)
    span, chord, thick = s * u(0.35, 0.8), bl * u(0.45, 0.8), bh * 0.1
    droop = math.radians(u(5, 25))
    for side, sx in (("l", 1), ("r", -1)):
        sh = root + np.array([sx * bw * 0.75, bh * 0.35, bl * 0.2])
        pts = [sh]
        for frac, back in ((0.35, 0.0), (0.35, -0.08), (0.3, -0.25)):
            pts.append(pts[-1] + span * frac * _unit((sx * math.cos(droop), -math.sin(droop), back)))
        names = [f"shoulder_{side}", f"elbow_{side}", f"wrist_{side}", f"wingtip_{side}"]
        parent = "root"
        for nm, pt in zip(names, pts):
            rig.joint(nm, pt, parent)
            parent = nm
        for i, c in enumerate((1.0, 0.85, 0.55)):
            a, b = pts[i], pts[i + 1]
            length = np.linalg.norm(b - a)
            rig.ellipsoid(names[i], (a + b) / 2 - np.array([0, 0, chord * c * 0.3]),
                          (length * 0.62, thick, chord * c * 0.6), axis=b - a)
        hip = root + np.array([sx * bw * 0.35, -bh * 0.55, bl * 0.05])
        knee = hip + leg_h * np.array([0, -0.5, -0.2])
        ankle = knee + leg_h * np.array([0, -0.55, 0.12])
        ankle[1] = max(ankle[1], leg_h * 0.1)
        rig.joint(f"{side}_hip", hip, "root")
        rig.joint(f"{side}_knee", knee, f"{side}_hip")
        rig.joint(f"{side}_ankle", ankle, f"{side}_knee")
        toe_len, leg_r = leg_h * u(0.5, 0.8), bh * 0.09
        toe = np.array([ankle[0], leg_r, ankle[2] + toe_len])
        rig.joint(f"{side}_toe", toe, f"{side}_ankle")
        rig.capsule(f"{side}_hip", hip, knee, leg_r * 2.2, leg_r * 1.2)
        rig.capsule(f"{side}_knee", knee, ankle, leg_r, leg_r)
        for dx in (-0.5, 0.0, 0.5):
            rig.capsule(f"{side}_ankle", ankle, np.array([ankle[0] + dx * toe_len, leg_r, toe[2] - abs(dx) * toe_len * 0.4]),
                        leg_r, leg_r * 0.7)
        rig.capsule(f"{side}_ankle", ankle, np.array([ankle[0], leg_r, ankle[2] - toe_len * 0.4]), leg_r, leg_r * 0.7)


def _plan_snake(rig: _Rig, u, s: float, n_min: int = 10, n_max: int = 16):
    length = s * u(1.2, 2.5)
    r = length * u(0.025, 0.045)
    n = int(u(n_min, n_max + 1))
    seg = length / n
    head_len = r * u(2.2, 3.2)
    rig.joint("root", (0, r, 0), None)
    rig.joint("head", (0, r, seg * 0.35), "root")
    rig.joint("head_end", (0, r, seg * 0.35 + head_len), "head")
    head = rig.p("head")
    rig.ellipsoid("head", head + (0, 0, head_len * 0.45), (head_len * 0.6, r * 0.95, r * u(1.2, 1.6)))
    for sx in (1, -1):
        rig.ellipsoid("head", head + (sx * r * 0.9, r * 0.55, head_len * 0.6), (r * 0.3,) * 3)
    rig.capsule("head", rig.p("root"), head + (0, 0, head_len * 0.2), r * 0.85, r)
    prev, profile = "root", lambda t: 0.85 + 0.25 * math.sin(math.pi * min(t * 2.5, 1.0) / 2) - 0.95 * t ** 2
    for i in range(1, n + 1):
        name = f"seg{i}" if i < n else "tail_end"
        rig.joint(name, (0, r, -seg * i), prev)
        rig.capsule(prev, rig.p(prev), rig.p(name), r * profile((i - 1) / n), r * max(profile(i / n), 0.08))
        prev = name


def _plan_fish(rig: _Rig, u, s: float):
    L = s * u(0.5, 1.0)
    h = L * u(0.18, 0.36)
    w = h * u(0.35, 0.6)
    H = h * 0.6
    rig.joint("root", (0, H, 0), None)
    rig.joint("head", (0, H, 0.2 * L), "root")
    rig.joint("head_end", (0, H - h * 0.05, 0.42 * L), "head")
    rig.ellipsoid("root", (0, H, 0.0), (0.3 * L, h / 2, w / 2))
    rig.ellipsoid("head", (0, H - h * 0.03, 0.24 * L), (0.18 * L, h * 0.42, w * 0.44))
    for sx in (1, -1):
        rig.ellipsoid("head", (sx * w * 0.33, H + h * 0.08, 0.3 * L), (h * 0.07,) * 3)
    prev, zs, hs = "root", (-0.14, -0.27, -0.38, -0.46), (0.42, 0.3, 0.18, 0.1)
    for i, (z, hh) in enumerate(zip(zs, hs)):
        name = f"tail{i}"
        rig.joint(name, (0, H, z * L), prev)
        prev = name
    for i in range(3):
        a, b = rig.p(f"tail{i}"), rig.p(f"tail{i + 1}")
        rig.ellipsoid(f"tail{i}", (a + b) / 2, (np.linalg.norm(b - a) * 0.85, h * hs[i], w * hs[i] * 0.9))
    fin_len, fin_thick, fork = L * u(0.15, 0.3), h * 0.05, math.radians(u(20, 45))
    tip = rig.p("tail3")
    rig.joint("tail_end", tip + (0, 0, -fin_len), "tail3")
    for sy in (1, -1):
        ax = np.array([0, sy * math.sin(fork), -math.cos(fork)])
        rig.ellipsoid("tail3", tip + ax * fin_len * 0.5, (fin_len * 0.6, fin_thick, h * 0.14), axis=ax, up=(1, 0, 0))
    dors = math.radians(u(35, 65))
    ax = np.array([0, math.sin(dors), -math.cos(dors)])
    rig.ellipsoid("root", (0, H + h * 0.42, -0.02 * L) + ax * h * 0.2, (h * u(0.25, 0.45), fin_thick, 0.1 * L),
                  axis=ax, up=(1, 0, 0))
    for side, sx in (("l", 1), ("r", -1)):
        p = np.array([sx * w * 0.4, H - h * 0.18, 0.12 * L])
        rig.joint(f"pfin_{side}", p, "root")
        ax = _unit((sx * 0.8, -0.4, -0.5))
        rig.ellipsoid(f"pfin_{side}", p + ax * L * 0.07, (L * 0.09, fin_thick, L * 0.05), axis=ax)


_PLANS: Dict[str, Callable] = {
    "quadruped": _plan_quadruped, "biped": _plan_biped, "bird": _plan_bird, "snake": _plan_snake, "fish": _plan_fish,
}


def _uniform(rng: np.random.Generator):
    return lambda lo, hi: float(rng.uniform(lo, hi))


def build_creature(plan: str, identity_seed, *, cfg: Optional[SyntheticConfig] = None,
                   name: Optional[str] = None) -> Creature:
    """Build one animal identity of body plan ``plan``; ``identity_seed`` is anything numpy's SeedSequence takes."""
    if plan not in _PLANS:
        raise ValueError(f"plan must be one of {list(_PLANS)}, got {plan!r}")
    cfg = cfg or SyntheticConfig()
    rng = np.random.default_rng(identity_seed)
    u = _uniform(rng)
    scale = u(cfg.min_scale, cfg.max_scale)
    target_rng = np.random.default_rng(rng.integers(2**63))
    rig = _Rig()
    _PLANS[plan](rig, u, scale)
    span = cfg.max_vertices - cfg.min_vertices
    target = int(target_rng.uniform(cfg.min_vertices + 0.25 * span, cfg.max_vertices - 0.25 * span))
    return _finish(rig, name or plan, plan, scale, target, cfg.min_vertices, cfg.max_vertices, cfg)


# --------------------------------------------------------------------------------------------------- motions
@dataclass
class Animation:
    """A posed sequence: vertices (T, N, 3) float32 plus the ground-truth rig motion that made it."""

    vertices: np.ndarray
    joint_rotations: np.ndarray  # (T, J, 4) float32 local quaternions (w, x, y, z)
    root_translation: np.ndarray  # (T, 3) float32
    part_transforms: np.ndarray  # (T, J, 7) float32 global [t, q]


class _Pose:
    """Accumulates per-frame local Euler angles (pitch x, yaw y, roll z) by joint name."""

    def __init__(self, creature: Creature, T: int):
        self.c = creature
        self.angles = np.zeros((T, len(creature.joint_names), 3))

    def add(self, name: str, pitch=0.0, yaw=0.0, roll=0.0):
        if name in self.c.joint_names:
            j = self.c.index(name)
            self.angles[:, j, 0] += pitch
            self.angles[:, j, 1] += yaw
            self.angles[:, j, 2] += roll

    def has(self, name: str) -> bool:
        return name in self.c.joint_names


@dataclass
class _Motion:
    angles: np.ndarray  # (T, J, 3)
    heading: np.ndarray  # (T,)
    speed: np.ndarray  # (T,) forward speed along the heading, m/s
    lift: np.ndarray  # (T,) height of the lowest vertex (clamp) or of the root above rest (no clamp)
    clamp: bool = True  # keep the lowest vertex at ``lift`` (feet on the ground)
    offset: Optional[np.ndarray] = None  # (T, 3) extra root offset (sway)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _jump_profile(tn: np.ndarray, start: float, end: float):
    """(crouch (T,), flight fraction s in [0,1] (T,), airborne mask) for one jump over normalised time tn."""
    crouch = np.exp(-(((tn - (start - 0.08)) / 0.07) ** 2)) + np.exp(-(((tn - (end + 0.06)) / 0.06) ** 2))
    s = np.clip((tn - start) / (end - start), 0, 1)
    air = (tn > start) & (tn < end)
    return crouch, s, air


def _legs_gait(pose: _Pose, legs: Sequence[str], offsets: Sequence[float], phase, A, K, extra_pitch=0.0):
    for leg, off in zip(legs, offsets):
        ph = phase + 2 * np.pi * off
        pose.add(f"{leg}hip", pitch=-A * np.sin(ph) + extra_pitch)
        bend = K * np.maximum(0.0, np.cos(ph)) ** 1.5
        pose.add(f"{leg}knee", pitch=bend)
        pose.add(f"{leg}ankle", pitch=-0.6 * bend)


def _tail_wag(pose: _Pose, phase, amp, lift=0.0):
    for i in range(6):
        pose.add(f"tail{i}", yaw=amp * np.sin(phase - 0.7 * i), pitch=lift)


def _motion_quadruped(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    leg_h = float(c.joints[c.index("fl_hip"), 1])
    legs = ["fl_", "fr_", "hl_", "hr_"]
    ph0 = u(0, 2 * np.pi)
    f_scale = 1.0 / math.sqrt(max(leg_h, 0.1) / 0.45)
    yaw_rate = u(-0.25, 0.25)
    speed = np.zeros(T)
    lift = np.zeros(T)
    offset = np.zeros((T, 3))
    tail_amp, tail_lift = 0.25 * af, u(-0.1, 0.3)
    if motion in ("walk", "turn", "trot", "gallop"):
        f, A, K, offs = {
            "walk": (1.0, 0.32, 0.7, (0.25, 0.75, 0.0, 0.5)),
            "turn": (0.9, 0.3, 0.7, (0.25, 0.75, 0.0, 0.5)),
            "trot": (1.7, 0.42, 1.0, (0.0, 0.5, 0.5, 0.0)),
            "gallop": (2.4, 0.6, 1.3, (0.5, 0.6, 0.0, 0.1)),
        }[motion]
        f *= sf * f_scale
        A *= af
        phase = 2 * np.pi * f * t + ph0
        _legs_gait(pose, legs, offs, phase, A, K * af)
        speed[:] = 2.0 * leg_h * math.sin(A) * f * (1.2 if motion == "gallop" else 1.0)
        if motion == "turn":
            yaw_rate = rng.choice([-1, 1]) * u(0.8, 1.6)
            pose.add("spine", yaw=0.25 * np.sign(yaw_rate))
            pose.add("neck", yaw=0.35 * np.sign(yaw_rate))
        if motion == "gallop":
            pose.add("spine", pitch=0.12 * af * np.sin(phase))
            pose.add("chest", pitch=-0.12 * af * np.sin(phase))
            pose.add("neck", pitch=0.15 * np.sin(phase + 0.5))
            lift = 0.08 * leg_h * np.maximum(0, np.sin(phase + 1.0))
        else:
            pose.add("neck", pitch=0.06 * np.sin(2 * phase))
            pose.add("root", roll=0.03 * af * np.sin(phase))
            if motion == "trot":
                lift = 0.03 * leg_h * np.abs(np.sin(2 * phase))
        _tail_wag(pose, phase, tail_amp * 0.6, tail_lift)
    elif motion == "jump":
        tn = t / max(t[-1], 1e-6)
        start = u(0.3, 0.45)
        end = start + u(0.25, 0.4)
        crouch, s, air = _jump_profile(tn, start, end)
        height = leg_h * u(0.4, 1.1) * af
        lift = height * 4 * s * (1 - s)
        speed = np.where(air, leg_h * u(2.0, 4.0) / max((end - start) * t[-1], dt), 0.0)
        for leg in legs:
            front = leg[0] == "f"
            pose.add(f"{leg}hip", pitch=-0.4 * crouch * (1 if front else -1) + air * s * (-0.6 if front else 0.0)
                     + air * (1 - s) * (0.0 if front else 0.6))
            pose.add(f"{leg}knee", pitch=0.9 * crouch + 0.9 * air)
            pose.add(f"{leg}ankle", pitch=-0.5 * crouch - 0.4 * air)
        pose.add("spine", pitch=0.15 * crouch - 0.1 * air)
        pose.add("neck", pitch=0.2 * crouch - 0.2 * air)
        _tail_wag(pose, 2 * np.pi * 0.5 * t, 0.1, tail_lift + 0.4 * air)
    elif motion == "idle":
        f = 0.35 * sf
        phase = 2 * np.pi * f * t + ph0
        pose.add("neck", yaw=0.5 * af * np.sin(phase), pitch=0.25 * af * np.sin(0.7 * phase + 1.0))
        pose.add("head", roll=0.15 * np.sin(1.3 * phase))
        pose.add("spine", pitch=0.03 * np.sin(4 * phase))
        pose.add("root", roll=0.04 * np.sin(phase))
        for leg in legs:
            pose.add(f"{leg}hip", roll=-0.04 * np.sin(phase))
        _tail_wag(pose, 2 * np.pi * 1.2 * sf * t, tail_amp * 1.5, tail_lift)
        yaw_rate = 0.0
    else:
        raise ValueError(f"unknown quadruped motion {motion!r}")
    heading = yaw_rate * t
    return _Motion(pose.angles, heading, speed, lift, True, offset)


def _motion_biped(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    leg_h = float(c.joints[c.index("l_hip"), 1])
    ph0 = u(0, 2 * np.pi)
    f_scale = 1.0 / math.sqrt(max(leg_h, 0.1) / 0.5)
    speed, lift = np.zeros(T), np.zeros(T)
    yaw_rate = u(-0.3, 0.3)
    if motion in ("walk", "run"):
        f, A, K = (0.9, 0.4, 0.9) if motion == "walk" else (1.6, 0.7, 1.4)
        f *= sf * f_scale
        A *= af
        phase = 2 * np.pi * f * t + ph0
        _legs_gait(pose, ["l_", "r_"], (0.0, 0.5), phase, A, K * af)
        speed[:] = 2.0 * leg_h * math.sin(A) * f * (1.3 if motion == "run" else 1.0)
        for side, sgn in (("l", 1), ("r", -1)):
            pose.add(f"shoulder_{side}", pitch=0.4 * af * sgn * np.sin(phase))
        pose.add("root", yaw=0.08 * np.sin(phase), pitch=0.15 if motion == "run" else 0.03)
        pose.add("chest", yaw=-0.1 * np.sin(phase))
        pose.add("neck", pitch=-0.1 * np.sin(2 * phase) - (0.15 if motion == "run" else 0.0))
        _tail_wag(pose, phase, 0.15 * af, 0.05 * np.sin(2 * phase))
        if motion == "run":
            lift = 0.06 * leg_h * np.maximum(0, np.sin(2 * phase))
    elif motion == "jump":
        tn = t / max(t[-1], 1e-6)
        start = u(0.3, 0.45)
        end = start + u(0.25, 0.4)
        crouch, s, air = _jump_profile(tn, start, end)
        lift = leg_h * u(0.3, 0.8) * af * 4 * s * (1 - s)
        speed = np.where(air, leg_h * u(0.0, 3.0) / max((end - start) * t[-1], dt), 0.0)
        for leg in ("l_", "r_"):
            pose.add(f"{leg}hip", pitch=-0.6 * crouch - 0.3 * air)
            pose.add(f"{leg}knee", pitch=1.1 * crouch + 0.5 * air)
            pose.add(f"{leg}ankle", pitch=-0.5 * crouch + 0.3 * air)
        for side in ("l", "r"):
            pose.add(f"shoulder_{side}", pitch=0.6 * crouch - 1.2 * air)
        pose.add("root", pitch=0.25 * crouch)
        _tail_wag(pose, 2 * np.pi * t, 0.05, -0.3 * crouch + 0.2 * air)
        yaw_rate = 0.0
    elif motion in ("wave", "idle"):
        f = (1.4 if motion == "wave" else 0.35) * sf
        phase = 2 * np.pi * f * t + ph0
        ramp = _smoothstep(t / max(0.25 * t[-1], dt))
        if motion == "wave":
            side, sx = ("l", 1) if u(0, 1) < 0.5 else ("r", -1)
            pose.add(f"shoulder_{side}", pitch=-1.6 * ramp, roll=sx * 0.6 * ramp)
            pose.add(f"elbow_{side}", roll=sx * (0.5 * af * np.sin(phase)) * ramp, pitch=-0.5 * ramp)
            pose.add("neck", roll=-sx * 0.15 * ramp, yaw=sx * 0.3 * ramp)
        else:
            pose.add("neck", yaw=0.5 * af * np.sin(phase), pitch=0.2 * np.sin(0.6 * phase))
            for side in ("l", "r"):
                pose.add(f"shoulder_{side}", pitch=0.15 * np.sin(2 * phase))
        pose.add("spine", pitch=0.03 * np.sin(3 * phase))
        _tail_wag(pose, 2 * np.pi * 0.6 * sf * t, 0.2 * af)
        yaw_rate = 0.0
    else:
        raise ValueError(f"unknown biped motion {motion!r}")
    return _Motion(pose.angles, yaw_rate * t, speed, lift, True)


def _wings(pose: _Pose, roll_l, roll_r=None, yaw=0.0, elbow=0.0, wrist=0.0):
    roll_r = roll_l if roll_r is None else roll_r
    for side, sx, roll in (("l", 1, roll_l), ("r", -1, roll_r)):
        pose.add(f"shoulder_{side}", roll=sx * roll, yaw=sx * yaw)
        pose.add(f"elbow_{side}", roll=sx * elbow, yaw=sx * 0.5 * yaw)
        pose.add(f"wrist_{side}", roll=sx * wrist)


def _motion_bird(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    span = float(np.linalg.norm(c.joints[c.index("wingtip_l")] - c.joints[c.index("shoulder_l")]))
    ph0 = u(0, 2 * np.pi)
    speed, lift = np.zeros(T), np.zeros(T)
    yaw_rate, clamp = 0.0, True
    if motion == "flap":
        f = 3.0 * sf / math.sqrt(max(span, 0.2) / 0.5)
        phase = 2 * np.pi * f * t + ph0
        A = 0.85 * af
        _wings(pose, A * np.sin(phase) + 0.2, elbow=0.35 * A * np.sin(phase - 0.6), wrist=0.3 * A * np.sin(phase - 1.2),
               yaw=0.15 * np.cos(phase))
        for side in ("l", "r"):
            pose.add(f"{side}_hip", pitch=0.9)
            pose.add(f"{side}_knee", pitch=0.8)
        pose.add("root", pitch=-0.1 - 0.05 * np.sin(phase))
        pose.add("tail0", pitch=0.1 * np.sin(phase))
        clamp = False
        lift = span * 0.6 + u(0.3, 1.0) * span * t + 0.05 * span * np.sin(phase + 1.5)
        speed[:] = u(1.0, 3.0) * span
        yaw_rate = u(-0.4, 0.4)
    elif motion == "glide":
        f = 0.5 * sf
        phase = 2 * np.pi * f * t + ph0
        yaw_rate = u(-0.9, 0.9)
        _wings(pose, 0.15 + 0.08 * af * np.sin(phase), wrist=0.1 * np.sin(phase + 1))
        for side in ("l", "r"):
            pose.add(f"{side}_hip", pitch=1.0)
            pose.add(f"{side}_knee", pitch=0.8)
        pose.add("root", roll=-0.5 * yaw_rate + 0.05 * np.sin(phase), pitch=0.05 * np.sin(0.5 * phase))
        pose.add("tail0", yaw=-0.2 * yaw_rate)
        clamp = False
        lift = span * u(1.0, 2.0) - u(0.0, 0.3) * span * t
        speed[:] = u(2.0, 4.0) * span
    elif motion in ("hop", "peck"):
        fold = 0.5
        flutter = 0.1 * af * np.sin(2 * np.pi * 6 * sf * t + ph0)
        _wings(pose, -0.55 * fold + flutter, yaw=1.1 * fold, elbow=-0.5 * fold)
        if motion == "hop":
            f = 1.5 * sf
            cyc = (f * t + u(0, 1)) % 1.0
            air = cyc < 0.45
            s = np.clip(cyc / 0.45, 0, 1)
            lift = np.where(air, span * 0.35 * af * 4 * s * (1 - s), 0.0)
            crouch = np.exp(-(((cyc - 0.8) / 0.1) ** 2))
            for side in ("l", "r"):
                pose.add(f"{side}_hip", pitch=-0.4 * crouch + 0.3 * air)
                pose.add(f"{side}_knee", pitch=0.6 * crouch + 0.2 * air)
                pose.add(f"{side}_ankle", pitch=-0.4 * crouch)
            speed = np.where(air, u(0.3, 1.0) * span * f / 0.45, 0.0)
            pose.add("neck", pitch=0.2 * crouch)
            yaw_rate = u(-0.5, 0.5)
        else:
            f = 1.1 * sf
            peck = np.maximum(0.0, np.sin(2 * np.pi * f * t + ph0)) ** 3
            pose.add("root", pitch=0.45 * af * peck)
            pose.add("neck", pitch=0.7 * af * peck, yaw=0.3 * np.sin(0.5 * np.pi * f * t))
            pose.add("head", pitch=0.3 * peck)
            pose.add("tail0", pitch=-0.4 * peck)
    else:
        raise ValueError(f"unknown bird motion {motion!r}")
    return _Motion(pose.angles, yaw_rate * t, speed, lift, clamp)


def _chain(c: Creature, prefix: str) -> List[str]:
    names = [n for n in c.joint_names if n.startswith(prefix) and n[len(prefix):].isdigit()]
    return sorted(names, key=lambda n: int(n[len(prefix):]))


def _motion_snake(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    segs = _chain(c, "seg")
    n = len(segs) + 1
    length = float(-c.joints[c.index("tail_end"), 2])
    ph0 = u(0, 2 * np.pi)
    speed, lift = np.zeros(T), np.zeros(T)
    yaw_rate = 0.0
    if motion == "slither":
        waves = u(1.2, 2.0)  # body wavelengths along the length
        f = u(0.6, 1.2) * sf
        A = 2 * np.pi * waves / n * 0.55 * af  # bend per joint
        phase = 2 * np.pi * f * t + ph0
        pose.add("root", yaw=0.5 * A * np.sin(phase))
        for i, nm in enumerate(segs, start=1):
            pose.add(nm, yaw=A * np.sin(phase - 2 * np.pi * waves * i / n))
        pose.add("head", yaw=-0.5 * A * np.sin(phase))
        speed[:] = 0.6 * length / waves * f
        yaw_rate = u(-0.3, 0.3)
    elif motion in ("coil", "rear"):
        ramp = _smoothstep(t / max(0.6 * t[-1], dt))
        if motion == "coil":
            total = u(1.3, 1.8) * np.pi * af
            prof = np.array([0.4 + 1.4 * i / n for i in range(1, n)])
            prof = prof / prof.sum() * total
            direction = 1.0 if u(0, 1) < 0.5 else -1.0
            for nm, b in zip(segs, prof):
                pose.add(nm, yaw=direction * b * ramp)
            yaw_rate = direction * 0.3 * ramp.mean()
        else:
            raise_ang = u(0.5, 0.9) * af
            k = min(3, len(segs))
            pose.add("root", pitch=-raise_ang * ramp)
            pose.add(segs[k - 1], pitch=raise_ang * ramp)
            strike = np.exp(-(((t / max(t[-1], dt)) - u(0.7, 0.85)) / 0.06) ** 2)
            pose.add("head", pitch=raise_ang * ramp * (1 - 0.3 * strike) + 0.2 * strike)
            pose.add("root", pitch=0.6 * raise_ang * strike)
            sway = 0.15 * np.sin(2 * np.pi * 0.8 * sf * t + ph0)
            for nm in segs[k:]:
                pose.add(nm, yaw=sway * ramp / max(1, len(segs) - k) * 4)
    else:
        raise ValueError(f"unknown snake motion {motion!r}")
    return _Motion(pose.angles, yaw_rate * t, speed, lift, True)


def _motion_fish(c: Creature, motion: str, T: int, dt: float, rng, sf: float, af: float) -> _Motion:
    u = _uniform(rng)
    t = np.arange(T) * dt
    pose = _Pose(c, T)
    L = float(c.joints[c.index("head_end"), 2] - c.joints[c.index("tail_end"), 2])
    tail = _chain(c, "tail")
    ph0 = u(0, 2 * np.pi)
    height = L * u(0.4, 1.2)
    yaw_rate = 0.0
    f = u(1.2, 2.2) * sf / math.sqrt(max(L, 0.2) / 0.7)
    A = 0.22 * af
    if motion == "dart":
        burst = 1.0 - _smoothstep((t / max(t[-1], dt) - 0.35) / 0.3)
        amp, fr = A * (0.4 + 1.1 * burst), f * (1 + 1.2 * burst)
        phase = 2 * np.pi * np.cumsum(fr) * dt + ph0
        speed = L * (0.6 + 3.0 * burst) * sf
    else:
        amp = np.full(T, A)
        phase = 2 * np.pi * f * t + ph0
        speed = np.full(T, L * 0.9 * f * 0.5)
    for i, nm in enumerate(tail):
        pose.add(nm, yaw=amp * (0.5 + 0.6 * i) * np.sin(phase - 0.9 * i))
    pose.add("root", yaw=-0.25 * amp * np.sin(phase + 0.5))
    pose.add("head", yaw=-0.15 * amp * np.sin(phase))
    for side, sx in (("l", 1), ("r", -1)):
        pose.add(f"pfin_{side}", roll=sx * 0.35 * np.sin(0.5 * phase + 1.0), yaw=sx * 0.2)
    if motion == "turn":
        tn = t / max(t[-1], dt)
        bend = np.exp(-(((tn - 0.4) / 0.2) ** 2))
        direction = 1.0 if u(0, 1) < 0.5 else -1.0
        for nm in tail:
            pose.add(nm, yaw=direction * 0.35 * af * bend)
        pose.add("head", yaw=-direction * 0.2 * bend)
        yaw_rate_t = -direction * u(1.5, 3.0) * bend
        heading = np.cumsum(yaw_rate_t) * dt
    else:
        heading = u(-0.2, 0.2) * t
    pose.add("root", pitch=0.05 * np.sin(0.3 * phase))
    lift = height + 0.03 * L * np.sin(0.25 * phase)
    return _Motion(pose.angles, heading, speed, lift, False)


_PLAN_MOTION_FNS = {
    "quadruped": _motion_quadruped, "biped": _motion_biped, "bird": _motion_bird,
    "snake": _motion_snake, "fish": _motion_fish,
}


def _pose_sequence(c: Creature, m: _Motion, dt: float) -> Animation:
    """FK + LBS of a motion; root path from heading and speed, vertical placement from ``lift``."""
    T = len(m.heading)
    rot = _euler_quat(m.angles[..., 0], m.angles[..., 1], m.angles[..., 2])  # (T, J, 4)
    rot[:, 0] = _quat_mul(_quat_axis(1, m.heading), rot[:, 0])
    step = np.stack([np.sin(m.heading), np.zeros(T), np.cos(m.heading)], axis=-1) * (m.speed * dt)[:, None]
    trans = np.concatenate([np.zeros((1, 3)), np.cumsum(step[:-1], axis=0)], axis=0)
    if m.offset is not None:
        trans = trans + m.offset
    R, p = forward_kinematics(c.joints, c.parents, rot, trans)
    verts = skin_vertices(c.vertices, c.weights, c.joints, R, p).astype(np.float64)
    if m.clamp:
        dy = m.lift - verts[:, :, 1].min(axis=1)
    else:
        dy = np.asarray(m.lift, dtype=np.float64)
    trans[:, 1] += dy
    verts[:, :, 1] += dy[:, None]
    p[:, :, 1] += dy[:, None]
    qg = _matrix_to_quat(R)
    rot = rot / np.linalg.norm(rot, axis=-1, keepdims=True)
    return Animation(
        vertices=verts.astype(np.float32), joint_rotations=rot.astype(np.float32),
        root_translation=trans.astype(np.float32),
        part_transforms=np.concatenate([p, qg], axis=-1).astype(np.float32),
    )


def animate(creature: Creature, motion: str, num_frames: int, motion_seed, *,
            cfg: Optional[SyntheticConfig] = None) -> Animation:
    """Animate ``creature`` with motion family ``motion`` (see PLAN_MOTIONS) for ``num_frames`` frames."""
    cfg = cfg or SyntheticConfig()
    family = motion.rstrip("0123456789")
    if family not in PLAN_MOTIONS[creature.plan]:
        raise ValueError(f"motion {motion!r} is not one of {PLAN_MOTIONS[creature.plan]} ({creature.plan})")
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    rng = np.random.default_rng(motion_seed)
    sf = float(rng.uniform(1 - cfg.speed_jitter, 1 + cfg.speed_jitter))
    af = float(rng.uniform(1 - cfg.amplitude_jitter, 1 + cfg.amplitude_jitter))
    dt = 1.0 / cfg.fps
    m = _PLAN_MOTION_FNS[creature.plan](creature, family, num_frames, dt, rng, sf, af)
    return _pose_sequence(creature, m, dt)


# ---------------------------------------------------------------------------------------------------- humans
#: canonical template skeleton (metres, A-pose, feet on y = 0, facing +z); (name, position, parent)
def _human_rig() -> _Rig:
    rig = _Rig()
    rig.joint("root", (0, 0.95, 0), None)
    rig.joint("spine", (0, 1.1, 0), "root")
    rig.joint("chest", (0, 1.3, 0), "spine")
    rig.joint("neck", (0, 1.5, 0), "chest")
    rig.joint("head", (0, 1.6, 0.01), "neck")
    rig.joint("head_end", (0, 1.8, 0.02), "head")
    rig.ellipsoid("root", (0, 0.95, 0), (0.11, 0.11, 0.16))
    rig.ellipsoid("spine", (0, 1.13, 0.0), (0.1, 0.13, 0.14))
    rig.ellipsoid("chest", (0, 1.32, 0.0), (0.11, 0.15, 0.17))
    rig.capsule("chest", (-0.15, 1.4, -0.01), (0.15, 1.4, -0.01), 0.065)
    rig.capsule("neck", (0, 1.42, 0), (0, 1.6, 0.01), 0.052, 0.048)
    rig.ellipsoid("head", (0, 1.69, 0.015), (0.1, 0.115, 0.08))
    rig.ellipsoid("head", (0, 1.67, 0.095), (0.03, 0.025, 0.02))  # nose
    a = math.radians(40)
    for side, sx in (("l", 1), ("r", -1)):
        hip, knee, ankle = np.array([sx * 0.09, 0.9, 0]), np.array([sx * 0.1, 0.5, 0.01]), np.array([sx * 0.1, 0.09, -0.02])
        toe = np.array([sx * 0.11, 0.03, 0.15])
        rig.joint(f"hip_{side}", hip, "root")
        rig.joint(f"knee_{side}", knee, f"hip_{side}")
        rig.joint(f"ankle_{side}", ankle, f"knee_{side}")
        rig.joint(f"toe_{side}", toe, f"ankle_{side}")
        rig.capsule(f"hip_{side}", hip, knee, 0.082, 0.055)
        rig.capsule(f"knee_{side}", knee, ankle, 0.052, 0.036)
        rig.ellipsoid(f"ankle_{side}", (sx * 0.105, 0.045, 0.05), (0.12, 0.04, 0.048))
        collar, shoulder = np.array([sx * 0.04, 1.43, -0.01]), np.array([sx * 0.18, 1.41, -0.01])
        d1 = np.array([sx * math.sin(a), -math.cos(a), 0])
        d2 = _unit((sx * math.sin(a), -math.cos(a), 0.05))
        elbow = shoulder + 0.28 * d1
        wrist = elbow + 0.25 * d2
        hand = wrist + 0.1 * d2
        rig.joint(f"collar_{side}", collar, "chest")
        rig.joint(f"shoulder_{side}", shoulder, f"collar_{side}")
        rig.joint(f"elbow_{side}", elbow, f"shoulder_{side}")
        rig.joint(f"wrist_{side}", wrist, f"elbow_{side}")
        rig.joint(f"hand_{side}", hand, f"wrist_{side}")
        rig.capsule(f"collar_{side}", collar, shoulder, 0.055, 0.055)
        rig.capsule(f"shoulder_{side}", shoulder, elbow, 0.05, 0.04)
        rig.capsule(f"elbow_{side}", elbow, wrist, 0.038, 0.028)
        rig.ellipsoid(f"wrist_{side}", wrist + 0.055 * d2, (0.065, 0.045, 0.018), axis=d2, up=(0, 0, 1))
    return rig


def build_human_template(*, cfg: Optional[SyntheticConfig] = None) -> Creature:
    """The one humanoid template mesh (built once; subjects deform it, never remesh it)."""
    cfg = cfg or SyntheticConfig()
    rig = _human_rig()
    n = cfg.human_vertices
    tol = cfg.human_vertex_tolerance
    return _finish(rig, "human", "human", 1.0, n, int(n * (1 - tol)), int(math.ceil(n * (1 + tol))), cfg)


def human_subject(template: Creature, subject_seed, *, name: str = "human") -> Creature:
    """A subject: the template with per-bone length and girth scaling, blended by the skinning weights.

    Bone j (joint j to its first child) gets ``A_j(x) = J'_j + s_j P_j (x - J_j) + g_j (I - P_j)(x - J_j)`` with
    ``P_j`` the projector on the bone direction; vertices move by ``sum_j w_j A_j(v)`` and child joints by their
    parent's map, so the vertex count and faces stay the template's.
    """
    rng = np.random.default_rng(subject_seed)
    u = _uniform(rng)
    height, girth, belly = u(0.9, 1.1), u(0.85, 1.3), u(0.9, 1.25)
    leg, arm, torso, head = u(0.92, 1.08), u(0.92, 1.08), u(0.93, 1.07), u(0.93, 1.07)
    names = template.joint_names
    J = len(names)
    s, g = np.ones(J), np.ones(J)
    for j, nm in enumerate(names):
        if nm.split("_")[0] in ("hip", "knee", "ankle"):
            s[j], g[j] = leg, girth ** 0.8
        elif nm.split("_")[0] in ("shoulder", "elbow", "wrist"):
            s[j], g[j] = arm, girth ** 0.7
        elif nm in ("root", "spine"):
            s[j], g[j] = torso, girth * belly
        elif nm in ("chest", "neck") or nm.startswith("collar"):
            s[j], g[j] = torso, girth
        elif nm.startswith("head"):
            s[j], g[j] = head, head
    Jt = template.joints.astype(np.float64)
    parents = template.parents
    dirs = np.zeros((J, 3))
    for j in range(J):
        kids = [k for k in range(J) if parents[k] == j]
        d = Jt[kids[0]] - Jt[j] if kids else Jt[j] - Jt[parents[j]]
        dirs[j] = _unit(d)
    P = np.einsum("ja,jb->jab", dirs, dirs)
    A = s[:, None, None] * P + g[:, None, None] * (np.eye(3)[None] - P)  # (J, 3, 3)
    Jn = np.empty_like(Jt)
    Jn[0] = Jt[0]
    for j in range(1, J):
        k = parents[j]
        Jn[j] = Jn[k] + A[k] @ (Jt[j] - Jt[k])
    v = template.vertices.astype(np.float64)
    mapped = Jn[None] + np.einsum("jab,njb->nja", A, v[:, None] - Jt[None])  # (N, J, 3)
    v = np.einsum("nj,nja->na", template.weights.astype(np.float64), mapped) * height
    Jn = Jn * height
    shift = np.array([0.0, -v[:, 1].min(), 0.0])
    return dataclasses.replace(template, name=name, scale=height, joints=(Jn + shift).astype(np.float32),
                               vertices=(v + shift).astype(np.float32))


def _arms(pose: _Pose, pitch=0.0, roll=0.0, elbow=0.0, yaw=0.0, side=None):
    for sd, sx in (("l", 1), ("r", -1)):
        if side is None or side == sd:
            pose.add(f"shoulder_{sd}", pitch=pitch, roll=sx * roll, yaw=sx * yaw)
            pose.add(f"elbow_{sd}", pitch=elbow)


def _h_jumping_jacks(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.9 * sf * t + u(0, 2 * np.pi)
    c = 0.5 * (1 - np.cos(phase))
    _arms(pose, roll=2.0 * af * c)
    for sd, sx in (("l", 1), ("r", -1)):
        pose.add(f"hip_{sd}", roll=sx * 0.32 * af * c)
        pose.add(f"ankle_{sd}", roll=-sx * 0.3 * af * c)
    return 0.07 * af * np.abs(np.sin(phase)), None


def _h_punching(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.9 * sf * t + u(0, 2 * np.pi)
    for sd, off in (("l", 0.0), ("r", np.pi)):
        p = np.maximum(0, np.sin(phase + off)) ** 2
        _arms(pose, side=sd, pitch=-0.7 - 0.8 * af * p, roll=-0.55, elbow=-1.9 * (1 - p) - 0.15)
    pose.add("chest", yaw=0.3 * af * np.sin(phase))
    pose.add("spine", yaw=0.1 * af * np.sin(phase))
    return np.zeros_like(t), None


def _h_running(pose, t, u, sf, af, f=1.5, hip=0.9, knee=1.5):
    phase = 2 * np.pi * f * sf * t + u(0, 2 * np.pi)
    for sd, off in (("l", 0.0), ("r", np.pi)):
        k = np.maximum(0, np.sin(phase + off))
        pose.add(f"hip_{sd}", pitch=-hip * af * k)
        pose.add(f"knee_{sd}", pitch=knee * af * k)
        pose.add(f"ankle_{sd}", pitch=0.3 * k)
        _arms(pose, side=sd, pitch=0.6 * af * np.sin(phase + off), roll=-0.45, elbow=-1.3)
    return 0.03 * np.abs(np.sin(phase)), None


def _h_knees(pose, t, u, sf, af):
    return _h_running(pose, t, u, sf, af, f=0.7, hip=1.4, knee=1.7)


def _h_chicken_wings(pose, t, u, sf, af):
    phase = 2 * np.pi * 1.4 * sf * t + u(0, 2 * np.pi)
    flap = 0.5 + 0.5 * np.sin(phase)
    _arms(pose, roll=0.1 + 0.7 * af * flap, elbow=-2.1, pitch=-0.2)
    return np.zeros_like(t), None


def _h_shake_arms(pose, t, u, sf, af):
    phase = 2 * np.pi * 3.0 * sf * t + u(0, 2 * np.pi)
    for sd, off in (("l", 0.0), ("r", 1.3)):
        _arms(pose, side=sd, pitch=-0.9 + 0.2 * af * np.sin(phase + off), roll=-0.3 + 0.25 * af * np.sin(phase + off + 1),
              elbow=-0.4 + 0.3 * np.sin(phase + off))
    pose.add("chest", roll=0.04 * np.sin(phase))
    return np.zeros_like(t), None


def _h_hips(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.7 * sf * t + u(0, 2 * np.pi)
    roll, pitch = 0.12 * af * np.sin(phase), 0.1 * af * np.cos(phase)
    pose.add("root", roll=roll, pitch=pitch)
    pose.add("spine", roll=-0.7 * roll, pitch=-0.7 * pitch)
    pose.add("chest", roll=-0.3 * roll, pitch=-0.3 * pitch)
    for sd in ("l", "r"):
        pose.add(f"hip_{sd}", roll=-roll, pitch=-pitch)
    _arms(pose, roll=0.25, elbow=-0.3)
    offset = np.stack([0.05 * af * np.sin(phase), np.zeros_like(t), 0.04 * af * np.cos(phase)], axis=-1)
    return np.zeros_like(t), offset


def _h_squats(pose, t, u, sf, af):
    phase = 2 * np.pi * 0.45 * sf * t + u(0, 2 * np.pi)
    c = af * 0.5 * (1 - np.cos(phase))
    for sd in ("l", "r"):
        pose.add(f"hip_{sd}", pitch=-1.3 * c)
        pose.add(f"knee_{sd}", pitch=2.0 * c)
        pose.add(f"ankle_{sd}", pitch=-0.7 * c)
    pose.add("spine", pitch=0.45 * c)
    _arms(pose, pitch=-1.3 * c, roll=-0.4 * c)
    return np.zeros_like(t), None


def _h_one_leg_jump(pose, t, u, sf, af):
    phase = 2 * np.pi * 1.3 * sf * t + u(0, 2 * np.pi)
    up, sx = ("l", 1) if u(0, 1) < 0.5 else ("r", -1)
    pose.add(f"hip_{up}", pitch=-0.5)
    pose.add(f"knee_{up}", pitch=1.3)
    _arms(pose, roll=0.5 + 0.15 * np.sin(phase), elbow=-0.3)
    other = "r" if up == "l" else "l"
    k = np.maximum(0, -np.sin(phase))
    pose.add(f"hip_{other}", pitch=-0.25 * k)
    pose.add(f"knee_{other}", pitch=0.45 * k)
    pose.add(f"ankle_{other}", pitch=-0.2 * k)
    pose.add("root", roll=-sx * 0.05)
    return 0.08 * af * np.maximum(0, np.sin(phase)), None


def _h_walking(pose, t, u, sf, af):
    f = 0.9 * sf
    phase = 2 * np.pi * f * t + u(0, 2 * np.pi)
    A = 0.42 * af
    for sd, off in (("l", 0.0), ("r", np.pi)):
        ph = phase + off
        pose.add(f"hip_{sd}", pitch=-A * np.sin(ph))
        bend = 0.9 * np.maximum(0, np.cos(ph)) ** 1.5
        pose.add(f"knee_{sd}", pitch=bend)
        pose.add(f"ankle_{sd}", pitch=-0.3 * bend)
        _arms(pose, side=sd, pitch=-0.35 * af * np.sin(ph + np.pi), roll=-0.5, elbow=-0.25)
    pose.add("chest", yaw=0.08 * np.sin(phase))
    dist = np.cumsum(np.full_like(t, 2 * 0.9 * math.sin(A) * f)) * (t[1] - t[0] if len(t) > 1 else 0.0)
    offset = np.stack([np.zeros_like(t), np.zeros_like(t), dist], axis=-1)
    return 0.01 * np.abs(np.sin(2 * phase)), offset


def _h_light_hopping_stiff(pose, t, u, sf, af):
    phase = 2 * np.pi * 1.8 * sf * t + u(0, 2 * np.pi)
    _arms(pose, roll=-0.45, elbow=-0.1 + 0.05 * np.sin(phase))
    for sd in ("l", "r"):
        pose.add(f"ankle_{sd}", pitch=0.15 * np.maximum(0, np.sin(phase)))
    return 0.05 * af * np.maximum(0, np.sin(phase)), None


_HUMAN_MOTION_FNS: Dict[str, Callable] = {
    "jumping_jacks": _h_jumping_jacks, "punching": _h_punching, "running_on_spot": _h_running, "knees": _h_knees,
    "chicken_wings": _h_chicken_wings, "shake_arms": _h_shake_arms, "hips": _h_hips, "squats": _h_squats,
    "one_leg_jump": _h_one_leg_jump, "walking": _h_walking, "light_hopping_stiff": _h_light_hopping_stiff,
}


def animate_human(subject: Creature, motion: str, num_frames: int, motion_seed, *,
                  cfg: Optional[SyntheticConfig] = None) -> Animation:
    """Animate a humanoid subject with a D-FAUST-style motion (see HUMAN_MOTIONS)."""
    cfg = cfg or SyntheticConfig()
    if motion not in _HUMAN_MOTION_FNS:
        raise ValueError(f"motion must be one of {list(_HUMAN_MOTION_FNS)}, got {motion!r}")
    rng = np.random.default_rng(motion_seed)
    u = _uniform(rng)
    sf = u(1 - cfg.speed_jitter, 1 + cfg.speed_jitter)
    af = u(1 - cfg.amplitude_jitter, 1 + cfg.amplitude_jitter)
    dt = 1.0 / cfg.fps
    t = np.arange(num_frames) * dt
    pose = _Pose(subject, num_frames)
    # idle life on top of every motion: breathing and a little head movement
    pose.add("chest", pitch=0.015 * np.sin(2 * np.pi * 0.3 * t))
    pose.add("neck", yaw=0.06 * np.sin(2 * np.pi * u(0.1, 0.3) * t + u(0, 6)))
    lift, offset = _HUMAN_MOTION_FNS[motion](pose, t, u, sf, af)
    m = _Motion(pose.angles, np.zeros(num_frames), np.zeros(num_frames), lift, True, offset)
    return _pose_sequence(subject, m, dt)


# ------------------------------------------------------------------------------------------------- dataset
def _plan_id(plan: str) -> int:
    return BODY_PLANS.index(plan)


def _identity_list(cfg: SyntheticConfig) -> List[Tuple[str, int, str]]:
    """(plan, index within plan, name) per identity, e.g. ('quadruped', 7, 'quadruped007')."""
    counts: Dict[str, int] = {}
    out = []
    for i in range(cfg.num_identities):
        plan = cfg.body_plans[i % len(cfg.body_plans)]
        k = counts.get(plan, 0)
        counts[plan] = k + 1
        out.append((plan, k, f"{plan}{k:03d}"))
    return out


def _motion_list(cfg: SyntheticConfig, plan: str, k: int) -> List[str]:
    fams = PLAN_MOTIONS[plan]
    order = np.random.default_rng([cfg.seed, 2, _plan_id(plan), k]).permutation(len(fams))
    out = []
    for slot in range(cfg.motions_per_identity):
        fam, variant = fams[order[slot % len(fams)]], slot // len(fams)
        out.append(fam if variant == 0 else f"{fam}{variant + 1}")
    return out


def _write_rig(path: Path, creature: Creature, anim: Animation) -> None:
    from fourd.data.formats import atomic_path

    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez(
            fh, rest_vertices=creature.vertices.astype(np.float32),
            joints=creature.joints.astype(np.float32), parents=creature.parents.astype(np.int64),
            weights=creature.weights.astype(np.float32), joint_rotations=anim.joint_rotations,
            root_translation=anim.root_translation, part_transforms=anim.part_transforms,
            joint_names=np.asarray(creature.joint_names, dtype="U32"),
        )


def generate_dataset(root, config: Optional[SyntheticConfig] = None) -> dict:
    """Write the synthetic dataset under ``root``; files already present are kept. Returns a summary dict.

    Summary keys: ``animal_sequences`` (written), ``animal_skipped``, ``identities``, ``body_plans``
    (plan -> sequences), ``human_sequences``, ``humans_skipped``, ``seconds``, ``root``.
    """
    from fourd.data.formats import MeshSequence, write_anime, write_dfaust

    cfg = config or SyntheticConfig()
    root = Path(root)
    t0 = time.perf_counter()
    summary = {"root": str(root), "animal_sequences": 0, "animal_skipped": 0, "identities": 0,
               "body_plans": {}, "human_sequences": 0, "humans_skipped": 0}
    manifest = {"config": dataclasses.asdict(cfg), "animals": [], "humans": []}
    if cfg.animals:
        for plan, k, ident in _identity_list(cfg):
            motions = _motion_list(cfg, plan, k)
            todo = []
            for slot, motion in enumerate(motions):
                seq = f"{ident}_{motion}"
                folder = root / "animals" / seq
                manifest["animals"].append({"sequence": seq, "identity": ident, "plan": plan, "motion": motion})
                if (folder / f"{seq}.anime").exists() and (folder / f"{seq}.rig.npz").exists():
                    summary["animal_skipped"] += 1
                else:
                    todo.append((slot, motion, seq, folder))
            summary["identities"] += 1
            if not todo:
                continue
            creature = build_creature(plan, [cfg.seed, 0, _plan_id(plan), k], cfg=cfg, name=ident)
            for slot, motion, seq, folder in todo:
                mrng = np.random.default_rng([cfg.seed, 1, _plan_id(plan), k, slot])
                frames = int(mrng.integers(cfg.min_frames, cfg.max_frames + 1))
                anim = animate(creature, motion, frames, mrng.integers(2**63), cfg=cfg)
                folder.mkdir(parents=True, exist_ok=True)
                write_anime(folder / f"{seq}.anime", MeshSequence(anim.vertices, creature.faces))
                _write_rig(folder / f"{seq}.rig.npz", creature, anim)
                summary["animal_sequences"] += 1
                summary["body_plans"][plan] = summary["body_plans"].get(plan, 0) + 1
    if cfg.humans and cfg.num_subjects > 0 and cfg.human_motions:
        path = root / "humans" / "registrations.hdf5"
        keys = [f"{s}_{m}" for s in HUMAN_SUBJECTS[: cfg.num_subjects] for m in cfg.human_motions]
        manifest["humans"] = keys
        if path.exists():
            summary["humans_skipped"] = len(keys)
        else:
            template = build_human_template(cfg=cfg)
            seqs = {}
            for si, subject in enumerate(HUMAN_SUBJECTS[: cfg.num_subjects]):
                body = human_subject(template, [cfg.seed, 3, si], name=subject)
                for motion in cfg.human_motions:
                    mi = HUMAN_MOTIONS.index(motion)
                    mrng = np.random.default_rng([cfg.seed, 4, si, mi])
                    frames = int(mrng.integers(cfg.human_min_frames, cfg.human_max_frames + 1))
                    anim = animate_human(body, motion, frames, mrng.integers(2**63), cfg=cfg)
                    seqs[f"{subject}_{motion}"] = MeshSequence(anim.vertices, template.faces)
            write_dfaust(path, seqs)
            summary["human_sequences"] = len(seqs)
    if cfg.write_manifest:
        from fourd.data.formats import atomic_path

        root.mkdir(parents=True, exist_ok=True)
        old = root / "synthetic.json"
        if old.exists():  # keep the other part's list when this run writes only animals or only humans
            try:
                previous = json.loads(old.read_text())
            except (OSError, ValueError):
                previous = {}
            for part, on in (("animals", cfg.animals), ("humans", cfg.humans)):
                if not on and part in previous:
                    manifest[part] = previous[part]
        with atomic_path(root / "synthetic.json") as tmp:
            tmp.write_text(json.dumps(manifest, indent=1, sort_keys=True))
    summary["seconds"] = round(time.perf_counter() - t0, 2)
    return summary


# ------------------------------------------------------------------------------------------------------- CLI
def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        low = text.lower()
        if low in ("true", "false"):
            return low == "true"
        return text


def main(argv: Optional[Sequence[str]] = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m fourd.data.synthetic", description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="dataset root to write into")
    ap.add_argument("--preset", default="quickstart", help="tiny | quickstart | dt4d")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-humans", action="store_true")
    ap.add_argument("--no-animals", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="SyntheticConfig field overrides")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        if "=" not in item:
            ap.error(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        overrides[key] = _parse_value(value)
    overrides.setdefault("seed", args.seed)
    if args.no_humans:
        overrides["humans"] = False
    if args.no_animals:
        overrides["animals"] = False
    cfg = SyntheticConfig.preset(args.preset, **overrides)
    summary = generate_dataset(args.out, cfg)
    print(json.dumps(summary, indent=1))
    return summary


if __name__ == "__main__":
    main()
