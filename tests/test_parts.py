"""Per-part motion statistics (fourd.ops.parts) against loops, and the Kabsch property they are built for."""

from __future__ import annotations

import pytest
import torch

from fourd.nn import DeformationNet
from fourd.ops.parts import part_motion_statistics, weighted_part_mean
from fourd.ops.rotations import axis_angle_to_quaternion, quaternion_to_matrix


def _loop_statistics(points, weights):
    b, t, n, _ = points.shape
    k = weights.shape[-1]
    out = torch.zeros(b, t, k, 12, dtype=torch.float64)
    for bi in range(b):
        for ki in range(k):
            w = weights[bi, :, ki].double()
            p0 = sum(w[i] * points[bi, 0, i].double() for i in range(n)) / w.sum()
            h0 = sum(w[i] * torch.outer(points[bi, 0, i].double() - p0, points[bi, 0, i].double() - p0)
                     for i in range(n)) / w.sum()
            for ti in range(t):
                x = points[bi, ti].double()
                p = sum(w[i] * x[i] for i in range(n)) / w.sum()
                h = sum(w[i] * torch.outer(x[i] - p, points[bi, 0, i].double() - p0) for i in range(n)) / w.sum()
                out[bi, ti, ki] = torch.cat([p, (h / torch.trace(h0)).reshape(9)])
    return out


@pytest.mark.parametrize("b,t,n,k", [(1, 1, 5, 1), (2, 3, 7, 4)])
def test_statistics_match_loops(b, t, n, k):
    g = torch.Generator().manual_seed(b * 10 + k)
    points = torch.rand(b, t, n, 3, generator=g) - 0.5
    weights = torch.rand(b, n, k, generator=g).softmax(-1)
    got = part_motion_statistics(points, weights)
    torch.testing.assert_close(got.double(), _loop_statistics(points, weights), atol=1e-5, rtol=1e-4)
    values = torch.randn(b, t, n, 6, generator=g)
    ref = torch.einsum("bnk,btnc->btkc", weights, values) / weights.sum(1)[:, None, :, None]
    torch.testing.assert_close(weighted_part_mean(values, weights), ref)


def test_rigid_part_gives_its_rotation_and_translation():
    """Two parts moving rigidly (one-hot weights): the centroid moves by the part's motion and the polar factor
    of the normalised cross-covariance is the part's rotation (Kabsch)."""
    g = torch.Generator().manual_seed(0)
    n = 40
    rest = torch.rand(n, 3, generator=g) - 0.5
    labels = torch.arange(n) % 2
    weights = torch.nn.functional.one_hot(labels, 2).float()[None]  # (1, N, 2)
    rots = quaternion_to_matrix(axis_angle_to_quaternion(torch.tensor([[0.0, 0.0, 0.8], [0.5, -0.3, 0.2]])))
    shifts = torch.tensor([[0.1, 0.0, -0.2], [0.0, 0.3, 0.05]])
    moved = rest.clone()
    for p in range(2):
        sel = labels == p
        c = rest[sel].mean(0)
        moved[sel] = (rest[sel] - c) @ rots[p].T + c + shifts[p]
    stats = part_motion_statistics(torch.stack([rest, moved])[None], weights)[0]  # (T=2, K=2, 12)
    for p in range(2):
        sel = labels == p
        torch.testing.assert_close(stats[1, p, :3], rest[sel].mean(0) + shifts[p], atol=1e-5, rtol=0)
        h = stats[1, p, 3:].reshape(3, 3).double()
        u, _, vh = torch.linalg.svd(h)
        torch.testing.assert_close(u @ vh, rots[p].double(), atol=1e-4, rtol=0)
        # frame 0: the normalised rest covariance has trace 1
        assert abs(float(torch.trace(stats[0, p, 3:].reshape(3, 3))) - 1.0) < 1e-5


def test_parts_pooling_net_shapes_and_gradients():
    net = DeformationNet(num_parts=4, latent_dim=8, plane_channels=4, classifier_hidden=[16], decoder_layers=3,
                         decoder_hidden=16, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                         encoder_unet=False, motion_pooling="parts", time_frequencies=3)
    g = torch.Generator().manual_seed(1)
    v = (torch.rand(2, 1, 30, 3, generator=g) - 0.5) + 0.05 * torch.randn(2, 4, 1, 3, generator=g).cumsum(1)
    times = torch.linspace(0, 1, 4).expand(2, 4)
    out = net(v, times)
    assert out["motion"].shape == (2, 4, 8) and out["vertices"].shape == (2, 4, 30, 3)
    # weights=None predicts them from frame 0: the same motion feature as passing them
    torch.testing.assert_close(net.encode_motion(v, out["centers"]), out["motion"])
    out["vertices"].sum().backward()
    assert net.classifier[0].weight.grad.abs().sum() > 0 and net.gru.weight_ih_l0.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="weights must have shape"):
        net.encode_motion(v, out["centers"], weights=out["weights"][:, :5])
    with pytest.raises(ValueError, match="motion_pooling"):
        DeformationNet(motion_pooling="joints")
    assert net.time_features(times).shape == (2, 4, 7)
    torch.testing.assert_close(net.time_features(times)[..., 1:4], torch.sin(torch.pi * times[..., None] * torch.arange(1.0, 4.0)))


def test_statistics_only_motion_encoder():
    """motion_planes=False: no per-frame encoder; the motion feature still sees the motion (two different
    motions of the same rest shape give different features) and is invariant to the points' order."""
    kw = dict(num_parts=3, latent_dim=6, plane_channels=4, classifier_hidden=[8], decoder_layers=2, decoder_hidden=8,
              plane_resolution=8, encoder_hidden=8, encoder_blocks=2, encoder_unet=False)
    net = DeformationNet(motion_pooling="parts", motion_planes=False, **kw)
    assert net.motion_encoder is None
    g = torch.Generator().manual_seed(2)
    rest = torch.rand(1, 1, 25, 3, generator=g) - 0.5
    a = torch.cat([rest, rest + 0.1], dim=1)
    b = torch.cat([rest, rest - 0.1], dim=1)
    centers = torch.zeros(1, 3, 3)
    ma, mb = net.encode_motion(a, centers), net.encode_motion(b, centers)
    assert (ma - mb).abs().max() > 1e-4
    perm = torch.randperm(25, generator=g)
    torch.testing.assert_close(net.encode_motion(a[:, :, perm], centers), ma, atol=1e-5, rtol=1e-4)
    with pytest.raises(ValueError, match="motion_planes=False needs"):
        DeformationNet(motion_planes=False, **kw)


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
