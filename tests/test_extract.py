"""Tests for fourd.ops.extract: hierarchical extraction equals dense, dense equals a naive reference."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree
from skimage.measure import marching_cubes

from fourd.ops.extract import ExtractionStats, evaluate_field, extract_mesh, grid_points


# ---------------------------------------------------------------- analytic fields (exact distances)
def sphere(p):
    return p.norm(dim=1) - 0.3


def torus(p):
    q = torch.stack([torch.linalg.vector_norm(p[:, :2], dim=1) - 0.25, p[:, 2]], dim=1)
    return q.norm(dim=1) - 0.1


def make_plate(thickness):
    half = torch.tensor([0.35, 0.3, thickness / 2])

    def plate(p):  # exact box SDF
        d = p.abs() - half
        return d.clamp(min=0).norm(dim=1) + d.max(dim=1).values.clamp(max=0)

    return plate


def two_blobs(p):
    a = (p - torch.tensor([-0.2213, 0.0071, 0.0519])).norm(dim=1) - 0.1713
    b = (p - torch.tensor([0.2297, 0.0533, -0.1037])).norm(dim=1) - 0.1189
    return torch.minimum(a, b)


def make_mlp(seed, width=32):
    torch.manual_seed(seed)
    net = torch.nn.Sequential(
        torch.nn.Linear(3, width), torch.nn.Softplus(beta=20), torch.nn.Linear(width, width),
        torch.nn.Softplus(beta=20), torch.nn.Linear(width, 1),
    )

    def sdf(p):  # random MLP + sphere bias: a wobbly closed surface
        return 0.5 * net(p)[:, 0] + p.norm(dim=1) - 0.28

    return sdf


# ---------------------------------------------------------------- helpers
def naive_mesh(fn, resolution, lo=-0.5, hi=0.5, level=0.0):
    """Obviously-right reference: loop over x-slices, one numpy grid, skimage marching cubes."""
    xs = np.linspace(lo, hi, resolution)
    vol = np.empty((resolution,) * 3, np.float32)
    yy, zz = np.meshgrid(xs, xs, indexing="ij")
    for i, x in enumerate(xs):
        pts = np.stack([np.full_like(yy, x), yy, zz], -1).reshape(-1, 3)
        with torch.no_grad():
            vol[i] = fn(torch.from_numpy(pts.astype(np.float32))).numpy().reshape(resolution, resolution)
    h = (hi - lo) / (resolution - 1)
    v, f, _, _ = marching_cubes(vol, level=level, spacing=(h, h, h), allow_degenerate=False)
    return v + lo, f


def hausdorff(a, b):
    return max(cKDTree(a).query(b)[0].max(), cKDTree(b).query(a)[0].max())


def topology(v, f):
    mesh = trimesh.Trimesh(v, f, process=False)
    components = trimesh.graph.connected_components(mesh.face_adjacency, nodes=np.arange(len(f)))
    return len(components), mesh.euler_number


# ---------------------------------------------------------------- hierarchical vs dense
CASES = [
    ("sphere", sphere, 1, 2),
    ("torus", torus, 1, 0),
    ("plate", None, 1, 2),  # built per resolution: thickness = 2 voxels
    ("two_blobs", two_blobs, 2, 4),
]


@pytest.mark.parametrize("band_corner", ["nearest", "farthest"])
@pytest.mark.parametrize("name,fn,components,euler", CASES, ids=[c[0] for c in CASES])
@pytest.mark.parametrize("resolution,coarse", [(48, 9), (65, 9), (37, 5)])
def test_hierarchical_equals_dense_analytic(name, fn, components, euler, resolution, coarse, band_corner):
    h = 1.0 / (resolution - 1)
    if fn is None:
        fn = make_plate(2.0 * h)
    vd, fd, sd = extract_mesh(fn, resolution, method="dense", return_stats=True)
    vh, fh, sh = extract_mesh(fn, resolution, method="hierarchical", coarse_resolution=coarse, return_stats=True,
                              band_corner=band_corner)
    assert len(sh.level_points) >= 3  # several levels really ran
    assert sh.points_evaluated < sd.points_evaluated == resolution**3
    # Pointwise field, exact distance: identical values where the surface is -> identical mesh.
    assert fh.shape == fd.shape and vh.shape == vd.shape
    np.testing.assert_array_equal(fh, fd)
    np.testing.assert_allclose(vh, vd, atol=1e-6)
    assert hausdorff(vh, vd) <= 0.5 * h
    assert topology(vh, fh) == topology(vd, fd) == (components, euler)


@pytest.mark.parametrize("band_corner", ["nearest", "farthest"])
@pytest.mark.parametrize("seed,resolution", [(0, 40), (1, 57), (2, 52)])
def test_hierarchical_equals_dense_random_mlp(seed, resolution, band_corner):
    fn = make_mlp(seed)
    vd, fd = extract_mesh(fn, resolution, method="dense", batch_points=4096)
    vh, fh, st = extract_mesh(fn, resolution, coarse_resolution=9, batch_points=4096, band=2.0, return_stats=True,
                              band_corner=band_corner)
    assert len(fd) > 100
    assert st.fraction_evaluated < 0.8
    h = 1.0 / (resolution - 1)
    assert hausdorff(vh, vd) <= 0.5 * h
    assert topology(vh, fh) == topology(vd, fd)
    assert abs(len(fh) - len(fd)) <= 0.001 * len(fd)


def test_farthest_corner_refines_fewer_cells():
    """The Lipschitz test at the farthest corner (the default) evaluates strictly fewer points than at the nearest,
    same mesh."""
    fn = make_plate(2.0 / 64)
    _, fn_near, s_near = extract_mesh(fn, 65, coarse_resolution=9, return_stats=True, band_corner="nearest")
    _, fn_far, s_far = extract_mesh(fn, 65, coarse_resolution=9, return_stats=True)  # the default
    np.testing.assert_array_equal(fn_far, fn_near)
    assert s_far.points_evaluated < 0.9 * s_near.points_evaluated
    with pytest.raises(ValueError, match="band_corner must be one of"):
        extract_mesh(fn, 9, band_corner="middle")


@pytest.mark.parametrize("seed", [0, 1])
def test_farthest_corner_cells_are_a_subset_of_nearest(seed):
    """At every level the farthest-corner test refines a subset of the nearest-corner cells (a corner's |f| at most
    the band implies the smallest one is), so it never evaluates more points, and within the band both give the
    dense mesh."""
    fn = make_mlp(seed)
    kw = dict(coarse_resolution=9, batch_points=4096, band=2.0, return_stats=True)
    vn, fn_, sn = extract_mesh(fn, 49, band_corner="nearest", **kw)
    vf, ff, sf = extract_mesh(fn, 49, band_corner="farthest", **kw)
    assert all(f <= n for f, n in zip(sf.level_points, sn.level_points)) and sf.points_evaluated < sn.points_evaluated
    np.testing.assert_array_equal(ff, fn_)
    np.testing.assert_array_equal(vf, vn)


def test_steep_field_needs_larger_band():
    """A field 8x steeper than a distance: a band scaled accordingly restores the dense mesh."""
    plate = make_plate(2.0 / 47)

    def steep(p):
        return 8.0 * plate(p)

    vd, fd = extract_mesh(steep, 48, method="dense")
    vh, fh = extract_mesh(steep, 48, coarse_resolution=7, band=8.0)
    np.testing.assert_array_equal(fh, fd)
    np.testing.assert_allclose(vh, vd, atol=1e-6)


# ---------------------------------------------------------------- dense vs naive reference, geometry
@pytest.mark.parametrize("resolution", [12, 31, 50])
@pytest.mark.parametrize("batch_points", [97, 1000, 1 << 16])
def test_dense_matches_naive_reference(resolution, batch_points):
    fn = two_blobs
    vr, fr = naive_mesh(fn, resolution)
    vd, fd = extract_mesh(fn, resolution, method="dense", batch_points=batch_points)
    assert vd.dtype == np.float32 and fd.dtype == np.int64
    np.testing.assert_array_equal(fd, fr)
    np.testing.assert_allclose(vd, vr, atol=1e-5)


@pytest.mark.parametrize("method", ["dense", "hierarchical"])
def test_sphere_geometry_and_orientation(method):
    resolution = 41
    v, f = extract_mesh(sphere, resolution, method=method, coarse_resolution=6)
    h = 1.0 / (resolution - 1)
    radius = np.linalg.norm(v, axis=1)
    assert np.abs(radius - 0.3).max() < 0.1 * h  # vertices on the surface, in world units
    mesh = trimesh.Trimesh(v, f, process=False)
    assert mesh.is_watertight
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 0.3**3, rel=0.02)  # positive: outward normals


def test_box_bounds_level_and_offset():
    lo, hi = (0.0, -1.0, 2.0), (1.0, 0.0, 3.5)
    centre = torch.tensor([0.5, -0.5, 2.75])

    def fn(p):
        return (p - centre).norm(dim=1)  # level 0.3 -> sphere of radius 0.3 round centre

    for method in ("dense", "hierarchical"):
        v, f = extract_mesh(fn, 33, method=method, bounds=(lo, hi), level=0.3, coarse_resolution=5)
        assert len(f) > 0
        assert np.all(v >= np.array(lo) - 1e-6) and np.all(v <= np.array(hi) + 1e-6)
        np.testing.assert_allclose(np.linalg.norm(v - centre.numpy(), axis=1), 0.3, atol=0.01)


def test_resolution_two_edge_case():
    v, f = extract_mesh(sphere, 2)  # all 8 corners outside: nothing crosses 0
    assert v.shape == (0, 3) and f.shape == (0, 3) and f.dtype == np.int64
    for method in ("dense", "hierarchical"):
        v, f, st = extract_mesh(lambda p: p[:, 0] - 0.1, 2, method=method, return_stats=True)
        assert st.points_evaluated == 8
        assert len(f) == 2
        np.testing.assert_allclose(v[:, 0], 0.1, atol=1e-6)


def test_empty_field_and_stats():
    v, f, st = extract_mesh(lambda p: p.norm(dim=1) + 1.0, 20, return_stats=True)
    assert v.shape == (0, 3) and f.shape == (0, 3)
    assert isinstance(st, ExtractionStats)
    assert st.points_evaluated == sum(st.level_points) and st.grid_points == 20**3


def test_module_sdf_and_device_inference():
    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lin = torch.nn.Linear(3, 1)

        def forward(self, p):
            return self.lin(p) * 0.0 + p.norm(dim=1, keepdim=True) - 0.3  # (P, 1) accepted

    v, f = extract_mesh(Net(), 24)
    assert len(f) > 0


# ---------------------------------------------------------------- evaluate_field
@pytest.mark.parametrize("num,batch", [(1, 1), (10, 3), (1000, 128), (777, 1000), (0, 5)])
def test_evaluate_field_matches_single_call(num, batch):
    gen = torch.Generator().manual_seed(num)
    pts = torch.rand(num, 3, generator=gen) - 0.5
    fn = make_mlp(3)
    expected = fn(pts).detach()
    got = evaluate_field(fn, pts, batch)
    assert got.shape == (num,) and got.dtype == torch.float32
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-5)
    shapes = []

    def recording(p):
        shapes.append(p.shape[0])
        return fn(p)

    padded = evaluate_field(recording, pts, batch, pad_last=True)
    torch.testing.assert_close(padded, expected, atol=1e-6, rtol=1e-5)
    assert set(shapes) <= {batch}


def test_evaluate_field_bf16_close_to_fp32():
    pts = torch.rand(2000, 3) - 0.5
    fn = make_mlp(4, width=64)
    ref = evaluate_field(fn, pts, 512)
    low = evaluate_field(fn, pts, 512, precision="bf16")
    assert low.dtype == torch.float32
    err = (low - ref).abs().max().item()
    assert 0 < err < 0.05  # really ran in bf16, and not far off


def test_grid_points_layout():
    pts = grid_points(3, bounds=(-1.0, 1.0))
    assert pts.shape == (27, 3)
    np.testing.assert_allclose(pts[1].numpy(), [-1, -1, 0])
    np.testing.assert_allclose(pts[3].numpy(), [-1, 0, -1])
    np.testing.assert_allclose(pts[9].numpy(), [0, -1, -1])


# ---------------------------------------------------------------- bad arguments
@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(resolution=1), "resolution"),
        (dict(resolution=0), "resolution"),
        (dict(resolution=8.0), "resolution"),
        (dict(resolution=8, method="sparse"), "method"),
        (dict(resolution=8, bounds=(0.5, -0.5)), "bounds"),
        (dict(resolution=8, bounds=(0.0,)), "bounds"),
        (dict(resolution=8, batch_points=0), "batch_points"),
        (dict(resolution=8, band=0.0), "band"),
        (dict(resolution=8, coarse_resolution=1), "coarse_resolution"),
        (dict(resolution=8, precision="fp8"), "precision"),
        (dict(resolution=8, precision="fp16"), "fp16"),
    ],
)
def test_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        extract_mesh(sphere, **kwargs)


@pytest.mark.parametrize("method", ["dense", "hierarchical"])
def test_bad_sdf_outputs(method):
    with pytest.raises(ValueError, match=r"\(P,\)"):
        extract_mesh(lambda p: p, 8, method=method)  # (P, 3)
    with pytest.raises(ValueError, match=r"\(P,\)"):
        extract_mesh(lambda p: p.norm(dim=1)[:-1], 8, method=method)
    with pytest.raises(ValueError, match="NaN"):
        extract_mesh(lambda p: torch.where(p[:, 0] > 0.2, float("nan"), p.norm(dim=1) - 0.3), 8, method=method)
    with pytest.raises(ValueError, match="Tensor"):
        extract_mesh(lambda p: p.numpy()[:, 0], 8, method=method)


def test_evaluate_field_bad_points():
    with pytest.raises(ValueError, match="points"):
        evaluate_field(sphere, torch.zeros(4, 2), 8)
    with pytest.raises(ValueError, match="float32"):
        evaluate_field(sphere, torch.zeros(4, 3, dtype=torch.float64), 8)
    with pytest.raises(ValueError, match="batch_points"):
        evaluate_field(sphere, torch.zeros(4, 3), 0)
