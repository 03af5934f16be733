"""Quaternion helpers (numpy, (w, x, y, z)), forward kinematics and linear blend skinning."""

from __future__ import annotations

from typing import Tuple

import numpy as np
import torch

from fourd.ops.rotations import quaternion_multiply, quaternion_to_matrix

# ------------------------------------------------------------------------------------------------ quaternions
def _quat_axis(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation by ``angle`` (...) radians about coordinate axis 0/1/2 as (..., 4) quaternions (w, x, y, z)."""
    angle = np.asarray(angle, dtype=np.float64)
    q = np.zeros(angle.shape + (4,))
    q[..., 0] = np.cos(angle / 2)
    q[..., 1 + axis] = np.sin(angle / 2)
    return q


def _tensor(x) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(x, dtype=np.float64))


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) float64 arrays (`fourd.ops.rotations.quaternion_multiply`)."""
    return quaternion_multiply(_tensor(a), _tensor(b)).numpy()


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) quaternions, normalised first, to (..., 3, 3) float64 rotation matrices
    (`fourd.ops.rotations.quaternion_to_matrix`)."""
    return quaternion_to_matrix(_tensor(q)).numpy()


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
