"""Per-part summaries of a point sequence under soft part assignments (skinning weights).

Used by the deformation representation's motion encoder (``motion_pooling: parts``): with point tracks in
correspondence over time, a part's motion is visible in two weighted moments per frame,

* the weighted centroid ``p_k^t = sum_n W_nk X_n^t / sum_n W_nk`` (the part's translation), and
* the weighted cross-covariance ``H_k^t = sum_n W_nk (X_n^t - p_k^t)(X_n^0 - p_k^0)^T / sum_n W_nk``, divided
  by the trace of the rest covariance ``H_k^0`` so that it does not scale with the part's size. For a part
  that moves rigidly by R, ``H_k^t = R H_k^0`` (its polar factor is the Kabsch rotation).
"""

from __future__ import annotations

import torch
from torch import Tensor

from fourd.ops.shapes import check_shape

__all__ = ["weighted_part_mean", "part_motion_statistics", "part_rigid_motion", "nearest_rotation"]


def weighted_part_mean(values: Tensor, weights: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Per-part weighted mean of per-point values.

    Args:
        values: (B, T, N, C) float.
        weights: (B, N, K) float, non-negative.
        eps: lower bound on a part's total weight.
    Returns:
        (B, T, K, C) float: ``sum_n W_nk values_n / sum_n W_nk``.
    """
    sizes: dict = {}
    check_shape("values", values, ("B", "T", "N", "C"), sizes, floating=True)
    check_shape("weights", weights, ("B", "N", "K"), sizes, floating=True)
    mass = weights.sum(dim=1).clamp_min(eps)  # (B, K)
    return torch.einsum("bnk,btnc->btkc", weights, values) / mass[:, None, :, None]


def _centroid_and_cross(points: Tensor, weights: Tensor, eps: float) -> tuple[Tensor, Tensor]:
    """Weighted centroids p_k^t (B, T, K, 3) and cross-covariances sum_n W (X^t - p^t)(X^0 - p^0)^T / mass
    (B, T, K, 3, 3) of checked points (B, T, N, 3) and weights (B, N, K)."""
    b, t, n, _ = points.shape
    centroid = weighted_part_mean(points, weights, eps=eps)  # (B, T, K, 3)
    # the weighted mean of X^t (X^0)^T minus p^t (p^0)^T
    outer = (points[..., :, None] * points[:, :1, :, None, :]).reshape(b, t, n, 9)  # (B, T, N, 9)
    second = weighted_part_mean(outer, weights, eps=eps).reshape(b, t, -1, 3, 3)  # (B, T, K, 3, 3)
    return centroid, second - centroid[..., :, None] * centroid[:, :1, :, None, :]


def nearest_rotation(matrix: Tensor) -> Tensor:
    """The rotation nearest to each 3x3 matrix (..., 3, 3) in the Frobenius norm: ``U diag(1, 1, det) V^T`` from its
    SVD ``U S V^T``, with the reflection removed (for a cross-covariance ``sum b a^T``, the R that best maps the a's
    onto the b's: Kabsch)."""
    u, _, vh = torch.linalg.svd(matrix)
    fix = torch.ones_like(matrix[..., 0])  # (..., 3)
    fix[..., 2] = torch.where(torch.linalg.det(u @ vh) < 0, -1.0, 1.0)
    return (u * fix[..., None, :]) @ vh


def part_motion_statistics(points: Tensor, weights: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Centroid and normalised cross-covariance of every part in every frame (see the module docstring).

    Args:
        points: (B, T, N, 3) float point tracks; frame 0 is the reference.
        weights: (B, N, K) float soft assignments of the points to K parts.
        eps: lower bound on a part's total weight and on the rest covariance's trace.
    Returns:
        (B, T, K, 12) float: ``[p_k^t (3), vec(H_k^t / tr H_k^0) (9, row-major)]``.
    """
    sizes: dict = {}
    check_shape("points", points, ("B", "T", "N", 3), sizes, floating=True)
    check_shape("weights", weights, ("B", "N", "K"), sizes, floating=True)
    b, t = points.shape[:2]
    centroid, cross = _centroid_and_cross(points, weights, eps)
    scale = torch.diagonal(cross[:, 0], dim1=-2, dim2=-1).sum(-1).clamp_min(eps)  # (B, K) = tr H^0
    cross = cross / scale[:, None, :, None, None]
    return torch.cat([centroid, cross.reshape(b, t, -1, 9)], dim=-1)


def part_rigid_motion(points: Tensor, weights: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Each part's best rigid motion from frame 0 to every frame (weighted Kabsch), as features.

    For part k and frame t, ``R_k^t`` minimises ``sum_n W_nk |R (X_n^0 - p_k^0) - (X_n^t - p_k^t)|^2`` over
    rotations (the polar factor of the cross-covariance, by SVD with the reflection removed), and
    ``d_k^t = p_k^t - p_k^0`` is the centroid's displacement. Unlike `part_motion_statistics` the features say
    nothing of where the part is or of its shape, only how it moves, so a motion seen on one body reads the same on
    another. Computed in float32 without gradient (an SVD of a degenerate part has no stable one); the skinning
    weights still learn through the skinning.

    Args:
        points: (B, T, N, 3) float point tracks; frame 0 is the reference.
        weights: (B, N, K) float soft assignments of the points to K parts.
        eps: lower bound on a part's total weight.
    Returns:
        (B, T, K, 12) float: ``[d_k^t (3), vec(R_k^t) (9, row-major)]``; frame 0 gives zeros and the identity.
    """
    sizes: dict = {}
    check_shape("points", points, ("B", "T", "N", 3), sizes, floating=True)
    check_shape("weights", weights, ("B", "N", "K"), sizes, floating=True)
    with torch.no_grad():
        b, t = points.shape[:2]
        centroid, cross = _centroid_and_cross(points.float(), weights.float(), eps)
        rot = nearest_rotation(cross)  # (B, T, K, 3, 3)
        out = torch.cat([centroid - centroid[:, :1], rot.reshape(b, t, -1, 9)], dim=-1)
    return out.to(points.dtype)
