"""fourd.eval.metrics, reconstruction and tables against slow, obviously-right references and hand-worked examples."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from fourd.data.formats import MeshSequence
from fourd.eval import metrics as M
from fourd.eval import reconstruction as rec
from fourd.eval import tables
from fourd.ops.mesh_sdf import mesh_signed_distance, winding_number

# ----------------------------------------------------------------------------------------------------------
# naive references
# ----------------------------------------------------------------------------------------------------------


def naive_chamfer(x: np.ndarray, y: np.ndarray) -> float:
    """PointFlow CD by python loops: mean_i min_j |xi-yj|^2 + mean_j min_i |xi-yj|^2."""
    fwd = [min(float(((xi - yj) ** 2).sum()) for yj in y) for xi in x]
    bwd = [min(float(((xi - yj) ** 2).sum()) for xi in x) for yj in y]
    return sum(fwd) / len(fwd) + sum(bwd) / len(bwd)


def naive_4d(a: np.ndarray, b: np.ndarray) -> float:
    return sum(naive_chamfer(a[t], b[t]) for t in range(a.shape[0])) / a.shape[0]


def naive_metrics(d_sr: np.ndarray, d_ss: np.ndarray, d_rr: np.ndarray) -> dict:
    S, R = d_sr.shape
    mmd = sum(min(d_sr[s, r] for s in range(S)) for r in range(R)) / R
    covered = set()
    for s in range(S):
        covered.add(min(range(R), key=lambda r: d_sr[s, r]))
    # all items: ("s", i) and ("r", j); distance lookup
    items = [("s", i) for i in range(S)] + [("r", j) for j in range(R)]

    def dist(p, q):
        if p[0] == "s" and q[0] == "s":
            return d_ss[p[1], q[1]]
        if p[0] == "r" and q[0] == "r":
            return d_rr[p[1], q[1]]
        if p[0] == "s":
            return d_sr[p[1], q[1]]
        return d_sr[q[1], p[1]]

    correct = 0
    for k, p in enumerate(items):
        best = min((q for m, q in enumerate(items) if m != k), key=lambda q: dist(p, q))
        correct += best[0] == p[0]
    return {"mmd": mmd, "cov": len(covered) / R, "1nna": correct / len(items)}


def naive_normalize_paper(seq: np.ndarray) -> np.ndarray:
    flat = seq.reshape(-1, 3)
    mean = flat.mean(axis=0)
    std = (flat - mean).reshape(-1).std()
    return (seq - mean) / std


# ----------------------------------------------------------------------------------------------------------
# Chamfer distances
# ----------------------------------------------------------------------------------------------------------


def brute_chamfer(x: np.ndarray, y: np.ndarray) -> float:
    """PointFlow CD from the full (P, Q) float64 distance matrix (for clouds too large for the python loops)."""
    d = ((x[:, None].astype(np.float64) - y[None].astype(np.float64)) ** 2).sum(-1)
    return float(d.min(axis=1).mean() + d.min(axis=0).mean())


BACKENDS = ["kdtree", "matmul"]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("B,P,Q", [(1, 1, 1), (2, 5, 7), (3, 17, 4), (2, 40, 33)])
def test_chamfer_distance_matches_naive(B, P, Q, backend):
    rng = np.random.default_rng(B * 100 + P + Q)
    x = rng.normal(size=(B, P, 3))
    y = rng.normal(size=(B, Q, 3)) + 0.3
    ref = np.array([naive_chamfer(x[b], y[b]) for b in range(B)])
    got64 = M.chamfer_distance(torch.from_numpy(x), torch.from_numpy(y), backend=backend)
    assert got64.dtype == torch.float64 and got64.shape == (B,)
    np.testing.assert_allclose(got64.numpy(), ref, rtol=1e-10, atol=1e-12)
    got32 = M.chamfer_distance(torch.from_numpy(x).float(), torch.from_numpy(y).float(), backend=backend)
    assert got32.dtype == torch.float32
    np.testing.assert_allclose(got32.numpy(), ref, rtol=1e-4, atol=1e-6)
    # tiny tiles (many row and batch chunks) give the same numbers
    tiled = M.chamfer_distance(torch.from_numpy(x), torch.from_numpy(y), max_elements=3, backend="matmul")
    np.testing.assert_allclose(tiled.numpy(), got64.numpy(), rtol=1e-12, atol=1e-14)


def _degenerate_clouds(rng, P):
    """(5, P, 3) float64: random, one point repeated, collinear, coplanar, and half the points duplicated."""
    out = rng.normal(size=(5, P, 3))
    out[1] = out[1, :1]
    out[2] = rng.normal(size=(P, 1)) * np.array([1.0, -2.0, 0.5]) + 0.1
    out[3, :, 2] = 0.25
    out[4, P // 2 :] = out[4, : P - P // 2]
    return out


@pytest.mark.parametrize("P,Q", [(1, 1), (1, 2), (2, 2), (2, 300), (33, 5), (257, 100), (2048, 2048), (1000, 65),
                                 (31, 32), (64, 96), (4096, 512)])
def test_kd_chamfer_pairs_exact_against_brute_force(P, Q):
    """fourd.ops.chamfer on random, repeated-point, collinear, coplanar and half-duplicated clouds, both dtypes, on
    one thread and on three (many chunks): equal to the float64 distance matrix to rounding."""
    from fourd.ops.chamfer import chamfer_pairs, prepare_clouds

    rng = np.random.default_rng(P * 7 + Q)
    x = _degenerate_clouds(rng, P)
    y = _degenerate_clouds(rng, Q) * 0.5 + 0.2
    ii, jj = np.meshgrid(np.arange(5), np.arange(5), indexing="ij")
    ii, jj = ii.reshape(-1), jj.reshape(-1)
    ref = np.array([brute_chamfer(x[i], y[j]) for i, j in zip(ii, jj)])
    for dtype, rtol in ((np.float64, 1e-12), (np.float32, 2e-6)):
        xd, yd = x.astype(dtype), y.astype(dtype)
        # the float32 reference: the same squared distances formed in float32, their means in float64
        want = ref if dtype == np.float64 else np.array([brute_chamfer(xd[i], yd[j]) for i, j in zip(ii, jj)])
        for threads in (1, 3):
            got = chamfer_pairs(prepare_clouds(xd, threads=threads), prepare_clouds(yd, threads=threads), ii, jj,
                                threads=threads)
            assert got.dtype == np.float64 and got.shape == (25,)
            np.testing.assert_allclose(got, want, rtol=rtol, atol=1e-12)


def test_kd_chamfer_pairs_identical_and_far_clouds():
    """A cloud against itself is 0 exactly; against a copy moved far away, every point's nearest distance is the
    move's length squared plus its own offset, so the mean is known in closed form."""
    from fourd.ops.chamfer import chamfer_pairs, prepare_clouds

    rng = np.random.default_rng(5)
    x = rng.uniform(-1, 1, size=(2, 700, 3))
    x[1] = x[1] * np.array([1.0, 0.0, 0.0])  # a segment on the x axis
    a = prepare_clouds(x)
    np.testing.assert_array_equal(chamfer_pairs(a, a, [0, 1], [0, 1]), 0.0)
    far = x + np.array([0.0, 0.0, 50.0])
    got = chamfer_pairs(a, prepare_clouds(far), [0, 1, 0], [0, 1, 1])
    ref = [brute_chamfer(x[0], far[0]), brute_chamfer(x[1], far[1]), brute_chamfer(x[0], far[1])]
    np.testing.assert_allclose(got, ref, rtol=1e-12)


