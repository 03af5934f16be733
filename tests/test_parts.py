"""Per-part summaries of point tracks (fourd.ops.parts) against loops, and the Kabsch property they are built for."""

from __future__ import annotations

import pytest
import torch

from fourd.ops.parts import weighted_part_mean
from fourd.ops.rotations import axis_angle_to_quaternion, quaternion_to_matrix


@pytest.mark.parametrize("b,t,n,k", [(1, 1, 5, 1), (2, 3, 7, 4)])
def test_weighted_part_mean_matches_loops(b, t, n, k):
    g = torch.Generator().manual_seed(b * 10 + k)
    weights = torch.rand(b, n, k, generator=g).softmax(-1)
    values = torch.randn(b, t, n, 6, generator=g)
    ref = torch.zeros(b, t, k, 6)
    for bi in range(b):
        for ti in range(t):
            for ki in range(k):
                ref[bi, ti, ki] = sum(weights[bi, i, ki] * values[bi, ti, i] for i in range(n)) / weights[bi, :, ki].sum()
    torch.testing.assert_close(weighted_part_mean(values, weights), ref)


def test_rigid_motion_features_recover_each_parts_motion_anywhere():
    """part_rigid_motion: with one-hot weights on two rigidly moving parts, the features are each part's centroid
    shift and rotation; the same motion of the same part placed elsewhere gives the same features; frame 0 is the
    identity."""
    from fourd.ops.parts import part_rigid_motion

    g = torch.Generator().manual_seed(3)
    n = 40
    rest = torch.rand(n, 3, generator=g) - 0.5
    labels = torch.arange(n) % 2
    weights = torch.nn.functional.one_hot(labels, 2).float()[None]
    rots = quaternion_to_matrix(axis_angle_to_quaternion(torch.tensor([[0.0, 0.0, 2.5], [0.5, -0.3, 0.2]])))
    shifts = torch.tensor([[0.1, 0.0, -0.2], [0.0, 0.3, 0.05]])

    def move(r):
        out = r.clone()
        for p in range(2):
            sel = labels == p
            c = r[sel].mean(0)
            out[sel] = (r[sel] - c) @ rots[p].T + c + shifts[p]
        return torch.stack([r, out])[None]

    feats = part_rigid_motion(move(rest), weights)[0]  # (T=2, K=2, 12)
    for p in range(2):
        torch.testing.assert_close(feats[1, p, :3], shifts[p], atol=1e-5, rtol=0)
        torch.testing.assert_close(feats[1, p, 3:].reshape(3, 3), rots[p], atol=1e-4, rtol=0)
        torch.testing.assert_close(feats[0, p, 3:].reshape(3, 3), torch.eye(3), atol=1e-5, rtol=0)
        assert feats[0, p, :3].abs().max() < 1e-6
    torch.testing.assert_close(part_rigid_motion(move(rest + torch.tensor([0.3, -0.2, 0.1])), weights), feats[None],
                               atol=1e-4, rtol=0)
    planar = torch.zeros(1, 2, 6, 3)  # a flat (rank-2) part: a rotation all the same, never a reflection
    planar[0, :, :, :2] = torch.rand(6, 2, generator=g)
    r = part_rigid_motion(planar, torch.ones(1, 6, 1))[0, 1, 0, 3:].reshape(3, 3)
    assert torch.linalg.det(r) == pytest.approx(1.0, abs=1e-4)


def test_nearest_rotation_of_a_scaled_rotation_and_of_a_reflection():
    from fourd.ops.parts import nearest_rotation

    r = quaternion_to_matrix(axis_angle_to_quaternion(torch.tensor([[0.3, -1.2, 0.7]])))[0]
    torch.testing.assert_close(nearest_rotation(2.5 * r), r, atol=1e-5, rtol=0)
    flipped = nearest_rotation(torch.diag(torch.tensor([1.0, 2.0, -3.0])))
    assert torch.linalg.det(flipped) == pytest.approx(1.0, abs=1e-5)
    torch.testing.assert_close(flipped @ flipped.T, torch.eye(3), atol=1e-5, rtol=0)
