"""Posed sequences: per-frame joint angles and root path to vertices and ground-truth rig motion (FK + LBS)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np

from fourd.data.synthetic.kinematics import (
    _euler_quat,
    _matrix_to_quat,
    _quat_axis,
    _quat_mul,
    forward_kinematics,
    skin_vertices,
)
from fourd.data.synthetic.rig import Creature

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