def test_kd_prepare_clouds_is_a_permutation_with_tight_boxes():
    """The prepared points are the cloud's points (plus weight-0 copies of its first point) and every group / leaf
    box is the exact box of its points."""
    from fourd.ops.chamfer import GROUP, LEAF, prepare_clouds

    rng = np.random.default_rng(2)
    x = rng.normal(size=(3, 203, 3)).astype(np.float32)
    x[2] = 0.5  # one point, 203 times
    k = prepare_clouds(x, threads=2)
    assert k.points.shape == (3, 3, 224) and k.num_points == 203
    for c in range(3):
        pts = k.points[c].T  # (224, 3)
        real = pts[k.weights[c] == 1]
        np.testing.assert_array_equal(np.sort(real.view("f4,f4,f4"), axis=0), np.sort(x[c].copy().view("f4,f4,f4"),
                                                                                      axis=0))
        np.testing.assert_array_equal(pts[k.weights[c] == 0], np.repeat(x[c, :1], 224 - 203, axis=0))
        for size, lo, hi in ((GROUP, k.group_lo[c], k.group_hi[c]), (LEAF, k.leaf_lo[c], k.leaf_hi[c])):
            blocks = pts.reshape(-1, size, 3)
            np.testing.assert_array_equal(lo.T, blocks.min(axis=1))
            np.testing.assert_array_equal(hi.T, blocks.max(axis=1))
    # the kd order groups near points: in a unit cube of 2,048 points, the 64 group boxes are small and tile it
    cube = prepare_clouds(rng.uniform(size=(1, 2048, 3)))
    vol = np.prod(cube.group_hi[0] - cube.group_lo[0], axis=0)
    assert vol.max() < 0.1 and 0.5 < vol.sum() <= 1.0


