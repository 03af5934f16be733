"""Exact PointFlow Chamfer distances of many cloud pairs on the CPU: kd-ordered groups, pruned dense blocks.

``CD(x, y) = mean_i min_j |x_i - y_j|^2 + mean_j min_i |x_i - y_j|^2``, computed exactly (the same float
operations as a brute-force loop, only fewer of them).

Each cloud is prepared once (:func:`prepare_clouds`): its points are reordered by a kd split (median of the widest
axis) into groups of :data:`GROUP` points, each cut into leaves of :data:`LEAF` points, and every group and leaf
gets its axis-aligned box. For a directed term x -> y, each group of x is compared, as dense ``GROUP x LEAF``
blocks, first with the y group whose box centre is nearest, then with every other y group whose box-to-box
squared distance does not exceed the largest current nearest distance in the x group; inside such a group, a leaf
is skipped when no x point's squared distance to the leaf's box is within that point's current nearest distance.
The boxes' bounds are computed with the same rounded operations as the distances themselves, so the pruning is
exact in floating point too (float subtraction, squaring and addition are monotone).

Prepared clouds are queried by many pairs, which is where this pays: in the generation metrics every cloud meets
every cloud of the other set. The kernels are compiled with numba (cached on disk) and release the GIL; the
pairs run on a pool of Python threads (``threads``), in many small chunks, so that a thread slowed by another
job on the machine leaves its share to the others. The box tests cost ``(P / GROUP) x (Q / GROUP)`` per pair:
this is made for clouds of up to some thousands of points (2,048 in the paper's protocol).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple, Optional

import numpy as np
from numba import njit

__all__ = ["GROUP", "LEAF", "KdClouds", "prepare_clouds", "chamfer_pairs"]

#: points per kd group: the x side of a dense block (a multiple of 8, so that AVX2 float32 lanes fill).
GROUP = 32
#: points per kd leaf inside a group: the y side of a dense block, and the unit of the per-point box test.
LEAF = 16

_CHUNKS_PER_THREAD = 8  # dynamic load balance: a slowed thread holds back at most about 1/8 of its share


class KdClouds(NamedTuple):
    """C prepared clouds of P points each (see :func:`prepare_clouds`).

    ``points`` (C, 3, P') kd-ordered coordinates (structure of arrays), P' = P rounded up to a multiple of
    :data:`GROUP`; ``weights`` (C, P') float64, 1 for a real point and 0 for a padding copy; ``group_lo``,
    ``group_hi`` (C, 3, P' / GROUP) and ``leaf_lo``, ``leaf_hi`` (C, 3, P' / LEAF) boxes; ``num_points`` P.
    """

    points: np.ndarray
    weights: np.ndarray
    group_lo: np.ndarray
    group_hi: np.ndarray
    leaf_lo: np.ndarray
    leaf_hi: np.ndarray
    num_points: int


# ---------------------------------------------------------------------------------------------------- preparation


@njit(boundscheck=False, nogil=True, cache=True)
def _select(points, axis, idx, lo, hi, k):
    """Reorder idx[lo:hi] so that the k - lo points of smallest ``points[., axis]`` come first (Hoare quickselect,
    middle pivot: balanced on sorted input and on repeated values)."""
    while hi - lo > 1:
        pivot = points[idx[(lo + hi - 1) // 2], axis]
        i = lo - 1
        j = hi
        while True:
            i += 1
            while points[idx[i], axis] < pivot:
                i += 1
            j -= 1
            while points[idx[j], axis] > pivot:
                j -= 1
            if i >= j:
                break
            idx[i], idx[j] = idx[j], idx[i]
        # idx[lo:j + 1] <= pivot <= idx[j + 1:hi], lo <= j < hi - 1
        if k <= j:
            hi = j + 1
        else:
            lo = j + 1


@njit(boundscheck=False, nogil=True, cache=True)
def _prepare_range(clouds, num_points, points, weights, glo, ghi, llo, lhi, c0, c1):
    """Fill the prepared arrays of clouds c0..c1-1 (clouds (C, P', 3), padded; points (C, 3, P'); the rest as
    KdClouds; num_points P: the points from P on are padding)."""
    padded = points.shape[2]
    idx = np.empty(padded, np.int64)
    stack = np.empty((128, 2), np.int64)
    for c in range(c0, c1):
        src = clouds[c]
        for i in range(padded):
            idx[i] = i
        stack[0, 0], stack[0, 1] = 0, padded
        top = 1
        while top:
            top -= 1
            lo, hi = stack[top, 0], stack[top, 1]
            n = hi - lo
            if n <= LEAF:
                continue
            if n > GROUP:  # whole groups on each side
                half = ((n // GROUP + 1) // 2) * GROUP
            else:  # halves down to leaves (GROUP / LEAF is a power of two)
                half = n // 2
            axis = 0
            widest = -1.0
            for a in range(3):
                mn = src[idx[lo], a]
                mx = mn
                for i in range(lo + 1, hi):
                    v = src[idx[i], a]
                    mn = min(mn, v)
                    mx = max(mx, v)
                if mx - mn > widest:
                    widest = mx - mn
                    axis = a
            _select(src, axis, idx, lo, hi, lo + half)
            stack[top, 0], stack[top, 1] = lo, lo + half
            stack[top + 1, 0], stack[top + 1, 1] = lo + half, hi
            top += 2
        for i in range(padded):
            for a in range(3):
                points[c, a, i] = src[idx[i], a]
            weights[c, i] = 1.0 if idx[i] < num_points else 0.0
        for g in range(padded // LEAF):
            for a in range(3):
                mn = points[c, a, g * LEAF]
                mx = mn
                for i in range(g * LEAF + 1, (g + 1) * LEAF):
                    mn = min(mn, points[c, a, i])
                    mx = max(mx, points[c, a, i])
                llo[c, a, g] = mn
                lhi[c, a, g] = mx
        per = GROUP // LEAF
        for g in range(padded // GROUP):
            for a in range(3):
                mn = llo[c, a, g * per]
                mx = lhi[c, a, g * per]
                for s in range(g * per + 1, (g + 1) * per):
                    mn = min(mn, llo[c, a, s])
                    mx = max(mx, lhi[c, a, s])
                glo[c, a, g] = mn
                ghi[c, a, g] = mx


def _run_chunks(fn, count: int, threads: int) -> None:
    """Call ``fn(k0, k1)`` over [0, count) in chunks, on ``threads`` threads (the kernels release the GIL)."""
    threads = max(1, min(int(threads), count))
    if threads == 1:
        fn(0, count)
        return
    chunks = min(count, threads * _CHUNKS_PER_THREAD)
    bounds = np.linspace(0, count, chunks + 1).astype(np.int64)
    with ThreadPoolExecutor(max_workers=threads) as pool:
        for f in [pool.submit(fn, int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]:
            f.result()


def _default_threads(threads: Optional[int]) -> int:
    if threads is not None:
        if int(threads) < 1:
            raise ValueError(f"threads must be >= 1, got {threads}")
        return int(threads)
    import torch

    return torch.get_num_threads()


def prepare_clouds(clouds, *, threads: Optional[int] = None) -> KdClouds:
    """Reorder C clouds of P points by a kd split into groups of :data:`GROUP` and leaves of :data:`LEAF` points.

    Args:
        clouds: (C, P, 3) float32 or float64 array, finite, P >= 1; the dtype is kept (others become float32).
        threads: threads to prepare on (default ``torch.get_num_threads()``, the run's ``hardware.threads``).

    Returns:
        `KdClouds`. Clouds whose P is not a multiple of :data:`GROUP` are padded with copies of their first point
        (weight 0, so no mean counts them; a duplicate never changes a minimum).
    """
    c = np.asarray(clouds)
    if c.ndim != 3 or c.shape[-1] != 3:
        raise ValueError(f"clouds must be (C, P, 3), got shape {c.shape}")
    if c.dtype not in (np.float32, np.float64):
        c = c.astype(np.float32)
    if c.shape[1] < 1:
        raise ValueError(f"clouds need at least one point, got shape {c.shape}")
    if not np.isfinite(c).all():
        raise ValueError("clouds hold non-finite coordinates (NaN or inf)")
    C, P, _ = c.shape
    padded = -(-P // GROUP) * GROUP
    if padded > P:
        c = np.concatenate([c, np.repeat(c[:, :1], padded - P, axis=1)], axis=1)
    c = np.ascontiguousarray(c)
    points = np.empty((C, 3, padded), c.dtype)
    weights = np.empty((C, padded))
    glo = np.empty((C, 3, padded // GROUP), c.dtype)
    ghi = np.empty_like(glo)
    llo = np.empty((C, 3, padded // LEAF), c.dtype)
    lhi = np.empty_like(llo)
    if C:
        _run_chunks(lambda a, b: _prepare_range(c, P, points, weights, glo, ghi, llo, lhi, a, b), C,
                    _default_threads(threads))
    return KdClouds(points, weights, glo, ghi, llo, lhi, P)


# ---------------------------------------------------------------------------------------------------- distances


@njit(boundscheck=False, nogil=True, cache=True)
def _directed_sum(xp, xw, xglo, xghi, yp, yglo, yghi, yllo, ylhi, lb, cen, best, spare):
    """sum_i w_i min_j |x_i - y_j|^2 of one prepared pair (x: points (3, P'), y: points (3, Q')).

    ``lb``, ``cen`` (Q' / GROUP,), ``best``, ``spare`` (GROUP,): workspace. The dense block alternates between
    ``best`` and ``spare`` (a min stored back where it was loaded from becomes a masked store, slow on AMD).
    """
    zero = xp.dtype.type(0)
    per = GROUP // LEAF
    ny = yglo.shape[1]
    total = 0.0
    for g in range(xglo.shape[1]):
        p0 = g * GROUP
        x0 = xp[0, p0 : p0 + GROUP]
        x1 = xp[1, p0 : p0 + GROUP]
        x2 = xp[2, p0 : p0 + GROUP]
        a0, a1, a2 = xglo[0, g], xglo[1, g], xglo[2, g]
        b0, b1, b2 = xghi[0, g], xghi[1, g], xghi[2, g]
        for j in range(ny):  # box-to-box squared distance, and the distance of the box centres (x4)
            g0 = max(yglo[0, j] - b0, a0 - yghi[0, j], zero)
            g1 = max(yglo[1, j] - b1, a1 - yghi[1, j], zero)
            g2 = max(yglo[2, j] - b2, a2 - yghi[2, j], zero)
            lb[j] = g0 * g0 + g1 * g1 + g2 * g2
            e0 = (yglo[0, j] + yghi[0, j]) - (a0 + b0)
            e1 = (yglo[1, j] + yghi[1, j]) - (a1 + b1)
            e2 = (yglo[2, j] + yghi[2, j]) - (a2 + b2)
            cen[j] = e0 * e0 + e1 * e1 + e2 * e2
        first = np.argmin(cen)
        for p in range(GROUP):
            best[p] = np.inf
        bound = np.inf
        for step in range(ny):
            if step == 0:
                j = first
            else:
                j = step - 1 if step - 1 < first else step
                if lb[j] > bound:
                    continue  # no point of group j is nearer than every current best of group g
            for s in range(j * per, (j + 1) * per):
                if step > 0:  # skip a leaf no x point can reach within its current best
                    l0, l1, l2 = yllo[0, s], yllo[1, s], yllo[2, s]
                    h0, h1, h2 = ylhi[0, s], ylhi[1, s], ylhi[2, s]
                    hit = False  # a bool OR vectorises; an int count widens to int64 lanes
                    for p in range(GROUP):
                        c0 = max(l0 - x0[p], x0[p] - h0, zero)
                        c1 = max(l1 - x1[p], x1[p] - h1, zero)
                        c2 = max(l2 - x2[p], x2[p] - h2, zero)
                        hit |= (c0 * c0 + c1 * c1 + c2 * c2) <= best[p]
                    if not hit:
                        continue
                q0 = s * LEAF
                ys0 = yp[0, q0 : q0 + LEAF]  # views: indices from range(LEAF) need no negative-index check
                ys1 = yp[1, q0 : q0 + LEAF]
                ys2 = yp[2, q0 : q0 + LEAF]
                for q in range(0, LEAF, 2):
                    y0, y1, y2 = ys0[q], ys1[q], ys2[q]
                    for p in range(GROUP):
                        d0 = x0[p] - y0
                        d1 = x1[p] - y1
                        d2 = x2[p] - y2
                        spare[p] = min(best[p], d0 * d0 + d1 * d1 + d2 * d2)
                    y0, y1, y2 = ys0[q + 1], ys1[q + 1], ys2[q + 1]
                    for p in range(GROUP):
                        d0 = x0[p] - y0
                        d1 = x1[p] - y1
                        d2 = x2[p] - y2
                        best[p] = min(spare[p], d0 * d0 + d1 * d1 + d2 * d2)
            bound = best[0]
            for p in range(1, GROUP):
                bound = max(bound, best[p])
        for p in range(GROUP):
            total += xw[p0 + p] * best[p]
    return total


@njit(boundscheck=False, nogil=True, cache=True)
def _pair_range(xp, xw, xglo, xghi, xllo, xlhi, nx, yp, yw, yglo, yghi, yllo, ylhi, ny, ii, jj, out, k0, k1):
    """out[k] = CD(x[ii[k]], y[jj[k]]) for k0 <= k < k1."""
    dt = xp.dtype
    lbx = np.empty(yglo.shape[2], dt)
    cenx = np.empty(yglo.shape[2], dt)
    lby = np.empty(xglo.shape[2], dt)
    ceny = np.empty(xglo.shape[2], dt)
    best = np.empty(GROUP, dt)
    spare = np.empty(GROUP, dt)
    for k in range(k0, k1):
        a, b = ii[k], jj[k]
        fwd = _directed_sum(xp[a], xw[a], xglo[a], xghi[a], yp[b], yglo[b], yghi[b], yllo[b], ylhi[b],
                            lbx, cenx, best, spare)
        bwd = _directed_sum(yp[b], yw[b], yglo[b], yghi[b], xp[a], xglo[a], xghi[a], xllo[a], xlhi[a],
                            lby, ceny, best, spare)
        out[k] = fwd / nx + bwd / ny


def chamfer_pairs(x: KdClouds, y: KdClouds, ii, jj, *, threads: Optional[int] = None) -> np.ndarray:
    """PointFlow Chamfer distance of the cloud pairs (x[ii[k]], y[jj[k]]).

    Args:
        x, y: prepared clouds (`prepare_clouds`) of the same dtype.
        ii, jj: (K,) int indices into x and y.
        threads: threads to run on (default ``torch.get_num_threads()``, the run's ``hardware.threads``).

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
    out = np.empty(len(ii))
    if len(ii):
        args = (*x[:6], float(x.num_points), *y[:6], float(y.num_points), ii, jj, out)
        _run_chunks(lambda a, b: _pair_range(*args, a, b), len(ii), _default_threads(threads))
    return out
