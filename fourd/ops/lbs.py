"""Skinning: move vertices by K per-part rigid transforms blended with per-vertex weights.

A part transform is the 7-vector ``[tx, ty, tz, qw, qx, qy, qz]``; part k maps
``x -> R(q_k) (x - c_k) + t_k`` for its centre ``c_k``. The identity motion is therefore ``t_k = c_k``,
``q_k = (1, 0, 0, 0)``.

``linear_blend_skinning`` is the paper's Eq. 3, ``V^t_n = sum_k W_{k,n} (R_k (V^0_n - c_k) + t_k)``.
Weights are used as given (not renormalised): with rows that sum to one, the identity motion returns the
input. ``dual_quaternion_skinning`` (Kavan et al. 2008) is the alternative the paper names as future work;
it avoids LBS's candy-wrapper collapse under twists.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fourd.ops.rotations import quaternion_conjugate, quaternion_multiply, quaternion_to_matrix
from fourd.ops.shapes import check_shape

__all__ = [
    "transforms_to_affine",
    "linear_blend_skinning",
    "dual_quaternion_skinning",
    "skin",
    "SKINNING_METHODS",
]

SKINNING_METHODS = ("lbs", "dqs")


def _check(name: str, x: Tensor, dims: tuple, sizes: dict) -> None:
    check_shape(name, x, dims, sizes, floating=True)


def _check_skin_args(vertices, weights, centers, transforms) -> dict:
    sizes: dict = {}
    _check("vertices", vertices, ("B", "N", 3), sizes)
    _check("weights", weights, ("B", "N", "K"), sizes)
    _check("centers", centers, ("B", "K", 3), sizes)
    _check("transforms", transforms, ("B", "T", "K", 7), sizes)
    return sizes


def transforms_to_affine(centers: Tensor, transforms: Tensor) -> Tensor:
    """Per-part 3x4 affine matrices ``[R | t - R c]`` so that ``A @ [x; 1] = R (x - c) + t``.

    Args:
        centers: (B, K, 3) float part centres.
        transforms: (B, T, K, 7) float ``[t, q]`` (q normalised here).
    Returns:
        (B, T, K, 3, 4) float.
    """
    sizes: dict = {}
    _check("centers", centers, ("B", "K", 3), sizes)
    _check("transforms", transforms, ("B", "T", "K", 7), sizes)
    rot = quaternion_to_matrix(transforms[..., 3:])  # (B, T, K, 3, 3)
    offset = transforms[..., :3] - (rot @ centers[:, None, :, :, None]).squeeze(-1)  # (B, T, K, 3)
    return torch.cat([rot, offset[..., None]], dim=-1)


def linear_blend_skinning(vertices: Tensor, weights: Tensor, centers: Tensor, transforms: Tensor) -> Tensor:
    """Linear blend skinning, the paper's Eq. 3.

    Blends the K affine matrices per vertex ((B, T, N, 12) intermediate), never materialising a
    (B, T, N, K, 3) or larger tensor.

    Args:
        vertices: (B, N, 3) float rest (frame-0) vertices V^0.
        weights: (B, N, K) float skinning weights (rows normally sum to one; used as given).
        centers: (B, K, 3) float part centres c_k.
        transforms: (B, T, K, 7) float ``[t, q]`` per frame and part.
    Returns:
        (B, T, N, 3) float deformed vertices.
    """
    _check_skin_args(vertices, weights, centers, transforms)
    affine = transforms_to_affine(centers, transforms)  # (B, T, K, 3, 4)
    b, t, k = affine.shape[:3]
    blended = torch.einsum("bnk,btkj->btnj", weights, affine.reshape(b, t, k, 12))  # (B, T, N, 12)
    blended = blended.reshape(blended.shape[:3] + (3, 4))  # (B, T, N, 3, 4)
    rot, offset = blended[..., :3], blended[..., 3]
    return torch.einsum("btnij,bnj->btni", rot, vertices) + offset  # (B, T, N, 3)


def dual_quaternion_skinning(
    vertices: Tensor, weights: Tensor, centers: Tensor, transforms: Tensor, *, eps: float = 1e-8
) -> Tensor:
    """Dual quaternion skinning with per-vertex sign alignment to the vertex's heaviest part.

    Each part's rigid map ``x -> R (x - c) + t`` is written as the unit dual quaternion
    ``(q, 0.5 (0, t - R c) q)``; per vertex the part dual quaternions are blended with the weights, each
    flipped to the hemisphere of the pivot part (largest weight), normalised, and applied.

    Args:
        vertices: (B, N, 3) float rest vertices.
        weights: (B, N, K) float skinning weights.
        centers: (B, K, 3) float part centres.
        transforms: (B, T, K, 7) float ``[t, q]``.
        eps: lower bound on the blended real-part norm.
    Returns:
        (B, T, N, 3) float deformed vertices. Intermediate memory is (B, T, N, K) for the signed weights.
    """
    _check_skin_args(vertices, weights, centers, transforms)
    q = transforms[..., 3:]
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)  # (B, T, K, 4)
    rot = quaternion_to_matrix(q)
    trans = transforms[..., :3] - (rot @ centers[:, None, :, :, None]).squeeze(-1)  # (B, T, K, 3)
    pure = torch.cat([torch.zeros_like(trans[..., :1]), trans], dim=-1)
    dual = 0.5 * quaternion_multiply(pure, q)  # (B, T, K, 4)
    dq = torch.cat([q, dual], dim=-1)  # (B, T, K, 8)

    pivot = weights.argmax(dim=-1)  # (B, N)
    dots = torch.einsum("btkd,btjd->btkj", q, q)  # (B, T, K_pivot, K)
    b, t, k = q.shape[:3]
    n = vertices.shape[1]
    idx = pivot[:, None, :, None].expand(b, t, n, k)
    signs = torch.where(torch.gather(dots, 2, idx) < 0, -1.0, 1.0).to(weights.dtype)  # (B, T, N, K)
    blended = torch.matmul(weights[:, None] * signs, dq)  # (B, T, N, 8)

    real, dual = blended[..., :4], blended[..., 4:]
    norm = real.norm(dim=-1, keepdim=True).clamp_min(eps)
    real, dual = real / norm, dual / norm
    translation = 2.0 * quaternion_multiply(dual, quaternion_conjugate(real))[..., 1:]  # (B, T, N, 3)
    rot_v = quaternion_to_matrix(real)  # (B, T, N, 3, 3)
    return (rot_v @ vertices[:, None, :, :, None]).squeeze(-1) + translation


def skin(
    vertices: Tensor, weights: Tensor, centers: Tensor, transforms: Tensor, *, method: str = "lbs"
) -> Tensor:
    """Dispatch to ``linear_blend_skinning`` (``"lbs"``) or ``dual_quaternion_skinning`` (``"dqs"``).

    Args and return as in ``linear_blend_skinning``: vertices (B, N, 3), weights (B, N, K),
    centers (B, K, 3), transforms (B, T, K, 7) -> (B, T, N, 3).
    """
    if method == "lbs":
        return linear_blend_skinning(vertices, weights, centers, transforms)
    if method == "dqs":
        return dual_quaternion_skinning(vertices, weights, centers, transforms)
    raise ValueError(f"method must be one of {SKINNING_METHODS}, got {method!r}")