def test_kd_chamfer_rejects_bad_input():
    from fourd.ops.chamfer import chamfer_pairs, prepare_clouds

    with pytest.raises(ValueError, match=r"clouds must be \(C, P, 3\)"):
        prepare_clouds(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="at least one point"):
        prepare_clouds(np.zeros((2, 0, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        prepare_clouds(np.array([[[0.0, np.nan, 0.0]]]))
    with pytest.raises(ValueError, match="threads must be >= 1"):
        prepare_clouds(np.zeros((2, 5, 3)), threads=0)
    a = prepare_clouds(np.zeros((2, 5, 3), np.float32))
    with pytest.raises(ValueError, match="same dtype"):
        chamfer_pairs(a, prepare_clouds(np.zeros((2, 5, 3))), [0], [0])
    with pytest.raises(ValueError, match="out of range"):
        chamfer_pairs(a, a, [0], [2])
    with pytest.raises(ValueError, match="backend must be one of"):
        M.chamfer_distance(torch.zeros(1, 2, 3), torch.zeros(1, 2, 3), backend="faiss")


@pytest.mark.parametrize("backend", BACKENDS)
def test_chamfer_distance_float32_far_from_origin(backend):
    # The per-pair common origin keeps float32 accurate for clouds far from the origin (matmul); the kd path
    # subtracts coordinates directly.
    rng = np.random.default_rng(1)
    x = rng.normal(scale=0.01, size=(2, 30, 3)) + 100.0
    y = rng.normal(scale=0.01, size=(2, 20, 3)) + 100.0
    ref = np.array([naive_chamfer(x[b], y[b]) for b in range(2)])
    got = M.chamfer_distance(torch.tensor(x, dtype=torch.float32), torch.tensor(y, dtype=torch.float32),
                             backend=backend)
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-2)


def test_chamfer_point_order_invariance_and_symmetry():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 50, 3, generator=g, dtype=torch.float64)
    y = torch.randn(3, 40, 3, generator=g, dtype=torch.float64)
    base = M.chamfer_distance(x, y)
    px = x[:, torch.randperm(50, generator=g)]
    py = y[:, torch.randperm(40, generator=g)]
    torch.testing.assert_close(M.chamfer_distance(px, py), base)
    torch.testing.assert_close(M.chamfer_distance(y, x), base)
    assert torch.all(M.chamfer_distance(x, x) < 1e-12)


def test_chamfer_distance_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"x must be \(B, P, 3\).*\(4, 3\)"):
        M.chamfer_distance(torch.zeros(4, 3), torch.zeros(1, 4, 3))
    with pytest.raises(ValueError, match="same B"):
        M.chamfer_distance(torch.zeros(2, 4, 3), torch.zeros(3, 4, 3))


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("S,R,T,P,Q", [(1, 1, 1, 3, 3), (3, 4, 2, 6, 5), (5, 2, 3, 9, 11)])
def test_pairwise_chamfer_matches_naive_and_chunking(S, R, T, P, Q, backend):
    rng = np.random.default_rng(S * 31 + R * 7 + T)
    a = rng.normal(size=(S, T, P, 3))
    b = rng.normal(size=(R, T, Q, 3))
    ref = np.array([[naive_4d(a[s], b[r]) for r in range(R)] for s in range(S)])
    for chunk_size, max_elements in [(1, None), (3, 7), (100, None), (2, 1)]:
        got = M.pairwise_chamfer(
            torch.from_numpy(a), torch.from_numpy(b), chunk_size=chunk_size, max_elements=max_elements,
            device="cpu", progress=False, backend=backend,
        )
        assert got.shape == (S, R) and got.dtype == torch.float64
        np.testing.assert_allclose(got.numpy(), ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_self_pairwise_matches_pairwise(backend):
    a = torch.randn(5, 3, 8, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    full = M.pairwise_chamfer(a, a, progress=False, device="cpu", backend=backend)
    sym = M.self_pairwise_chamfer(a, chunk_size=2, progress=False, device="cpu", backend=backend)
    off = ~torch.eye(5, dtype=torch.bool)
    torch.testing.assert_close(sym[off], full[off])
    assert torch.all(sym.diagonal() == 0) and torch.allclose(sym, sym.T)
    assert torch.all(full.diagonal().abs() < 1e-12)


def test_pairwise_rejects_frame_mismatch():
    with pytest.raises(ValueError, match="same number of frames"):
        M.pairwise_chamfer(torch.zeros(2, 3, 4, 3), torch.zeros(2, 2, 4, 3), progress=False)
    with pytest.raises(ValueError, match=r"\(S, T, P, 3\)"):
        M.pairwise_chamfer(torch.zeros(2, 4, 3), torch.zeros(2, 2, 4, 3), progress=False)


# ----------------------------------------------------------------------------------------------------------
# MMD / COV / 1-NNA
# ----------------------------------------------------------------------------------------------------------


def test_metrics_from_distances_hand_worked():
    # Samples s0, s1 and references r0, r1, r2.
    d_sr = np.array(
        [
            [1.0, 4.0, 6.0],  # s0: nearest ref r0
            [2.0, 3.0, 5.0],  # s1: nearest ref r0
        ]
    )
    # MMD: min over samples per ref = [1, 3, 5] -> mean 3.
    # COV: nearest refs {r0} -> 1 of 3 refs covered = 1/3.
    d_ss = np.array([[0.0, 0.5], [0.5, 0.0]])
    d_rr = np.array([[0.0, 7.0, 8.0], [7.0, 0.0, 0.2], [8.0, 0.2, 0.0]])
    # 1-NNA, nearest other item of each:
    #   s0: s1 (0.5) vs refs (1, 4, 6)          -> s1, same set, correct
    #   s1: s0 (0.5) vs refs (2, 3, 5)          -> s0, correct
    #   r0: s0 (1), s1 (2), r1 (7), r2 (8)      -> s0, wrong
    #   r1: s0 (4), s1 (3), r0 (7), r2 (0.2)    -> r2, correct
    #   r2: s0 (6), s1 (5), r0 (8), r1 (0.2)    -> r1, correct
    # accuracy 4 / 5 = 0.8
    got = M.metrics_from_distances(d_sr, d_ss, d_rr)
    assert got["mmd"] == pytest.approx(3.0)
    assert got["cov"] == pytest.approx(1 / 3)
    assert got["1nna"] == pytest.approx(0.8)
    assert naive_metrics(d_sr, d_ss, d_rr) == pytest.approx(got)


def test_metrics_from_distances_ideal_and_worst():
    # Samples equal to references one-to-one (distance 0 along the diagonal of d_sr, 1 elsewhere):
    # MMD 0, every ref covered, and every item's nearest neighbour is its twin in the other set, so
    # 1-NN accuracy is 0 (the classifier is always wrong).
    n = 4
    d_sr = np.ones((n, n)) - np.eye(n)
    d = np.ones((n, n))
    got = M.metrics_from_distances(d_sr, d, d)
    assert got == {"mmd": 0.0, "cov": 1.0, "1nna": 0.0}
    # Two far-apart clusters: samples near each other (0.1), refs near each other (0.1), cross 10.
    # Every ref's min distance to a sample is 10 -> MMD 10; all samples pick ref 0 (ties -> lowest index)
    # -> COV 1/n; every nearest neighbour is in the own set -> 1-NNA 1.
    far = np.full((n, n), 10.0)
    near = np.full((n, n), 0.1)
    got = M.metrics_from_distances(far, near, near)
    assert got == {"mmd": 10.0, "cov": 1 / n, "1nna": 1.0}


def test_metrics_from_distances_random_vs_naive():
    rng = np.random.default_rng(7)
    for S, R in [(1, 1), (3, 5), (6, 4)]:
        d_sr = rng.random((S, R))
        d_ss = rng.random((S, S))
        d_ss = d_ss + d_ss.T
        d_rr = rng.random((R, R))
        d_rr = d_rr + d_rr.T
        assert M.metrics_from_distances(d_sr, d_ss, d_rr) == pytest.approx(naive_metrics(d_sr, d_ss, d_rr))


def test_metrics_from_distances_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"d_ss must be \(S, S\)"):
        M.metrics_from_distances(np.zeros((2, 3)), np.zeros((3, 3)), np.zeros((3, 3)))


def test_generation_metrics_matches_naive_pipeline():
    rng = np.random.default_rng(11)
    S, R, T, P = 4, 5, 2, 7
    samples = rng.normal(size=(S, T, P, 3)) * rng.uniform(0.5, 2.0, size=(S, 1, 1, 1)) + 3.0
    refs = rng.normal(size=(R, T, P, 3))
    ns = [naive_normalize_paper(s) for s in samples]
    nr = [naive_normalize_paper(r) for r in refs]
    d_sr = np.array([[naive_4d(ns[i], nr[j]) for j in range(R)] for i in range(S)])
    d_ss = np.array([[naive_4d(ns[i], ns[j]) for j in range(S)] for i in range(S)])
    d_rr = np.array([[naive_4d(nr[i], nr[j]) for j in range(R)] for i in range(R)])
    ref = naive_metrics(d_sr, d_ss, d_rr)
    got = M.generation_metrics(torch.from_numpy(samples), torch.from_numpy(refs), chunk_size=3, progress=False)
    assert set(got) == {"mmd", "cov", "1nna"}
    assert got == pytest.approx(ref, rel=1e-9)
    # Identical sets: MMD 0, full coverage.
    same = M.generation_metrics(refs, refs.copy(), progress=False)
    assert same["mmd"] == pytest.approx(0.0, abs=1e-9) and same["cov"] == 1.0
    # the matmul reference path gives the same metrics
    mm = M.generation_metrics(torch.from_numpy(samples), torch.from_numpy(refs), progress=False, backend="matmul")
    assert mm == pytest.approx(got, rel=1e-9)


def test_memorisation_names_a_copied_training_item():
    """A sample that is a copy of training item 2 has distance 0 to it and names it; a new sample does not."""
    rng = np.random.default_rng(12)
    T, P = 2, 40
    train = rng.normal(size=(4, T, P, 3)) * np.array([1.0, 0.6, 0.3])
    names = ["bear_walk", "fox_run", "deer_jump", "cat_sit"]
    refs = train[[0, 1, 3]] + rng.normal(scale=0.05, size=(3, T, P, 3))  # held-out: near, never equal
    samples = np.stack([train[2], rng.normal(size=(T, P, 3))])
    got = M.generation_metrics(samples, refs, train=train, train_names=names, progress=False)
    mem = got["memorisation"]
    assert mem["nearest_train_name"][0] == "deer_jump" and mem["nearest_train_index"][0] == 2
    assert mem["nearest_train_distance"][0] == pytest.approx(0.0, abs=1e-12)
    assert mem["nearest_train_distance"][1] > 0.05
    # the test split's own nearest-training distances: each reference is nearest to the item it was made from
    assert mem["reference_nearest_train_name"] == ["bear_walk", "fox_run", "cat_sit"]
    ref_d = np.array(mem["reference_nearest_train_distance"])
    assert np.all(ref_d > 0)
    assert mem["fraction_below_reference_min"] == 0.5  # the copy, not the new shape
    assert mem["reference_quantiles"]["q0"] == pytest.approx(ref_d.min())
    assert mem["sample_quantiles"]["q1"] == pytest.approx(max(mem["nearest_train_distance"]))
    # the same distances as pairwise_chamfer on the normalised sets
    d = M.pairwise_chamfer(M.normalize_sequences(samples), M.normalize_sequences(train), progress=False)
    np.testing.assert_allclose(mem["nearest_train_distance"], d.min(dim=1).values.numpy(), rtol=1e-12)
    # the Table 1 numbers do not change when the training set is given
    assert {k: got[k] for k in ("mmd", "cov", "1nna")} == M.generation_metrics(samples, refs, progress=False)
    with pytest.raises(ValueError, match="train_names must have N = 4"):
        M.generation_metrics(samples, refs, train=train, train_names=names[:3], progress=False)
    with pytest.raises(ValueError, match="same number of frames"):
        M.generation_metrics(samples, refs, train=train[:, :1], progress=False)


# ----------------------------------------------------------------------------------------------------------
# normalisation
# ----------------------------------------------------------------------------------------------------------


def test_normalize_paper_matches_naive_and_is_invariant():
    rng = np.random.default_rng(5)
    x = rng.normal(size=(3, 4, 10, 3)) * np.array([1.0, 2.0, 0.5])
    got = M.normalize_sequences(torch.from_numpy(x), "paper")
    np.testing.assert_allclose(got.numpy(), np.stack([naive_normalize_paper(s) for s in x]), atol=1e-12)
    flat = got.reshape(3, -1, 3)
    np.testing.assert_allclose(flat.mean(dim=1).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(got.reshape(3, -1).std(dim=1, correction=0).numpy(), 1.0, atol=1e-12)
    # global translation + uniform scale per sample: same output
    moved = x * np.array([2.0, 0.3, 5.0])[:, None, None, None] + rng.normal(size=(3, 1, 1, 3))
    np.testing.assert_allclose(M.normalize_sequences(moved, "paper").numpy(), got.numpy(), atol=1e-10)
    # per-frame translation is global motion: it survives (output changes)
    per_frame = x + rng.normal(size=(3, 4, 1, 3))
    assert not np.allclose(M.normalize_sequences(per_frame, "paper").numpy(), got.numpy(), atol=1e-3)


def test_normalize_hyperdiffusion_is_invariant_and_bounded():
    rng = np.random.default_rng(6)
    x = rng.normal(size=(3, 4, 10, 3))
    got = M.normalize_sequences(x, "hyperdiffusion").numpy()
    # naive: centre each frame, scale the sequence to max |coord| 0.95
    ref = np.empty_like(x)
    for s in range(3):
        c = x[s] - x[s].mean(axis=1, keepdims=True)
        ref[s] = c * 0.95 / np.abs(c).max()
    np.testing.assert_allclose(got, ref, atol=1e-12)
    np.testing.assert_allclose(np.abs(got).reshape(3, -1).max(axis=1), 0.95)
    np.testing.assert_allclose(got.mean(axis=2), 0.0, atol=1e-12)
    moved = x * np.array([2.0, 0.3, 5.0])[:, None, None, None] + rng.normal(size=(3, 4, 1, 3))
    np.testing.assert_allclose(M.normalize_sequences(moved, "hyperdiffusion").numpy(), got, atol=1e-10)
    with pytest.raises(ValueError, match="mode"):
        M.normalize_sequences(x, "bogus")


def test_generation_metrics_normalization_changes_result_only_as_documented():
    rng = np.random.default_rng(8)
    s = rng.normal(size=(3, 2, 12, 3))
    r = rng.normal(size=(3, 2, 12, 3))
    base = M.generation_metrics(s, r, normalization="hyperdiffusion", progress=False)
    # per-frame shifts and a uniform scale of the samples: hyperdiffusion mode does not see them
    s2 = 3.0 * s + rng.normal(size=(3, 2, 1, 3))
    assert M.generation_metrics(s2, r, normalization="hyperdiffusion", progress=False) == pytest.approx(base)
    p1 = M.generation_metrics(s, r, progress=False)
    p2 = M.generation_metrics(4.0 * s + 1.5, r, progress=False)
    assert p2 == pytest.approx(p1)


# ----------------------------------------------------------------------------------------------------------
# surface sampling
# ----------------------------------------------------------------------------------------------------------


def test_sample_sequence_points_per_frame_on_surface_and_independent():
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v0 = np.asarray(sphere.vertices, dtype=np.float32)
    f = np.asarray(sphere.faces)
    shifts = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.2, 0]], dtype=np.float32)
    verts = v0[None] + shifts[:, None]
    pts = M.sample_sequence_points(verts, f, 500, rng=np.random.default_rng(0))
    assert pts.shape == (3, 500, 3) and pts.dtype == np.float32
    for t in range(3):
        assert np.abs(mesh_signed_distance(verts[t], f, pts[t])).max() < 1e-5
    # independent per frame: undoing the shift does not give the same points back
    assert not np.allclose(pts[1] - shifts[1], pts[0], atol=1e-3)


