"""Tri-plane scatter / sample / local pooling against naive per-point loops."""

from __future__ import annotations

import math

import pytest
import torch

from fourd.ops.triplane import PLANES, local_pool, normalize_coordinates, sample_planes, scatter_to_planes

AXES = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
SIZES = [(1, 1, 1, 2), (2, 17, 3, 4), (1, 40, 5, 7), (3, 9, 2, 3)]  # (B, N, C, R)


def naive_cell(p, r, bounds=(-0.5, 0.5), padding=0.1):
    """(ix, iy, iz) cell of one point, written out longhand."""
    lo, hi = bounds
    out = []
    for a in range(3):
        u = ((float(p[a]) - lo) / (hi - lo) - 0.5) / (1 + padding) + 0.5
        u = min(max(u, 0.0), 1.0 - 1e-6)
        out.append(min(int(math.floor(u * r)), r - 1))
    return out


def points_with_outliers(b, n, seed):
    g = torch.Generator().manual_seed(seed)
    p = torch.rand(b, n, 3, generator=g, dtype=torch.float64) * 1.4 - 0.7  # some outside the padded cube
    return p, g


def naive_scatter(points, features, r, reduce):
    b, n, c = features.shape
    out = {}
    for key, (a0, a1) in AXES.items():
        plane = torch.zeros(b, c, r, r, dtype=features.dtype)
        for bi in range(b):
            cells: dict = {}
            for ni in range(n):
                cell = naive_cell(points[bi, ni], r)
                cells.setdefault((cell[a1], cell[a0]), []).append(features[bi, ni])
            for (iy, ix), feats in cells.items():
                stack = torch.stack(feats)
                if reduce == "mean":
                    plane[bi, :, iy, ix] = stack.mean(0)
                elif reduce == "sum":
                    plane[bi, :, iy, ix] = stack.sum(0)
                else:
                    plane[bi, :, iy, ix] = stack.max(0).values
        out[key] = plane
    return out


@pytest.mark.parametrize("b,n,c,r", SIZES)
@pytest.mark.parametrize("reduce", ["mean", "max", "sum"])
def test_scatter_matches_naive(b, n, c, r, reduce):
    p, g = points_with_outliers(b, n, seed=n * 7 + r)
    f = torch.randn(b, n, c, generator=g, dtype=torch.float64)
    fast = scatter_to_planes(p, f, r, reduce=reduce)
    slow = naive_scatter(p, f, r, reduce)
    assert set(fast) == set(PLANES)
    for key in PLANES:
        assert fast[key].shape == (b, c, r, r)
        assert torch.allclose(fast[key], slow[key], atol=1e-12), key


def naive_bilinear(plane, u, v):
    """plane (C, R, R), u along width, v along height, both in [0, 1]; border clamp, pixel centres at (i+.5)/R."""
    r = plane.shape[-1]
    px = min(max(u * r - 0.5, 0.0), r - 1.0)
    py = min(max(v * r - 0.5, 0.0), r - 1.0)
    x0, y0 = int(math.floor(px)), int(math.floor(py))
    x1, y1 = min(x0 + 1, r - 1), min(y0 + 1, r - 1)
    wx, wy = px - x0, py - y0
    return (
        plane[:, y0, x0] * (1 - wx) * (1 - wy)
        + plane[:, y0, x1] * wx * (1 - wy)
        + plane[:, y1, x0] * (1 - wx) * wy
        + plane[:, y1, x1] * wx * wy
    )


@pytest.mark.parametrize("b,n,c,r", SIZES)
def test_sample_planes_matches_naive_bilinear(b, n, c, r):
    g = torch.Generator().manual_seed(n + r)
    planes = {k: torch.randn(b, c, r, r, generator=g, dtype=torch.float64) for k in PLANES}
    q, _ = points_with_outliers(b, n, seed=n + 1)
    fast = sample_planes(planes, q)
    assert fast.shape == (b, n, c)
    for bi in range(b):
        for pi in range(n):
            u = [((float(q[bi, pi, a]) + 0.5) - 0.5) / 1.1 + 0.5 for a in range(3)]
            u = [min(max(x, 0.0), 1 - 1e-6) for x in u]
            ref = sum(naive_bilinear(planes[k][bi], u[a0], u[a1]) for k, (a0, a1) in AXES.items())
            assert torch.allclose(fast[bi, pi], ref, atol=1e-10)


def test_sample_subset_of_planes():
    g = torch.Generator().manual_seed(3)
    planes = {k: torch.randn(1, 2, 4, 4, generator=g) for k in PLANES}
    q = torch.rand(1, 5, 3, generator=g) - 0.5
    total = sample_planes(planes, q)
    parts = sum(sample_planes({k: planes[k]}, q) for k in PLANES)
    assert torch.allclose(total, parts, atol=1e-6)


