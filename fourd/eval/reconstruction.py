"""Reconstruction metrics of the paper's Table 2 (completion; Occupancy Flow / CaDeX protocol), per frame and averaged
over frames:

* IoU of the predicted mesh's inside (generalised winding number > 0.5) with ground-truth occupancy of uniform query
  points (:func:`iou_from_mesh`; :func:`box_iou` estimates the same volume ratio with points concentrated around the
  ground truth);
* Chamfer-L1 = (accuracy + completeness) / 2 with unsquared nearest-neighbour distances between surface samples
  (100,000 points per mesh by default) (:func:`chamfer_l1`);
* correspondence error = mean L2 distance between predicted vertex tracks and the ground-truth tracks of their
  nearest ground-truth surface points at frame 0 (:func:`correspondence_error`).

The SDF stage's validation meshes and the stage-1 quality measurement (`fourd.eval.stage1_quality`) use them too.
"""

from __future__ import annotations

from typing import Callable, Optional

import numpy as np

from fourd.ops.mesh_sdf import interpolate_surface, sample_surface, winding_number

__all__ = ["iou_from_mesh", "box_iou", "box_iou_from_meshes", "chamfer_l1", "correspondence_error",
           "completion_metrics"]


def iou_from_mesh(vertices: np.ndarray, faces: np.ndarray, points: np.ndarray, occupancy: np.ndarray) -> float:
    """IoU of the mesh's inside with ground-truth occupancy.

    A point is predicted inside when its generalised winding number w.r.t. the mesh exceeds 0.5.

    Args:
        vertices: (N, 3) float mesh vertices.
        faces: (F, 3) int triangles.
        points: (Q, 3) float query points (uniform in the bounding volume in the O-Flow protocol).
        occupancy: (Q,) bool ground-truth inside flags.

    Returns:
        ``|pred & gt| / |pred | gt|``; 1.0 when both are empty.
    """
    p = np.asarray(points)
    occ = np.asarray(occupancy)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"points must be (Q, 3), got {p.shape}")
    if occ.shape != (p.shape[0],):
        raise ValueError(f"occupancy must be (Q,) = ({p.shape[0]},), got {occ.shape}")
    pred = winding_number(vertices, faces, p) > 0.5
    gt = occ.astype(bool)
    union = np.logical_or(pred, gt).sum()
    if union == 0:
        return 1.0
    return float(np.logical_and(pred, gt).sum() / union)