# ----------------------------------------------------------------------------------------------------------
# completion metrics
# ----------------------------------------------------------------------------------------------------------


def test_iou_from_mesh_hand_worked():
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # [-0.5, 0.5]^3
    points = np.array([[0, 0, 0], [0.4, 0, 0], [0.9, 0, 0], [0, 2, 0], [0.2, 0.2, 0.2]], dtype=np.float64)
    # predicted inside: points 0, 1, 4; gt occupancy below: points 0, 2, 4
    occ = np.array([True, False, True, False, True])
    # intersection {0, 4} = 2, union {0, 1, 2, 4} = 4 -> 0.5
    assert rec.iou_from_mesh(box.vertices, box.faces, points, occ) == pytest.approx(0.5)
    assert rec.iou_from_mesh(box.vertices, box.faces, points[3:4], np.array([False])) == 1.0
    with pytest.raises(ValueError, match="occupancy"):
        rec.iou_from_mesh(box.vertices, box.faces, points, occ[:3])


@pytest.mark.parametrize("P,Q", [(1, 1), (13, 7), (40, 55)])
def test_chamfer_l1_matches_naive(P, Q):
    rng = np.random.default_rng(P + Q)
    a = rng.normal(size=(P, 3))
    b = rng.normal(size=(Q, 3))
    acc = np.mean([min(np.linalg.norm(ai - bj) for bj in b) for ai in a])
    comp = np.mean([min(np.linalg.norm(ai - bj) for ai in a) for bj in b])
    assert rec.chamfer_l1(a, b) == pytest.approx(0.5 * (acc + comp), rel=1e-10)
    assert rec.chamfer_l1(a[::-1], b[::-1]) == pytest.approx(rec.chamfer_l1(a, b), rel=1e-12)


