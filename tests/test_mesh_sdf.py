"""Ground-truth SDF samples against analytic values; signs and exact distances on meshes with holes."""

import numpy as np
import pytest
import trimesh

from fourd.config import PreprocessConfig
from fourd.data.preprocess import sdf_samples
from fourd.ops.mesh_sdf import interpolate_surface, mesh_signed_distance, sample_surface, winding_number


def box_sdf(p, half):
    q = np.abs(p) - half
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


@pytest.mark.parametrize("count", [100, 5000])
def test_sphere_sdf_matches_analytic(count):
    r = 0.35
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=r)
    rng = np.random.default_rng(0)
    p = rng.uniform(-0.5, 0.5, (count, 3))
    sdf = mesh_signed_distance(mesh.vertices, mesh.faces, p)
    exact = np.linalg.norm(p, axis=-1) - r
    # the icosphere's flat facets sit at most ~r * (1 - cos(edge angle / 2)) inside the sphere
    assert np.abs(sdf - exact).max() < 2e-3
    assert sdf.dtype == np.float32 and sdf.shape == (count,)


def test_box_sdf_matches_analytic():
    half = np.array([0.3, 0.15, 0.2])
    mesh = trimesh.creation.box(extents=2 * half)
    p = np.random.default_rng(1).uniform(-0.5, 0.5, (4000, 3))
    np.testing.assert_allclose(mesh_signed_distance(mesh.vertices, mesh.faces, p), box_sdf(p, half), atol=1e-5)


def test_paper_samples_on_sphere():
    r = 0.3
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=r)
    cfg = PreprocessConfig(num_uniform=3000, num_surface=2000, surface_noise_std=[0.01, 0.001])
    points, values = sdf_samples(np.asarray(mesh.vertices, np.float32), mesh.faces, cfg, np.random.default_rng(0))
    assert points.shape == (7000, 3) and values.shape == (7000,)
    assert np.abs(points[:3000]).max() <= 0.5  # uniform part stays in the cube
    exact = np.linalg.norm(points, axis=-1) - r
    assert np.abs(values - exact).max() < 2e-3
    # the near-surface parts are spread as their noise levels say
    assert 0.006 < np.abs(values[3000:5000]).mean() < 0.011
    assert np.abs(values[5000:]).mean() < 0.0015


def test_signs_and_distances_on_mesh_with_holes():
    r = 0.3
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=r)
    centres = mesh.triangles_center
    keep = centres[:, 1] < 0.27  # cut a cap off the top: an open mesh, as DeformingThings4D meshes often are
    faces = mesh.faces[keep]
    rng = np.random.default_rng(2)
    p = rng.uniform(-0.5, 0.5, (5000, 3))
    sdf = mesh_signed_distance(mesh.vertices, faces, p)
    radius = np.linalg.norm(p, axis=-1)
    far_from_hole = p[:, 1] < 0.1
    inside = (radius < r - 0.02) & far_from_hole
    outside = (radius > r + 0.02) & far_from_hole
    assert (sdf[inside] < 0).all() and (sdf[outside] > 0).all()
    # distances stay exact point-to-mesh distances (not scaled by the winding number)
    import igl

    sq, _, _ = igl.point_mesh_squared_distance(p, np.asarray(mesh.vertices, np.float64), faces.astype(np.int64))
    np.testing.assert_allclose(np.abs(sdf), np.sqrt(sq), rtol=1e-5, atol=1e-7)
    # and a naive brute-force nearest surface sample agrees on a few points
    fi, bary = sample_surface(mesh.vertices, faces, 200_000, rng)
    dense = interpolate_surface(np.asarray(mesh.vertices), faces, fi, bary)
    for q, d in zip(p[:20], np.abs(sdf[:20])):
        assert abs(np.linalg.norm(dense - q, axis=-1).min() - d) < 5e-3


def test_winding_number_inside_outside():
    mesh = trimesh.creation.box(extents=[0.4, 0.4, 0.4])
    w = winding_number(mesh.vertices, mesh.faces, np.array([[0, 0, 0], [0.45, 0, 0.0]]))
    np.testing.assert_allclose(w, [1.0, 0.0], atol=1e-3)  # fast winding number is a close approximation


def test_surface_samples_lie_on_faces():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    fi, bary = sample_surface(mesh.vertices, mesh.faces, 1000, np.random.default_rng(0))
    assert (bary >= 0).all() and np.allclose(bary.sum(-1), 1, atol=1e-6)
    pts = interpolate_surface(np.asarray(mesh.vertices), mesh.faces, fi, bary)
    import igl

    sq, _, _ = igl.point_mesh_squared_distance(pts, np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64))
    assert np.sqrt(sq).max() < 1e-6


def test_bad_arguments():
    mesh = trimesh.creation.box()
    with pytest.raises(ValueError, match="points"):
        mesh_signed_distance(mesh.vertices, mesh.faces, np.zeros((3, 2)))
    with pytest.raises(ValueError, match="faces"):
        mesh_signed_distance(mesh.vertices, np.zeros((0, 3)), np.zeros((3, 3)))
