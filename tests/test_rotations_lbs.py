"""Rotations, linear blend skinning and dual quaternion skinning against slow references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.transform import Rotation

from fourd.ops.lbs import dual_quaternion_skinning, linear_blend_skinning, skin, transforms_to_affine
from fourd.ops.rotations import (
    axis_angle_to_quaternion,
    matrix_to_quaternion,
    quaternion_apply,
    quaternion_conjugate,
    quaternion_multiply,
    quaternion_to_matrix,
)

SHAPES = [(1,), (7,), (3, 5)]


def scipy_matrix(q: torch.Tensor) -> torch.Tensor:
    """Reference rotation matrices from scipy (which is scalar-last)."""
    flat = q.reshape(-1, 4).double().numpy()
    mats = Rotation.from_quat(flat[:, [1, 2, 3, 0]]).as_matrix()
    return torch.from_numpy(mats).reshape(q.shape[:-1] + (3, 3))


@pytest.mark.parametrize("shape", SHAPES)
def test_quaternion_to_matrix_matches_scipy_and_normalises(shape):
    g = torch.Generator().manual_seed(0)
    q = torch.randn(shape + (4,), generator=g, dtype=torch.float64) * 3.0  # not unit
    assert torch.allclose(quaternion_to_matrix(q), scipy_matrix(q), atol=1e-12)


@pytest.mark.parametrize("shape", SHAPES)
def test_matrix_quaternion_round_trip(shape):
    g = torch.Generator().manual_seed(1)
    q = torch.randn(shape + (4,), generator=g, dtype=torch.float64)
    q = q / q.norm(dim=-1, keepdim=True)
    canonical = torch.where(q[..., :1] < 0, -q, q)
    back = matrix_to_quaternion(quaternion_to_matrix(q))
    assert (back[..., 0] >= 0).all()
    assert torch.allclose(back, canonical, atol=1e-10)
    assert torch.allclose(quaternion_to_matrix(back), quaternion_to_matrix(q), atol=1e-10)


def test_matrix_to_quaternion_near_half_turns():
    # w ~ 0 exercises the x, y and z pivot branches
    axes = torch.tensor([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 2.0, -3.0]], dtype=torch.float64)
    axes = axes / axes.norm(dim=-1, keepdim=True)
    for angle in (math.pi, math.pi - 1e-4, 0.0, 1e-5):
        q = axis_angle_to_quaternion(axes * angle)
        mat = quaternion_to_matrix(q)
        assert torch.allclose(quaternion_to_matrix(matrix_to_quaternion(mat)), mat, atol=1e-9)


def test_multiply_conjugate_apply_consistent_with_matrices():
    g = torch.Generator().manual_seed(2)
    a = torch.randn(6, 4, generator=g, dtype=torch.float64)
    b = torch.randn(6, 4, generator=g, dtype=torch.float64)
    a, b = a / a.norm(dim=-1, keepdim=True), b / b.norm(dim=-1, keepdim=True)
    ab = quaternion_multiply(a, b)
    assert torch.allclose(quaternion_to_matrix(ab), quaternion_to_matrix(a) @ quaternion_to_matrix(b), atol=1e-12)
    identity = quaternion_multiply(a, quaternion_conjugate(a))
    assert torch.allclose(identity, torch.tensor([1.0, 0, 0, 0], dtype=torch.float64).expand(6, 4), atol=1e-12)
    v = torch.randn(6, 3, generator=g, dtype=torch.float64)
    ref = (scipy_matrix(a) @ v[..., None]).squeeze(-1)
    assert torch.allclose(quaternion_apply(a * 2.5, v), ref, atol=1e-12)


def test_axis_angle_matches_scipy_and_zero_is_identity():
    g = torch.Generator().manual_seed(3)
    rv = torch.randn(10, 3, generator=g, dtype=torch.float64)
    q = axis_angle_to_quaternion(rv)
    ref = Rotation.from_rotvec(rv.numpy()).as_matrix()
    assert torch.allclose(quaternion_to_matrix(q), torch.from_numpy(ref), atol=1e-12)
    zero = torch.zeros(3, dtype=torch.float64, requires_grad=True)
    qz = axis_angle_to_quaternion(zero)
    assert torch.allclose(qz, torch.tensor([1.0, 0, 0, 0], dtype=torch.float64))
    qz.sum().backward()
    assert torch.isfinite(zero.grad).all()


def test_rotation_shape_errors_name_argument():
    with pytest.raises(ValueError, match="q must have shape"):
        quaternion_to_matrix(torch.zeros(3, 3))
    with pytest.raises(ValueError, match="matrix"):
        matrix_to_quaternion(torch.zeros(3, 4))


# ------------------------------------------------------------------------------------ skinning


def random_skin_inputs(b, n, k, t, seed, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    vertices = torch.rand(b, n, 3, generator=g, dtype=dtype) - 0.5
    weights = torch.softmax(3 * torch.randn(b, n, k, generator=g, dtype=dtype), dim=-1)
    centers = torch.rand(b, k, 3, generator=g, dtype=dtype) - 0.5
    trans = torch.randn(b, t, k, 3, generator=g, dtype=dtype) * 0.3
    quats = torch.randn(b, t, k, 4, generator=g, dtype=dtype)  # un-normalised on purpose
    return vertices, weights, centers, torch.cat([trans, quats], dim=-1)


def naive_lbs(vertices, weights, centers, transforms):
    b, n, _ = vertices.shape
    t, k = transforms.shape[1:3]
    out = torch.zeros(b, t, n, 3, dtype=vertices.dtype)
    for bi in range(b):
        for ti in range(t):
            rots = scipy_matrix(transforms[bi, ti, :, 3:])
            for ni in range(n):
                acc = torch.zeros(3, dtype=vertices.dtype)
                for ki in range(k):
                    moved = rots[ki] @ (vertices[bi, ni] - centers[bi, ki]) + transforms[bi, ti, ki, :3]
                    acc = acc + weights[bi, ni, ki] * moved
                out[bi, ti, ni] = acc
    return out


@pytest.mark.parametrize("b,n,k,t", [(1, 1, 1, 1), (2, 5, 3, 4), (1, 9, 6, 2), (3, 4, 2, 3)])
def test_lbs_matches_naive_loop(b, n, k, t):
    args = random_skin_inputs(b, n, k, t, seed=b * 100 + n)
    assert torch.allclose(linear_blend_skinning(*args), naive_lbs(*args), atol=1e-12)


def test_lbs_uses_weights_as_given():
    v, w, c, tr = random_skin_inputs(2, 6, 3, 2, seed=5)
    w = w * 1.7  # not normalised: Eq. 3 is linear in the weights
    assert torch.allclose(linear_blend_skinning(v, w, c, tr), naive_lbs(v, w, c, tr), atol=1e-12)


def test_affine_matrices_apply_transform():
    v, _, c, tr = random_skin_inputs(1, 4, 2, 1, seed=6)
    affine = transforms_to_affine(c, tr)[0, 0]  # (K, 3, 4)
    rots = scipy_matrix(tr[0, 0, :, 3:])
    for ki in range(2):
        x = v[0, 0]
        expect = rots[ki] @ (x - c[0, ki]) + tr[0, 0, ki, :3]
        assert torch.allclose(affine[ki, :, :3] @ x + affine[ki, :, 3], expect, atol=1e-12)


def identity_transforms(centers, t):
    b, k, _ = centers.shape
    quat = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=centers.dtype).expand(b, t, k, 4)
    return torch.cat([centers[:, None].expand(b, t, k, 3), quat], dim=-1)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_identity_transforms_return_input(method):
    v, w, c, _ = random_skin_inputs(2, 11, 5, 3, seed=7, dtype=torch.float32)
    out = skin(v, w, c, identity_transforms(c, 3), method=method)
    assert out.shape == (2, 3, 11, 3)
    assert torch.allclose(out, v[:, None].expand_as(out), atol=1e-6)


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_one_hot_weights_move_each_vertex_rigidly(method):
    b, n, k, t = 2, 12, 4, 3
    v, _, c, tr = random_skin_inputs(b, n, k, t, seed=8)
    labels = torch.randint(0, k, (b, n), generator=torch.Generator().manual_seed(9))
    w = torch.nn.functional.one_hot(labels, k).double()
    out = skin(v, w, c, tr, method=method)
    for bi in range(b):
        for ti in range(t):
            rots = scipy_matrix(tr[bi, ti, :, 3:])
            for ni in range(n):
                ki = labels[bi, ni]
                expect = rots[ki] @ (v[bi, ni] - c[bi, ki]) + tr[bi, ti, ki, :3]
                assert torch.allclose(out[bi, ti, ni], expect, atol=1e-10)


def pairwise(x):
    return (x[:, None] - x[None]).norm(dim=-1)


def test_single_part_is_exactly_rigid():
    v, _, c, tr = random_skin_inputs(1, 30, 1, 2, seed=10)
    w = torch.ones(1, 30, 1, dtype=torch.float64)
    for method in ("lbs", "dqs"):
        out = skin(v, w, c, tr, method=method)
        # pairwise distances are preserved by a rigid motion
        d0 = pairwise(v[0])
        for ti in range(2):
            assert torch.allclose(pairwise(out[0, ti]), d0, atol=1e-10)


def test_dqs_equals_lbs_when_rotations_agree_and_ignores_quaternion_sign():
    v, w, c, tr = random_skin_inputs(2, 10, 3, 2, seed=11)
    shared = tr[:, :, :1, 3:].expand(-1, -1, 3, -1)
    same_rot = torch.cat([tr[..., :3], shared], dim=-1)
    assert torch.allclose(
        dual_quaternion_skinning(v, w, c, same_rot), linear_blend_skinning(v, w, c, same_rot), atol=1e-10
    )
    flipped = tr.clone()
    flipped[:, :, 1, 3:] *= -1.0  # same rotation, other hemisphere
    assert torch.allclose(dual_quaternion_skinning(v, w, c, flipped), dual_quaternion_skinning(v, w, c, tr), atol=1e-10)


def cylinder(levels=21, sections=32, radius=0.1, height=1.0):
    z = np.linspace(-height / 2, height / 2, levels)
    ang = np.linspace(0, 2 * np.pi, sections, endpoint=False)
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang)], axis=-1)
    verts = [np.concatenate([ring, np.full((sections, 1), zi)], axis=1) for zi in z]
    verts = np.concatenate(verts + [np.array([[0, 0, z[0]], [0, 0, z[-1]]])], axis=0)
    faces = []
    for li in range(levels - 1):
        for s in range(sections):
            a, b = li * sections + s, li * sections + (s + 1) % sections
            c, d = a + sections, b + sections
            faces += [[a, b, d], [a, d, c]]
    bottom, top = levels * sections, levels * sections + 1
    for s in range(sections):
        faces.append([bottom, (s + 1) % sections, s])
        off = (levels - 1) * sections
        faces.append([top, off + s, off + (s + 1) % sections])
    mesh = trimesh.Trimesh(verts, np.array(faces), process=False)
    assert mesh.is_watertight
    if mesh.volume < 0:
        mesh.invert()
    return mesh


def test_dqs_keeps_volume_better_than_lbs_under_twist():
    mesh = cylinder()
    v = torch.tensor(mesh.vertices, dtype=torch.float64)[None]
    z = v[0, :, 2]
    w1 = ((z + 0.25) / 0.5).clamp(0, 1)
    w1 = w1 * w1 * (3 - 2 * w1)  # smoothstep blend across the middle
    w = torch.stack([1 - w1, w1], dim=-1)[None]  # (1, N, 2)
    centers = torch.zeros(1, 2, 3, dtype=torch.float64)  # joint at the middle
    twist = axis_angle_to_quaternion(torch.tensor([0.0, 0.0, math.radians(150)], dtype=torch.float64))
    quats = torch.stack([torch.tensor([1.0, 0, 0, 0], dtype=torch.float64), twist])
    tr = torch.cat([centers[:, None], quats[None, None]], dim=-1)  # (1, 1, 2, 7)
    rest = mesh.volume
    vol = {}
    for method in ("lbs", "dqs"):
        out = skin(v, w, centers, tr, method=method)[0, 0].numpy()
        vol[method] = trimesh.Trimesh(out, mesh.faces, process=False).volume
    assert abs(vol["dqs"] - rest) / rest < 0.02
    assert abs(vol["lbs"] - rest) / rest > 0.1  # the candy-wrapper collapse
    assert abs(vol["dqs"] - rest) < abs(vol["lbs"] - rest)


def test_skin_shape_errors_and_method():
    v, w, c, tr = random_skin_inputs(2, 5, 3, 2, seed=12)
    with pytest.raises(ValueError, match="centers has K=3.*weights has K=2"):
        linear_blend_skinning(v, w[:, :, :2], c, tr)
    with pytest.raises(ValueError, match="vertices must have shape"):
        linear_blend_skinning(v[0], w, c, tr)
    with pytest.raises(ValueError, match="transforms"):
        linear_blend_skinning(v, w, c, tr[..., :6])
    with pytest.raises(ValueError, match="centers"):
        dual_quaternion_skinning(v, w, c[:1], tr)
    with pytest.raises(ValueError, match="method"):
        skin(v, w, c, tr, method="nope")


@pytest.mark.parametrize("method", ["lbs", "dqs"])
def test_skinning_gradients_flow(method):
    v, w, c, tr = random_skin_inputs(1, 6, 3, 2, seed=13, dtype=torch.float32)
    w.requires_grad_(True)
    tr.requires_grad_(True)
    c.requires_grad_(True)
    skin(v, w, c, tr, method=method).square().sum().backward()
    for x in (w, tr, c):
        assert x.grad is not None and torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