def test_sample_planes_concat_stacks_each_plane_in_order():
    g = torch.Generator().manual_seed(4)
    planes = {k: torch.randn(2, 3, 5, 5, generator=g) for k in ("yz", "xy")}  # the given order is kept
    q = torch.rand(2, 6, 3, generator=g) - 0.5
    cat = sample_planes(planes, q, combine="concat")
    assert cat.shape == (2, 6, 6)
    assert torch.allclose(cat[..., :3], sample_planes({"yz": planes["yz"]}, q), atol=1e-6)
    assert torch.allclose(cat[..., 3:], sample_planes({"xy": planes["xy"]}, q), atol=1e-6)
    assert torch.allclose(cat[..., :3] + cat[..., 3:], sample_planes(planes, q), atol=1e-6)
    with pytest.raises(ValueError, match="combine"):
        sample_planes(planes, q, combine="max")


@pytest.mark.parametrize("r", [2, 5, 8])
def test_scatter_then_sample_at_cell_centres_round_trips(r):
    # one point per cell on the xy diagonal at exact cell centres: sampling there returns its feature
    centres = (torch.arange(r, dtype=torch.float64) + 0.5) / r  # normalised coordinates
    coords = (centres - 0.5) * 1.1  # inverse of normalize_coordinates for bounds (-0.5, 0.5), padding 0.1
    pts = torch.stack([coords, coords.flip(0), torch.zeros(r, dtype=torch.float64)], dim=-1)[None]
    feats = torch.randn(1, r, 3, dtype=torch.float64)
    planes = scatter_to_planes(pts, feats, r, planes=("xy",))
    assert torch.allclose(sample_planes(planes, pts), feats, atol=1e-10)


def test_normalize_coordinates_matches_convonet_formula():
    p = torch.rand(50, 3) - 0.5
    assert torch.allclose(normalize_coordinates(p, padding=0.1), p / 1.1 + 0.5, atol=1e-6)
    wide = normalize_coordinates(p * 4.0, bounds=(-2.0, 2.0), padding=0.1)
    assert torch.allclose(wide, p / 1.1 + 0.5, atol=1e-6)
    far = normalize_coordinates(torch.tensor([[-9.0, 9.0, 0.0]]))
    assert far.min() >= 0 and far.max() < 1


@pytest.mark.parametrize("reduce", ["max", "mean"])
def test_local_pool_matches_naive(reduce):
    b, n, c, r = 2, 25, 3, 4
    p, g = points_with_outliers(b, n, seed=21)
    f = torch.randn(b, n, c, generator=g, dtype=torch.float64)
    planes = naive_scatter(p, f, r, reduce)
    fast = local_pool(p, f, r, reduce=reduce)
    for bi in range(b):
        for ni in range(n):
            cell = naive_cell(p[bi, ni], r)
            ref = sum(planes[k][bi, :, cell[a1], cell[a0]] for k, (a0, a1) in AXES.items())
            assert torch.allclose(fast[bi, ni], ref, atol=1e-12)


@pytest.mark.parametrize("reduce", ["max", "mean"])
def test_gradients_flow_through_scatter_and_sample(reduce):
    p = torch.rand(2, 30, 3) - 0.5
    p.requires_grad_(True)
    f = torch.randn(2, 30, 4, requires_grad=True)
    planes = scatter_to_planes(p, f, 6, reduce=reduce)
    q = torch.rand(2, 10, 3, requires_grad=True)
    sample_planes(planes, q - 0.5).square().sum().backward()
    assert f.grad is not None and f.grad.abs().sum() > 0
    assert q.grad is not None and q.grad.abs().sum() > 0


def test_shape_errors_name_argument():
    p = torch.rand(2, 5, 3)
    with pytest.raises(ValueError, match="features"):
        scatter_to_planes(p, torch.rand(2, 4, 3), 4)
    with pytest.raises(ValueError, match="points"):
        scatter_to_planes(p[..., :2], torch.rand(2, 5, 3), 4)
    with pytest.raises(ValueError, match="reduce"):
        scatter_to_planes(p, torch.rand(2, 5, 3), 4, reduce="median")
    planes = scatter_to_planes(p, torch.rand(2, 5, 3), 4)
    with pytest.raises(ValueError, match="query"):
        sample_planes(planes, torch.rand(3, 5, 3))
    with pytest.raises(ValueError, match="planes"):
        sample_planes({"ab": planes["xy"]}, p)


def test_sample_planes_reads_bf16_planes_at_fp32_positions():
    g = torch.Generator().manual_seed(3)
    planes = {k: torch.randn(1, 4, 16, 16, generator=g).bfloat16() for k in PLANES}
    query = torch.rand(1, 50, 3, generator=g) - 0.5
    got = sample_planes(planes, query)
    want = sample_planes({k: p.float() for k, p in planes.items()}, query)
    assert got.dtype == torch.float32
    assert torch.equal(got, want)