def box_iou(pred_inside: Callable[[np.ndarray], np.ndarray], gt_vertices: np.ndarray, gt_faces: np.ndarray, *,
            num_points: int = 100_000, margin: float = 0.05, bounds: tuple[float, float] = (-0.5, 0.5),
            rng: Optional[np.random.Generator] = None) -> float:
    """Volumetric IoU of a predicted inside (``pred_inside(points (P, 3) float64) -> (P,) bool``) and a mesh's inside
    (generalised winding number > 0.5) within the cube ``bounds``, estimated with points concentrated where the
    ground truth is.

    The same quantity as :func:`iou_from_mesh` on points uniform in the cube, with far less variance for a shape
    that fills a small part of the cube (a snake in a unit cube holds a few of 4,096 uniform points): half of
    ``num_points`` are uniform in the ground truth's bounding box grown by ``margin`` (clipped to the cube), half
    uniform in the cube, of which only those outside that box count (the ground truth is empty there). Each
    volume is the box's volume times its inside share plus the cube's outside estimate.

    Args:
        pred_inside: the prediction's inside test (a mesh's winding number, or a field's sign).
        gt_vertices, gt_faces: (M, 3) float, (G, 3) int ground-truth mesh.
        num_points: points per estimate (half in the box, half in the cube).
        margin: growth of the ground truth's bounding box on every side.
        bounds: the cube.
        rng: random generator (None: seeded 0).
    Returns:
        ``|pred & gt| / |pred | gt|``; 1.0 when both are empty.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    gv = np.asarray(gt_vertices, dtype=np.float64)
    if gv.ndim != 2 or gv.shape[1] != 3 or len(gv) == 0:
        raise ValueError(f"gt_vertices must be (M, 3) with M > 0, got {gv.shape}")
    lo_c, hi_c = float(bounds[0]), float(bounds[1])
    lo = np.clip(gv.min(0) - margin, lo_c, hi_c)
    hi = np.clip(gv.max(0) + margin, lo_c, hi_c)
    half = max(int(num_points) // 2, 1)
    box = rng.uniform(lo, hi, size=(half, 3))
    cube = rng.uniform(lo_c, hi_c, size=(half, 3))
    cube = cube[~np.all((cube >= lo) & (cube <= hi), axis=1)]

    def inside(p):
        return np.zeros(0, bool) if len(p) == 0 else np.asarray(pred_inside(p), dtype=bool)

    box_gt = winding_number(gv, gt_faces, box) > 0.5
    box_pred, cube_pred = inside(box), inside(cube)
    v_box, v_cube = float(np.prod(hi - lo)), (hi_c - lo_c) ** 3
    inter = v_box * np.mean(box_gt & box_pred)
    union = v_box * np.mean(box_gt | box_pred) + v_cube * cube_pred.sum() / half
    return 1.0 if union == 0 else float(inter / union)


def box_iou_from_meshes(pred_vertices: np.ndarray, pred_faces: np.ndarray, gt_vertices: np.ndarray,
                        gt_faces: np.ndarray, **kwargs) -> float:
    """:func:`box_iou` of a predicted mesh (vertices (N, 3) float, faces (F, 3) int; F = 0 is empty) against the
    ground-truth mesh; ``kwargs`` as :func:`box_iou`."""
    if len(pred_faces) == 0:
        return box_iou(lambda p: np.zeros(len(p), bool), gt_vertices, gt_faces, **kwargs)
    return box_iou(lambda p: winding_number(pred_vertices, pred_faces, p) > 0.5, gt_vertices, gt_faces, **kwargs)


def chamfer_l1(pred_points: np.ndarray, gt_points: np.ndarray) -> float:
    """Chamfer-L1 of Occupancy Flow: ``(accuracy + completeness) / 2`` with unsquared distances.

    accuracy = mean over predicted points of the distance to the nearest ground-truth point;
    completeness = mean over ground-truth points of the distance to the nearest predicted point.

    Args:
        pred_points: (P, 3) float points sampled on the predicted surface.
        gt_points: (Q, 3) float points sampled on the ground-truth surface.
    """
    from scipy.spatial import cKDTree

    a = np.asarray(pred_points, dtype=np.float64)
    b = np.asarray(gt_points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"pred_points must be (P, 3) with P > 0, got {a.shape}")
    if b.ndim != 2 or b.shape[1] != 3 or len(b) == 0:
        raise ValueError(f"gt_points must be (Q, 3) with Q > 0, got {b.shape}")
    accuracy = cKDTree(b).query(a, k=1)[0].mean()
    completeness = cKDTree(a).query(b, k=1)[0].mean()
    return float(0.5 * (accuracy + completeness))


def _barycentric(points: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Barycentric coordinates (P, 3) of points (P, 3) projected into triangles tri (P, 3, 3)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    v0, v1, v2 = b - a, c - a, points - a
    d00 = np.einsum("pi,pi->p", v0, v0)
    d01 = np.einsum("pi,pi->p", v0, v1)
    d11 = np.einsum("pi,pi->p", v1, v1)
    d20 = np.einsum("pi,pi->p", v2, v0)
    d21 = np.einsum("pi,pi->p", v2, v1)
    denom = d00 * d11 - d01 * d01
    ok = np.abs(denom) > 1e-30
    safe = np.where(ok, denom, 1.0)
    v = np.where(ok, (d11 * d20 - d01 * d21) / safe, 0.0)
    w = np.where(ok, (d00 * d21 - d01 * d20) / safe, 0.0)
    return np.stack([1.0 - v - w, v, w], axis=-1)


def correspondence_error(
    pred_tracks: np.ndarray, gt_vertices: np.ndarray, gt_faces: Optional[np.ndarray] = None
) -> np.ndarray:
    """Per-frame correspondence (track) error.

    Each predicted vertex is matched once, at frame 0, to its nearest ground-truth surface point: with
    ``gt_faces`` the closest point on the ground-truth triangle mesh, stored as a face index and barycentric
    weights and carried to every frame with the ground-truth motion; without faces, the nearest ground-truth
    vertex. The error at frame t is the mean L2 distance between the predicted vertex positions and their
    matched ground-truth points at frame t (0 at frame 0 only when the prediction lies on the surface).

    Args:
        pred_tracks: (T, N, 3) float predicted vertex positions over time (fixed topology).
        gt_vertices: (T, M, 3) float ground-truth vertex positions, same T.
        gt_faces: optional (F, 3) int ground-truth triangles.

    Returns:
        (T,) float64 array; its mean is the correspondence error of Table 2.
    """
    pred = np.asarray(pred_tracks, dtype=np.float64)
    gt = np.asarray(gt_vertices, dtype=np.float64)
    if pred.ndim != 3 or pred.shape[-1] != 3 or pred.shape[1] == 0:
        raise ValueError(f"pred_tracks must be (T, N, 3) with N > 0, got {pred.shape}")
    if gt.ndim != 3 or gt.shape[-1] != 3 or gt.shape[0] != pred.shape[0] or gt.shape[1] == 0:
        raise ValueError(f"gt_vertices must be (T, M, 3) with T = {pred.shape[0]}, got {gt.shape}")
    if gt_faces is None:
        from scipy.spatial import cKDTree

        idx = cKDTree(gt[0]).query(pred[0], k=1)[1]
        matched = gt[:, idx]  # (T, N, 3)
    else:
        import igl

        f = np.ascontiguousarray(gt_faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"gt_faces must be (F, 3) with F > 0, got {f.shape}")
        _, face_index, closest = igl.point_mesh_squared_distance(
            np.ascontiguousarray(pred[0]), np.ascontiguousarray(gt[0]), f
        )
        face_index = np.asarray(face_index, dtype=np.int64).reshape(-1)
        bary = _barycentric(np.asarray(closest), gt[0][f[face_index]])
        matched = interpolate_surface(gt, f, face_index, bary)  # (T, N, 3)
    return np.linalg.norm(pred - matched, axis=-1).mean(axis=1)


def completion_metrics(
    pred,
    gt,
    occupancy_points: np.ndarray,
    occupancy: np.ndarray,
    *,
    num_surface_points: int = 100_000,
    rng: Optional[np.random.Generator] = None,
) -> dict:
    """Table 2 metrics of a predicted sequence against the ground truth, per frame and averaged.

    Args:
        pred: predicted ``MeshSequence`` (vertices (T, N, 3), faces (F, 3)); fixed topology.
        gt: ground-truth ``MeshSequence`` (vertices (T, M, 3), faces (G, 3)), same T.
        occupancy_points: (T, Q, 3) float uniform query points per frame.
        occupancy: (T, Q) bool ground-truth occupancy of those points.
        num_surface_points: points sampled on each mesh per frame for Chamfer-L1.
        rng: numpy generator for the surface sampling (default: seeded with 0).

    Returns:
        dict with the frame means ``iou``, ``chamfer_l1``, ``correspondence`` (floats) and the per-frame
        lists ``iou_per_frame``, ``chamfer_l1_per_frame``, ``correspondence_per_frame``.
    """
    rng = np.random.default_rng(0) if rng is None else rng
    pv = np.asarray(pred.vertices)
    gv = np.asarray(gt.vertices)
    T = pv.shape[0]
    if gv.shape[0] != T:
        raise ValueError(f"pred has {T} frames but gt has {gv.shape[0]}")
    qp = np.asarray(occupancy_points)
    occ = np.asarray(occupancy)
    if qp.ndim != 3 or qp.shape[0] != T or qp.shape[-1] != 3:
        raise ValueError(f"occupancy_points must be (T, Q, 3) with T = {T}, got {qp.shape}")
    if occ.shape != qp.shape[:2]:
        raise ValueError(f"occupancy must be (T, Q) = {qp.shape[:2]}, got {occ.shape}")
    ious, cds = [], []
    for t in range(T):
        ious.append(iou_from_mesh(pv[t], pred.faces, qp[t], occ[t]))
        pf, pb = sample_surface(pv[t], pred.faces, num_surface_points, rng)
        gf, gb = sample_surface(gv[t], gt.faces, num_surface_points, rng)
        cds.append(
            chamfer_l1(
                interpolate_surface(pv[t].astype(np.float64), pred.faces, pf, pb),
                interpolate_surface(gv[t].astype(np.float64), gt.faces, gf, gb),
            )
        )
    corr = correspondence_error(pv, gv, gt.faces).tolist()
    return {
        "iou": float(np.mean(ious)),
        "chamfer_l1": float(np.mean(cds)),
        "correspondence": float(np.mean(corr)),
        "iou_per_frame": ious,
        "chamfer_l1_per_frame": cds,
        "correspondence_per_frame": corr,
    }
