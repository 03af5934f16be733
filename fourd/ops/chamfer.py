"""Exact PointFlow Chamfer distances of many cloud pairs on the CPU: kd-ordered leaves, pruned dense blocks.

``CD(x, y) = mean_i min_j |x_i - y_j|^2 + mean_j min_i |x_i - y_j|^2``, computed exactly (the same float
operations as a brute-force loop, only fewer of them).

Each cloud is prepared once (:func:`prepare_clouds`): its points are reordered by a balanced kd split (median
of the widest axis, down to leaves of at most ``leaf`` points) and every leaf gets its axis-aligned box. For
a directed term x -> y, each leaf of x is compared, as one dense ``L x L`` block, first with the y leaf whose
box centre is nearest, then with every other y leaf whose box-to-box squared distance does not exceed the
largest current nearest distance in the x leaf; the others cannot hold a nearest neighbour of any of its
points. The box bound is computed with the same rounded operations as the distances themselves, so the
pruning is exact in floating point too (float subtraction, squaring and addition are monotone).

Prepared clouds are queried by many pairs, which is where this pays: in the generation metrics every cloud
meets every cloud of the other set. Compiled with numba; the pairs run in parallel (``numba.set_num_threads``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

__all__ = ["KdClouds", "prepare_clouds", "chamfer_pairs"]

DEFAULT_LEAF = 32  # measured fastest of 8/16/32/64 for 2,048-point clouds (benchmarks/chamfer_prototypes.py)


class KdClouds(NamedTuple):
    """C prepared clouds of P points each (see :func:`prepare_clouds`).

    ``points`` (C, 3, P') kd-ordered coordinates (structure of arrays), P' = ``leaves * leaf_size`` >= P;
    ``weights`` (C, P') float64, 1 for a real point and 0 for a padding copy; ``lo``, ``hi`` (C, 3, leaves)
    leaf boxes; ``leaf_size`` points per leaf; ``num_points`` P.
    """

    points: np.ndarray
    weights: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    leaf_size: int
    num_points: int


def prepare_clouds(clouds, *, leaf: int = DEFAULT_LEAF) -> KdClouds:
    """Reorder C clouds of P points by a balanced kd split into leaves of at most ``leaf`` points.

    Args:
        clouds: (C, P, 3) float32 or float64 array, finite, P >= 1; the dtype is kept.
        leaf: largest leaf size.

    Returns:
        `KdClouds`. The number of leaves is a power of two; clouds whose P is not a multiple of the leaf size
        are padded with copies of their first point (weight 0, so no mean counts them; a duplicate never
        changes a minimum).
    """
    c = np.asarray(clouds)
    if c.ndim != 3 or c.shape[-1] != 3:
        raise ValueError(f"clouds must be (C, P, 3), got shape {c.shape}")
    if c.dtype not in (np.float32, np.float64):
        c = c.astype(np.float32)
    if c.shape[1] < 1:
        raise ValueError(f"clouds need at least one point, got shape {c.shape}")
    if leaf < 1:
        raise ValueError(f"leaf must be >= 1, got {leaf}")
    if not np.isfinite(c).all():
        raise ValueError("clouds hold non-finite coordinates (NaN or inf)")
    C, P, _ = c.shape
    leaves = 1
    while leaves * leaf < P:
        leaves *= 2
    L = -(-P // leaves)
    padded = leaves * L
    w = np.ones((C, padded))
    if padded > P:
        c = np.concatenate([c, np.repeat(c[:, :1], padded - P, axis=1)], axis=1)
        w[:, P:] = 0.0
    order = np.broadcast_to(np.arange(padded), (C, padded))
    nodes = 1
    while nodes < leaves:  # split every node at the median of its widest axis
        a = c.reshape(C, nodes, -1, 3)
        axis = (a.max(axis=2) - a.min(axis=2)).argmax(axis=-1)  # (C, nodes)
        key = np.take_along_axis(a, axis[:, :, None, None], axis=3)[..., 0]  # (C, nodes, m)
        o = np.argsort(key, axis=2, kind="stable")
        c = np.take_along_axis(a, o[..., None], axis=2).reshape(C, padded, 3)
        order = np.take_along_axis(order.reshape(C, nodes, -1), o, axis=2).reshape(C, padded)
        nodes *= 2
    w = np.take_along_axis(w, order, axis=1)
    blocks = c.reshape(C, leaves, L, 3)
    lo = np.ascontiguousarray(blocks.min(axis=2).transpose(0, 2, 1))  # (C, 3, leaves)
    hi = np.ascontiguousarray(blocks.max(axis=2).transpose(0, 2, 1))
    points = np.ascontiguousarray(c.transpose(0, 2, 1))  # (C, 3, P')
    return KdClouds(points, np.ascontiguousarray(w), lo, hi, L, P)


@njit(boundscheck=False, cache=True)
def _directed_sum(xp, xw, xlo, xhi, lx, yp, ylo, yhi, ly):
    """sum_i w_i min_j |x_i - y_j|^2 for one prepared pair (x: points (3, P'), y: points (3, Q'))."""
    nx = xlo.shape[1]
    ny = ylo.shape[1]
    zero = xp.dtype.type(0)
    lb = np.empty(ny, xp.dtype)
    cen = np.empty(ny, xp.dtype)
    best = np.empty(lx, xp.dtype)
    total = 0.0
    for i in range(nx):
        a0, a1, a2 = xlo[0, i], xlo[1, i], xlo[2, i]
        b0, b1, b2 = xhi[0, i], xhi[1, i], xhi[2, i]
        for j in range(ny):  # box-to-box squared distance, and the distance of the box centres (x4)
            g0 = max(ylo[0, j] - b0, a0 - yhi[0, j], zero)
            g1 = max(ylo[1, j] - b1, a1 - yhi[1, j], zero)
            g2 = max(ylo[2, j] - b2, a2 - yhi[2, j], zero)
            lb[j] = g0 * g0 + g1 * g1 + g2 * g2
            e0 = (ylo[0, j] + yhi[0, j]) - (a0 + b0)
            e1 = (ylo[1, j] + yhi[1, j]) - (a1 + b1)
            e2 = (ylo[2, j] + yhi[2, j]) - (a2 + b2)
            cen[j] = e0 * e0 + e1 * e1 + e2 * e2
        first = np.argmin(cen)
        p0 = i * lx
        x0, x1, x2 = xp[0, p0 : p0 + lx], xp[1, p0 : p0 + lx], xp[2, p0 : p0 + lx]  # contiguous views
        for p in range(lx):
            best[p] = np.inf
        bound = np.inf
        for step in range(ny):
            if step == 0:
                j = first
            else:
                j = step - 1 if step - 1 < first else step
                if lb[j] > bound:
                    continue  # no point of leaf j is nearer than every current best of leaf i
            q0 = j * ly
            for q in range(q0, q0 + ly):
                y0, y1, y2 = yp[0, q], yp[1, q], yp[2, q]
                for p in range(lx):
                    d0 = x0[p] - y0
                    d1 = x1[p] - y1
                    d2 = x2[p] - y2
                    d = d0 * d0 + d1 * d1 + d2 * d2
                    best[p] = d if d < best[p] else best[p]
            bound = best[0]
            for p in range(1, lx):
                bound = max(bound, best[p])
        for p in range(lx):
            total += xw[p0 + p] * best[p]
    return total


@njit(parallel=True, cache=True)
def _pairs(xp, xw, xlo, xhi, lx, nxp, yp, yw, ylo, yhi, ly, nyp, ii, jj):
    out = np.empty(len(ii))
    for k in prange(len(ii)):
        a, b = ii[k], jj[k]
        out[k] = (_directed_sum(xp[a], xw[a], xlo[a], xhi[a], lx, yp[b], ylo[b], yhi[b], ly) / nxp
                  + _directed_sum(yp[b], yw[b], ylo[b], yhi[b], ly, xp[a], xlo[a], xhi[a], lx) / nyp)
    return out


def chamfer_pairs(x: KdClouds, y: KdClouds, ii, jj) -> np.ndarray:
    """PointFlow Chamfer distance of the cloud pairs (x[ii[k]], y[jj[k]]).

    Args:
        x, y: prepared clouds (`prepare_clouds`) of the same dtype.
        ii, jj: (K,) int indices into x and y.

    Returns:
        (K,) float64 (the squared distances are formed in the clouds' dtype, the means in float64).
    """
    if x.points.dtype != y.points.dtype:
        raise ValueError(f"x and y must have the same dtype, got {x.points.dtype} and {y.points.dtype}")
    ii = np.ascontiguousarray(ii, dtype=np.int64)
    jj = np.ascontiguousarray(jj, dtype=np.int64)
    if ii.shape != jj.shape or ii.ndim != 1:
        raise ValueError(f"ii and jj must be (K,) of one length, got {ii.shape} and {jj.shape}")
    if len(ii) and (ii.min() < 0 or ii.max() >= len(x.points) or jj.min() < 0 or jj.max() >= len(y.points)):
        raise ValueError(f"pair indices out of range: {len(x.points)} x clouds, {len(y.points)} y clouds")
    return _pairs(x.points, x.weights, x.lo, x.hi, x.leaf_size, float(x.num_points),
                  y.points, y.weights, y.lo, y.hi, y.leaf_size, float(y.num_points), ii, jj)