def test_correspondence_error_nearest_vertex_matches_naive():
    rng = np.random.default_rng(2)
    T, N, Mv = 3, 9, 14
    gt = rng.normal(size=(T, Mv, 3))
    pred = rng.normal(size=(T, N, 3))
    ref = []
    match = [min(range(Mv), key=lambda m: np.linalg.norm(pred[0, n] - gt[0, m])) for n in range(N)]
    for t in range(T):
        ref.append(np.mean([np.linalg.norm(pred[t, n] - gt[t, match[n]]) for n in range(N)]))
    np.testing.assert_allclose(rec.correspondence_error(pred, gt), ref, rtol=1e-12)


def naive_closest_point(p: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Closest surface point by looping over triangles: plane projection if inside, else nearest edge point."""

    def on_segment(p, a, b):
        ab = b - a
        t = np.clip(np.dot(p - a, ab) / max(np.dot(ab, ab), 1e-300), 0.0, 1.0)
        return a + t * ab

    best, best_d = None, math.inf
    for tri in vertices[faces]:
        a, b, c = tri
        n = np.cross(b - a, c - a)
        q = p - np.dot(p - a, n) / np.dot(n, n) * n
        inside = all(np.dot(np.cross(e1 - e0, q - e0), n) >= 0 for e0, e1 in ((a, b), (b, c), (c, a)))
        cands = [q] if inside else [on_segment(p, a, b), on_segment(p, b, c), on_segment(p, c, a)]
        for cand in cands:
            d = np.linalg.norm(p - cand)
            if d < best_d:
                best, best_d = cand, d
    return best


def _affine_frames(T, rng):
    mats, shifts = [np.eye(3)], [np.zeros(3)]
    for _ in range(T - 1):
        mats.append(np.eye(3) + 0.3 * rng.normal(size=(3, 3)))
        shifts.append(rng.normal(size=3))
    return np.stack(mats), np.stack(shifts)


def test_correspondence_error_surface_points_follow_affine_motion():
    # Affine maps preserve barycentric coordinates, so the ground-truth track of the closest surface
    # point c of a predicted vertex p is A_t c + b_t; a prediction moving as A_t p + b_t has error
    # mean_n |A_t (p_n - c_n)| at frame t, and mean distance-to-surface at frame 0.
    rng = np.random.default_rng(4)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v0 = np.asarray(sphere.vertices)
    f = np.asarray(sphere.faces)
    p0 = rng.normal(scale=0.2, size=(25, 3))
    A, b = _affine_frames(4, rng)
    gt = np.einsum("tij,nj->tni", A, v0) + b[:, None]
    pred = np.einsum("tij,nj->tni", A, p0) + b[:, None]
    err = rec.correspondence_error(pred, gt, f)
    closest = np.stack([naive_closest_point(p, v0, f) for p in p0])
    expected = [np.linalg.norm((p0 - closest) @ A[t].T, axis=-1).mean() for t in range(4)]
    np.testing.assert_allclose(err, expected, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(err[0], np.abs(mesh_signed_distance(v0, f, p0)).mean(), rtol=1e-5)
    # a prediction that equals the ground-truth vertices has zero error in every frame
    np.testing.assert_allclose(rec.correspondence_error(gt, gt, f), 0.0, atol=1e-12)


def _sphere_sequence(radius, T, shifts):
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    verts = np.asarray(s.vertices, dtype=np.float32)[None] + shifts[:T, None].astype(np.float32)
    return MeshSequence(verts, np.asarray(s.faces))


def test_completion_metrics_on_spheres():
    rng = np.random.default_rng(0)
    T = 2
    shifts = np.array([[0, 0, 0], [0.05, -0.02, 0.01]])
    pred = _sphere_sequence(0.3, T, shifts)
    gt = _sphere_sequence(0.33, T, shifts)
    q = rng.uniform(-0.5, 0.5, size=(T, 20_000, 3))
    occ = np.stack([winding_number(gt.vertices[t], gt.faces, q[t]) > 0.5 for t in range(T)])
    out = rec.completion_metrics(pred, gt, q, occ, num_surface_points=20_000, rng=rng)
    assert len(out["iou_per_frame"]) == T and len(out["chamfer_l1_per_frame"]) == T
    # volumes of scaled copies: IoU = (0.3 / 0.33)^3 = 0.7513, binomial noise ~0.01
    assert out["iou"] == pytest.approx((0.3 / 0.33) ** 3, abs=0.03)
    # the surfaces are 0.03 apart radially
    assert out["chamfer_l1"] == pytest.approx(0.03, abs=0.003)
    assert out["iou"] == pytest.approx(np.mean(out["iou_per_frame"]))

    same = rec.completion_metrics(gt, gt, q, occ, num_surface_points=20_000, rng=rng)
    assert same["iou"] == 1.0
    assert same["chamfer_l1"] < 0.006  # sampling spacing only
    assert same["correspondence"] == pytest.approx(0.0, abs=1e-7)

    with pytest.raises(ValueError, match="occupancy must be"):
        rec.completion_metrics(pred, gt, q, occ[:, :10], num_surface_points=10)


# ----------------------------------------------------------------------------------------------------------
# tables
# ----------------------------------------------------------------------------------------------------------


def test_format_table1_layout_and_scaling():
    text = tables.format_table1(
        {"HyperDiffusion": {"mmd": 0.0196, "cov": 0.418, "1nna": 0.641, "time": 40.4}, "Ours": {"mmd": 0.0164}}
    )
    lines = text.splitlines()
    assert lines[0] == "| Method | MMD (×10^3) ↓ | COV (%) ↑ | 1-NNA (%) ↓ | Time (s) ↓ |"
    assert lines[2] == "| HyperDiffusion | 19.6 | 41.8 | 64.1 | 40.4 |"
    assert lines[3] == "| Ours | 16.4 | - | - | - |"
    assert "MMD ↓" in tables.format_table1({"x": {"mmd": 1.0}}, mmd_scale=1)


def test_format_table2_layout_and_scaling():
    text = tables.format_table2({"CaDeX (Ours)": {"iou": 0.781, "chamfer_l1": 0.0641, "correspondence": 0.093}})
    lines = text.splitlines()
    assert lines[0] == "| Method | IoU (%) ↑ | Chamfer-L1 ↓ | Correspondence ↓ |"
    assert lines[2] == "| CaDeX (Ours) | 78.1 | 0.064 | 0.093 |"
    assert tables.format_table2({"PSGN": {"chamfer_l1": 0.127}}).splitlines()[2] == "| PSGN | - | 0.127 | - |"


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_pairwise_chamfer_cuda_matches_cpu():
    a = torch.randn(6, 3, 64, 3, generator=torch.Generator().manual_seed(0))
    b = torch.randn(5, 3, 50, 3, generator=torch.Generator().manual_seed(1))
    cpu = M.pairwise_chamfer(a, b, device="cpu", progress=False)
    gpu = M.pairwise_chamfer(a, b, device="cuda", progress=False)
    torch.testing.assert_close(gpu, cpu, rtol=1e-4, atol=1e-6)
    assert math.isfinite(float(gpu.sum()))


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_generation_metrics_cuda_matches_cpu_kdtree():
    g = torch.Generator().manual_seed(2)
    a, b = torch.randn(6, 4, 300, 3, generator=g), torch.randn(7, 4, 250, 3, generator=g)
    cpu = M.generation_metrics(a, b, device="cpu", progress=False)
    gpu = M.generation_metrics(a, b, device="cuda", progress=False)
    assert gpu == pytest.approx(cpu, rel=1e-5)


def test_box_iou_from_meshes_against_analytic_boxes_and_uniform_points():
    """Two overlapping boxes small in the cube: the estimate matches the analytic IoU, and agrees with
    iou_from_mesh on many uniform cube points (the same quantity, far noisier); disjoint and empty cases."""
    a = trimesh.creation.box(extents=(0.1, 0.1, 0.2))  # centred at 0
    b = trimesh.creation.box(extents=(0.1, 0.1, 0.2))
    b.apply_translation((0.05, 0.0, 0.0))  # half overlap along x
    # intersection 0.05*0.1*0.2 = 1e-3, union 2*2e-3 - 1e-3 = 3e-3
    got = rec.box_iou_from_meshes(b.vertices, b.faces, a.vertices, a.faces, num_points=200_000,
                                rng=np.random.default_rng(1))
    assert got == pytest.approx(1 / 3, abs=0.01)
    rng = np.random.default_rng(2)
    pts = rng.uniform(-0.5, 0.5, size=(400_000, 3))
    occ = np.all(np.abs(pts) <= [0.05, 0.05, 0.1], axis=1)
    assert rec.iou_from_mesh(b.vertices, b.faces, pts, occ) == pytest.approx(got, abs=0.03)
    far = a.copy()
    far.apply_translation((0.3, 0.3, 0.0))  # outside the ground truth's grown box: only the cube points see it
    assert rec.box_iou_from_meshes(far.vertices, far.faces, a.vertices, a.faces) == 0.0
    assert rec.box_iou_from_meshes(a.vertices, a.faces, a.vertices, a.faces) == 1.0
    assert rec.box_iou_from_meshes(np.zeros((0, 3)), np.zeros((0, 3), np.int64), a.vertices, a.faces) == 0.0
    big = trimesh.creation.box(extents=(0.3, 0.3, 0.3))  # a prediction larger than the box: volume 0.027
    assert rec.box_iou_from_meshes(big.vertices, big.faces, a.vertices, a.faces, num_points=200_000) == \
        pytest.approx(2e-3 / 0.027, abs=0.01)
    with pytest.raises(ValueError, match="gt_vertices"):
        rec.box_iou_from_meshes(a.vertices, a.faces, np.zeros((0, 3)), a.faces)
