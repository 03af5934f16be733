"""Quaternions and rotation matrices.

Quaternions are ``(w, x, y, z)``, real part first. Every function that consumes a quaternion normalises
it first, so un-normalised network outputs can be passed straight in. Functions broadcast over any number
of leading dimensions (``...``).
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = [
    "normalize_quaternion",
    "quaternion_to_matrix",
    "matrix_to_quaternion",
    "quaternion_multiply",
    "quaternion_conjugate",
    "quaternion_to_axis_angle",
    "axis_angle_to_quaternion",
    "quaternion_apply",
]


def _check_last(name: str, x: Tensor, last: tuple[int, ...]) -> None:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    k = len(last)
    if x.ndim < k or tuple(x.shape[-k:]) != last:
        want = ", ".join(["..."] + [str(s) for s in last])
        raise ValueError(f"{name} must have shape ({want}), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise ValueError(f"{name} must be a floating-point tensor, got {x.dtype}")


def normalize_quaternion(q: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Unit quaternion ``q / |q|``.

    Args:
        q: (..., 4) float, (w, x, y, z).
        eps: lower bound on the norm (a zero quaternion stays finite).
    Returns:
        (..., 4) float.
    """
    _check_last("q", q, (4,))
    return q / q.norm(dim=-1, keepdim=True).clamp_min(eps)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """Rotation matrix of a quaternion (normalised first).

    Args:
        q: (..., 4) float, (w, x, y, z).
    Returns:
        (..., 3, 3) float with ``R @ v`` rotating column vector ``v``.
    """
    _check_last("q", q, (4,))
    w, x, y, z = normalize_quaternion(q).unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(matrix: Tensor) -> Tensor:
    """Unit quaternion of a rotation matrix, canonicalised to ``w >= 0``.

    Uses the numerically stable branch (largest of 4w², 4x², 4y², 4z²) per matrix.

    Args:
        matrix: (..., 3, 3) float rotation matrices.
    Returns:
        (..., 4) float, (w, x, y, z), unit norm, w >= 0.
    """
    _check_last("matrix", matrix, (3, 3))
    m = matrix
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 * (component squared) for w, x, y, z
    sq = torch.stack(
        [
            1 + m00 + m11 + m22,
            1 + m00 - m11 - m22,
            1 - m00 + m11 - m22,
            1 - m00 - m11 + m22,
        ],
        dim=-1,
    )
    # candidate quaternions, each scaled by 4 * (its pivot component); row i is pivot i
    cand = torch.stack(
        [
            torch.stack([sq[..., 0], m21 - m12, m02 - m20, m10 - m01], dim=-1),
            torch.stack([m21 - m12, sq[..., 1], m10 + m01, m02 + m20], dim=-1),
            torch.stack([m02 - m20, m10 + m01, sq[..., 2], m21 + m12], dim=-1),
            torch.stack([m10 - m01, m02 + m20, m21 + m12, sq[..., 3]], dim=-1),
        ],
        dim=-2,
    )  # (..., 4, 4)
    best = sq.argmax(dim=-1)  # (...)
    idx = best[..., None, None].expand(best.shape + (1, 4))
    q = torch.gather(cand, -2, idx).squeeze(-2)  # (..., 4)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.where(q[..., :1] < 0, -q, q)


def quaternion_multiply(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``). Not normalised.

    Args:
        a: (..., 4) float.
        b: (..., 4) float, broadcastable with ``a``.
    Returns:
        (..., 4) float.
    """
    _check_last("a", a, (4,))
    _check_last("b", b, (4,))
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def quaternion_conjugate(q: Tensor) -> Tensor:
    """Conjugate ``(w, -x, -y, -z)`` (the inverse for unit quaternions).

    Args:
        q: (..., 4) float.
    Returns:
        (..., 4) float.
    """
    _check_last("q", q, (4,))
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


def axis_angle_to_quaternion(axis_angle: Tensor) -> Tensor:
    """Unit quaternion of a rotation vector (axis times angle in radians).

    Args:
        axis_angle: (..., 3) float.
    Returns:
        (..., 4) float, (w, x, y, z); the zero vector gives the identity (1, 0, 0, 0).
    """
    _check_last("axis_angle", axis_angle, (3,))
    angle = axis_angle.norm(dim=-1, keepdim=True)
    half = 0.5 * angle
    small = angle < 1e-6
    # sin(angle/2)/angle, with its Taylor series near zero to keep gradients finite
    safe = torch.where(small, torch.ones_like(angle), angle)
    scale = torch.where(small, 0.5 - angle * angle / 48.0, torch.sin(half) / safe)
    return torch.cat([torch.cos(half), axis_angle * scale], dim=-1)


def quaternion_to_axis_angle(q: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Rotation vector (axis times angle, the angle in [0, pi]) of a quaternion; the inverse of
    `axis_angle_to_quaternion` for angles below pi.

    Args:
        q: (..., 4) float (w, x, y, z), normalised here; q and -q give the same vector.
        eps: below this sine of the half angle the rotation counts as the identity's neighbourhood (first order).
    Returns:
        (..., 3) float.
    """
    _check_last("q", q, (4,))
    q = normalize_quaternion(q)
    q = torch.where(q[..., :1] < 0, -q, q)  # w >= 0: the half angle in [0, pi / 2]
    sin_half = q[..., 1:].norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(sin_half, q[..., :1])
    # angle / sin(angle / 2), with its limit 2 near the identity
    scale = torch.where(sin_half < eps, torch.full_like(angle, 2.0), angle / sin_half.clamp_min(eps))
    return q[..., 1:] * scale


def quaternion_apply(q: Tensor, v: Tensor) -> Tensor:
    """Rotate vectors by quaternions (normalised first).

    Args:
        q: (..., 4) float.
        v: (..., 3) float, leading dims broadcastable with ``q``'s.
    Returns:
        (..., 3) float, ``R(q) v``.
    """
    _check_last("q", q, (4,))
    _check_last("v", v, (3,))
    q = normalize_quaternion(q)
    w, u = q[..., :1], q[..., 1:]
    uv = _cross(u, v)
    return v + 2.0 * (w * uv + _cross(u, uv))


def _cross(a: Tensor, b: Tensor) -> Tensor:
    a, b = torch.broadcast_tensors(a, b)
    return torch.linalg.cross(a, b, dim=-1)
