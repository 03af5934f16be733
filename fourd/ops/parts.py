"""Per-part summaries of a point sequence under soft part assignments (skinning weights).

With point tracks in correspondence over time, a part's motion is visible in two weighted moments per frame: the
weighted centroid ``p_k^t = sum_n W_nk X_n^t / sum_n W_nk`` (the part's translation) and the weighted
cross-covariance ``H_k^t = sum_n W_nk (X_n^t - p_k^t)(X_n^0 - p_k^0)^T / sum_n W_nk``, whose polar factor is the
part's best rotation (Kabsch). The skinning's part centres (Eq. 2) and the keyframe motion code
(`fourd.nn.motion.keyframes`) are built on them.
"""

from __future__ import annotations

import torch
from torch import Tensor

from fourd.ops.rotations import matrix_to_quaternion, quaternion_to_matrix
from fourd.ops.shapes import check_shape

__all__ = ["weighted_part_mean", "part_rigid_motion", "refine_part_motion", "nearest_rotation", "part_poses",
           "part_pose_distance", "pose_transforms"]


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


def part_rigid_motion(points: Tensor, weights: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Each part's best rigid motion from frame 0 to every frame (weighted Kabsch), as features.

    For part k and frame t, ``R_k^t`` minimises ``sum_n W_nk |R (X_n^0 - p_k^0) - (X_n^t - p_k^t)|^2`` over
    rotations (the polar factor of the cross-covariance, by SVD with the reflection removed), and
    ``d_k^t = p_k^t - p_k^0`` is the centroid's displacement. The features say nothing of where the part is or of
    its shape, only how it moves, so a motion seen on one body reads the same on another. Computed in float32 without gradient (an SVD of a degenerate part has no stable one); the skinning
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


def refine_part_motion(points: Tensor, weights: Tensor, motion: Tensor, *, sweeps: int, min_mass: float = 1e-3,
                       eps: float = 1e-8) -> Tensor:
    """Refine each part's rigid motion so that the *blend* of all parts fits the tracks, not each part alone.

    `part_rigid_motion` fits part k's motion to its own vertices, weighted by W_nk; but linear blend skinning moves
    vertex n by ``sum_k W_nk T_k(X_n^0)``, so where parts overlap (soft weights at every joint) each part's own
    best fit is not the best blend. This minimises the skinning error itself,

        E = sum_n | sum_k W_nk T_k(X_n^0) - X_n^t |^2,   T_k(x) = R_k (x - c_k) + c_k + d_k,

    over rotations R_k and displacements d_k, by block coordinate descent (as in skinning decomposition, SSDR):
    part by part, the others held fixed, T_k gets its exact minimiser, a weighted Kabsch of the residual targets
    q_n = X_n^t - sum_{j != k} W_nj T_j(X_n^0) against a_n X_n^0 with a_n = W_nk. E never increases. Frame 0 keeps
    the identity when the weights sum to one per point. Parts whose mean squared weight is below ``min_mass`` keep
    their motion (their fit would be decided by almost nothing). Each update reads only moments of the points
    (``sum_n W_nk X_n^t [X_n^0, 1]^T`` and ``sum_n W_nk W_nj [X_n^0, 1][X_n^0, 1]^T``, taken once), so a sweep costs
    nothing that grows with the point count. No gradient, float32, as `part_rigid_motion`.

    Args:
        points: (B, T, N, 3) float point tracks; frame 0 is the rest pose.
        weights: (B, N, K) float skinning weights of the points (rows summing to one).
        motion: (B, T, K, 12) float ``[d (3), vec(R) (9, row-major)]`` to start from (`part_rigid_motion`), about the
            centres c_k, the weighted centroids of frame 0.
        sweeps: passes over the K parts (0: ``motion`` unchanged).
        min_mass: parts with ``mean_n W_nk^2`` below this are left as they are.
        eps: lower bound on a part's total weight.
    Returns:
        (B, T, K, 12) float, the same layout.
    """
    sizes: dict = {}
    check_shape("points", points, ("B", "T", "N", 3), sizes, floating=True)
    check_shape("weights", weights, ("B", "N", "K"), sizes, floating=True)
    check_shape("motion", motion, ("B", "T", "K", 12), sizes, floating=True)
    if sweeps < 0:
        raise ValueError(f"sweeps must be >= 0, got {sweeps}")
    if sweeps == 0:
        return motion
    with torch.no_grad():
        x, w = points.float(), weights.float()
        b, t, n, _ = x.shape
        k_parts = w.shape[-1]
        rest = torch.cat([x[:, 0], torch.ones_like(x[:, 0, :, :1])], dim=-1)  # (B, N, 4): [X^0, 1]
        # Every sum over the points the updates need, taken once. With T_j(x) = A_j [x, 1] (A_j 3x4), laid out as
        # (B, T*3, 4K) with column (j, d), the residual moment of part k is S_k = sum_n W_nk q_n [X_n^0, 1]^T
        # = X_k - sum_{j != k} A_j M_jk, where X_k = sum_n W_nk X_n^t [X_n^0, 1]^T and
        # M_jk = sum_n W_nj W_nk [X_n^0, 1][X_n^0, 1]^T are blocks of two matrix products.
        lifted = (w[..., :, None] * rest[..., None, :]).reshape(b, n, k_parts * 4)  # W_nk [X_n^0, 1]: (B, N, 4K)
        data = x.transpose(2, 3).reshape(b, t * 3, n) @ lifted  # (B, T*3, 4K): the X_k side by side
        gram = lifted.transpose(1, 2) @ lifted  # (B, 4K, 4K): the M_jk
        mass = torch.diagonal(gram, dim1=1, dim2=2)[:, 3::4]  # sum_n W_nk^2: (B, K)
        p_bar = gram[:, 3::4].reshape(b, k_parts, k_parts, 4).diagonal(dim1=1, dim2=2).transpose(1, 2)[..., :3]
        p_bar = p_bar / mass.clamp_min(eps)[..., None]  # (B, K, 3): sum_n W_nk^2 X_n^0 / sum_n W_nk^2
        active = mass / n >= min_mass  # (B, K)
        centers = weighted_part_mean(x[:, :1], w, eps=eps)[:, 0]  # (B, K, 3)
        rot = motion[..., 3:].float().reshape(b, t, k_parts, 3, 3)
        shift = centers[:, None] + motion[..., :3].float() - torch.einsum("btkij,bkj->btki", rot, centers)
        # (B, T*3, 4K), a copy (the permuted layout is no view), so the updates below write into it in place
        affine = torch.cat([rot, shift[..., None]], dim=-1).permute(0, 1, 3, 2, 4).reshape(b, t * 3, k_parts * 4)
        for _ in range(sweeps):
            for k in range(k_parts):
                if not bool(active[:, k].any()):
                    continue
                cols = slice(4 * k, 4 * k + 4)
                own = affine[:, :, cols] @ gram[:, cols, cols]
                moment = (data[:, :, cols] - affine @ gram[:, :, cols] + own).reshape(b, t, 3, 4)  # S_k
                q_bar = moment[..., 3] / mass[:, k].clamp_min(eps)[:, None, None]  # (B, T, 3)
                # the weighted Kabsch of the residual targets q_n against a_n X_n^0, a_n = W_nk
                new_rot = nearest_rotation(moment[..., :3] - moment[..., 3:] * p_bar[:, None, k, None, :])
                new_shift = q_bar - torch.einsum("btij,bj->bti", new_rot, p_bar[:, k])
                new = torch.cat([new_rot, new_shift[..., None]], dim=-1).reshape(b, t * 3, 4)
                affine[:, :, cols] = torch.where(active[:, k, None, None], new, affine[:, :, cols])
        affine = affine.reshape(b, t, 3, k_parts, 4).transpose(2, 3)  # (B, T, K, 3, 4)
        rot = affine[..., :3]
        disp = affine[..., 3] + torch.einsum("btkij,bkj->btki", rot, centers) - centers[:, None]
        out = torch.cat([disp, rot.reshape(b, t, k_parts, 9)], dim=-1)
    return out.to(motion.dtype)


def part_poses(points: Tensor, weights: Tensor, *, sweeps: int = 0) -> Tensor:
    """Every part's rigid pose from frame 0 in every frame: its weighted Kabsch motion (`part_rigid_motion`),
    refitted to the blend by ``sweeps`` passes of `refine_part_motion` (0: each part's own fit). No gradient.

    Args:
        points: (B, T, N, 3) float point tracks; frame 0 is the rest pose.
        weights: (B, N, K) float skinning weights of the points (rows summing to one).
        sweeps: refitting passes.
    Returns:
        (B, T, K, 12) float ``[d (3), vec(R) (9, row-major)]``: the part moves ``x -> R (x - c_k) + c_k + d`` about
        its rest centre c_k (the weighted centroid of frame 0).
    """
    return refine_part_motion(points, weights, part_rigid_motion(points, weights), sweeps=sweeps)


def part_pose_distance(rest: Tensor, weights: Tensor, centers: Tensor, transforms: Tensor, poses: Tensor) -> Tensor:
    """How far each part's transform moves the rest points from where a reference pose of that part moves them,
    unblended and weighted by the skinning weights:

        mean over (B, T, N) of  sum_k W_nk | (R(q_k^t)(x_n - c_k) + t_k^t) - (P_k^t (x_n - c_k) + c_k + d_k^t) |

    0 exactly when every part with weight on a point has the reference pose. It teaches a learned motion code the
    closed-form poses (`part_poses`) part by part, where the correspondence loss reaches each part only through
    the blend.

    Args:
        rest: (B, N, 3) float rest points x.
        weights: (B, N, K) float skinning weights.
        centers: (B, K, 3) float part centres c_k.
        transforms: (B, T, K, 7) float ``[t, q]`` (unit quaternions, w first), as the motion codes return them.
        poses: (B, T, K, 12) float ``[d, vec(P)]`` (`part_poses`' layout).
    Returns:
        scalar.
    """
    sizes: dict = {}
    check_shape("rest", rest, ("B", "N", 3), sizes, floating=True)
    check_shape("weights", weights, ("B", "N", "K"), sizes, floating=True)
    check_shape("centers", centers, ("B", "K", 3), sizes, floating=True)
    check_shape("transforms", transforms, ("B", "T", "K", 7), sizes, floating=True)
    check_shape("poses", poses, ("B", "T", "K", 12), sizes, floating=True)
    b, t, k, _ = poses.shape
    local = rest[:, :, None] - centers[:, None]  # (B, N, K, 3)
    rot_pred = quaternion_to_matrix(transforms[..., 3:])  # (B, T, K, 3, 3)
    rot_ref = poses[..., 3:].reshape(b, t, k, 3, 3)
    # the two placements differ by (R - P)(x - c) + (t - c - d)
    shift = transforms[..., :3] - centers[:, None] - poses[..., :3]  # (B, T, K, 3)
    diff = torch.einsum("btkij,bnkj->btnki", rot_pred - rot_ref, local) + shift[:, :, None]  # (B, T, N, K, 3)
    return (diff.norm(dim=-1) * weights[:, None]).sum(-1).mean()


def pose_transforms(poses: Tensor, centers: Tensor) -> Tensor:
    """Part poses as the motion codes' transforms: ``[c_k + d, q(P)]``, so that skinning with them moves each part
    as its pose does (``x -> P (x - c_k) + c_k + d``). Differentiable in ``centers``.

    Args:
        poses: (B, T, K, 12) float ``[d, vec(P)]`` (`part_poses`' layout).
        centers: (B, K, 3) float rest centres c_k.
    Returns:
        (B, T, K, 7) float ``[t, q]`` with unit quaternions, w first.
    """
    sizes: dict = {}
    check_shape("poses", poses, ("B", "T", "K", 12), sizes, floating=True)
    check_shape("centers", centers, ("B", "K", 3), sizes, floating=True)
    b, t, k, _ = poses.shape
    quat = matrix_to_quaternion(poses[..., 3:].reshape(b, t, k, 3, 3))
    return torch.cat([centers[:, None] + poses[..., :3], quat], dim=-1)
