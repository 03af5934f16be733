"""`fourd.ops.parts.refine_part_motion`: the parts' motions refitted to their blend (``model.net.motion.code_sweeps`` of the keyframe code)."""

from __future__ import annotations

import pytest
import torch

from fourd.nn import DeformationNet, KeyframeMotion
from fourd.nn.skinning import Rig, part_centers
from fourd.ops.lbs import linear_blend_skinning
from fourd.ops.parts import part_rigid_motion, refine_part_motion
from fourd.ops.rotations import axis_angle_to_quaternion, matrix_to_quaternion, quaternion_to_matrix


def _blended_motion(seed: int = 0, b: int = 2, t: int = 4, n: int = 300, k: int = 4):
    """Tracks made by linear blend skinning of a cloud with smooth soft weights (every point owned by several
    parts) and random rigid motions about the weighted centres: what the blend can reproduce exactly."""
    g = torch.Generator().manual_seed(seed)
    rest = torch.rand(b, n, 3, generator=g) - 0.5
    anchors = torch.rand(b, 1, k, 3, generator=g) - 0.5
    weights = (-(rest[:, :, None] - anchors).square().sum(-1) / 0.05).softmax(-1)  # (B, N, K)
    centers = part_centers(rest, weights)
    axis = torch.nn.functional.normalize(torch.randn(b, t, k, 3, generator=g), dim=-1)
    angle = 0.8 * torch.rand(b, t, k, 1, generator=g)
    shift = 0.1 * torch.randn(b, t, k, 3, generator=g)
    angle[:, 0], shift[:, 0] = 0.0, 0.0
    transforms = torch.cat([centers[:, None] + shift, axis_angle_to_quaternion(axis * angle)], dim=-1)
    return linear_blend_skinning(rest, weights, centers, transforms), weights, centers


def _skin_error(tracks, weights, centers, motion) -> float:
    """The sum of squared distances of the blend of ``motion`` (B, T, K, 12) from the tracks (what the refinement
    minimises), computed the slow, direct way: transforms, then linear blend skinning."""
    b, t, k, _ = motion.shape
    quat = matrix_to_quaternion(motion[..., 3:].reshape(b, t, k, 3, 3))
    transforms = torch.cat([centers[:, None] + motion[..., :3], quat], dim=-1)
    pred = linear_blend_skinning(tracks[:, 0], weights, centers, transforms)
    return float((pred - tracks).square().sum())


def test_refinement_never_worsens_the_blend_and_converges_to_the_motion_that_made_it():
    tracks, weights, centers = _blended_motion()
    kabsch = part_rigid_motion(tracks, weights)
    errors = [_skin_error(tracks, weights, centers, refine_part_motion(tracks, weights, kabsch, sweeps=s))
              for s in (0, 1, 2, 5, 30)]
    assert errors[0] > 0.1  # each part's own fit is not the best blend where parts overlap
    assert all(later <= earlier * (1 + 1e-4) for earlier, later in zip(errors, errors[1:]))
    assert errors[2] < 0.05 * errors[0] and errors[-1] < 1e-3 * errors[0]


def test_one_part_is_its_kabsch_fit_and_frame_zero_stays_the_identity():
    tracks, _, _ = _blended_motion(seed=1, k=3)
    ones = torch.ones(tracks.shape[0], tracks.shape[2], 1)
    kabsch = part_rigid_motion(tracks, ones)
    torch.testing.assert_close(refine_part_motion(tracks, ones, kabsch, sweeps=3), kabsch, atol=1e-5, rtol=0)
    _, weights, _ = _blended_motion(seed=1, k=3)
    refined = refine_part_motion(tracks, weights, part_rigid_motion(tracks, weights), sweeps=2)
    torch.testing.assert_close(refined[:, 0, :, :3], torch.zeros_like(refined[:, 0, :, :3]), atol=1e-5, rtol=0)
    eye = torch.eye(3).expand(*refined.shape[:1], refined.shape[2], 3, 3)
    torch.testing.assert_close(refined[:, 0, :, 3:].reshape(eye.shape), eye, atol=1e-5, rtol=0)


def test_each_update_is_the_exact_minimiser_for_its_part():
    """After a sweep, nudging the last-updated part's rotation or displacement (the others fixed) never lowers the
    blend's squared error: its block was solved exactly (a brute-force check of the closed form)."""
    tracks, weights, centers = _blended_motion(seed=2, b=1, t=2, k=3)
    refined = refine_part_motion(tracks, weights, part_rigid_motion(tracks, weights), sweeps=1)
    best = _skin_error(tracks, weights, centers, refined)
    g = torch.Generator().manual_seed(0)
    last = weights.shape[-1] - 1
    for _ in range(20):
        nudged = refined.clone()
        nudged[0, 1, last, :3] += 1e-3 * torch.randn(3, generator=g)
        turn = quaternion_to_matrix(axis_angle_to_quaternion(1e-3 * torch.randn(3, generator=g)))
        nudged[0, 1, last, 3:] = (turn @ refined[0, 1, last, 3:].reshape(3, 3)).reshape(9)
        assert _skin_error(tracks, weights, centers, nudged) >= best * (1 - 1e-5)


def test_parts_with_almost_no_weight_keep_their_motion_and_bad_sweeps_are_refused():
    tracks, weights, _ = _blended_motion(seed=3, k=3)
    weights = torch.cat([weights, torch.full_like(weights[..., :1], 1e-4)], dim=-1)
    weights = weights / weights.sum(-1, keepdim=True)
    kabsch = part_rigid_motion(tracks, weights)
    refined = refine_part_motion(tracks, weights, kabsch, sweeps=2)
    torch.testing.assert_close(refined[..., 3, :], kabsch[..., 3, :])
    assert (refined[..., :3, :] - kabsch[..., :3, :]).abs().max() > 1e-3
    with pytest.raises(ValueError, match="sweeps"):
        refine_part_motion(tracks, weights, kabsch, sweeps=-1)


def test_the_keyframe_code_with_sweeps_skins_closer():
    tiny = dict(num_parts=4, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                encoder_unet=False, classifier_hidden=[16])
    tracks, weights, centers = _blended_motion(seed=4, b=1, t=3)
    times = torch.linspace(0, 1, 3)[None]
    rig = Rig(weights, centers)
    errors = []
    for sweeps in (0, 3):
        torch.manual_seed(0)
        net = DeformationNet(**tiny, motion=KeyframeMotion(keyframes=3, code_sweeps=sweeps))
        pred = net.animate(tracks[:, 0], net.encode(tracks, rig), times, rig)
        errors.append(float((pred - tracks).norm(dim=-1).mean()))
    assert errors[1] < 0.5 * errors[0]


def _slow_refine(points, weights, motion, sweeps, min_mass=1e-3):
    """Reference: the block updates written point by point (residual targets of every point, then a weighted
    Kabsch of them), with the blend kept up to date after each part."""
    from fourd.ops.parts import nearest_rotation

    x, w = points.double(), weights.double()
    b, t, n, _ = x.shape
    k_parts = w.shape[-1]
    v0 = x[:, 0]
    centers = (w[..., None] * v0[:, :, None]).sum(1) / w.sum(1)[..., None]  # (B, K, 3)
    disp = motion[..., :3].double().clone()
    rot = motion[..., 3:].double().reshape(b, t, k_parts, 3, 3).clone()

    def moved(k):
        return torch.einsum("btij,bnj->btni", rot[:, :, k], v0 - centers[:, None, k]) + \
            (centers[:, None, k] + disp[:, :, k])[:, :, None]

    blend = sum(w[:, None, :, k, None] * moved(k) for k in range(k_parts))
    for _ in range(sweeps):
        for k in range(k_parts):
            a = w[..., k]
            for bi in range(b):
                if float(a[bi].square().sum()) / n < min_mass:
                    continue
                old = moved(k)[bi]
                q = x[bi] - blend[bi] + a[bi, None, :, None] * old  # (T, N, 3)
                m = float(a[bi].square().sum())
                p = (a[bi, :, None] ** 2 * v0[bi]).sum(0) / m
                q_bar = (a[bi, None, :, None] * q).sum(1) / m  # (T, 3)
                src = a[bi, :, None] * (v0[bi] - p)
                dst = q - a[bi, None, :, None] * q_bar[:, None]
                r = nearest_rotation(torch.einsum("tni,nj->tij", dst, src))
                shift = q_bar - torch.einsum("tij,j->ti", r, p)
                rot[bi, :, k] = r
                disp[bi, :, k] = shift + torch.einsum("tij,j->ti", r, centers[bi, k]) - centers[bi, k]
                blend[bi] = blend[bi] + a[bi, None, :, None] * (moved(k)[bi] - old)
    return torch.cat([disp, rot.reshape(b, t, k_parts, 9)], dim=-1)


def test_moment_updates_match_the_point_by_point_reference():
    tracks, weights, _ = _blended_motion(seed=5, b=2, t=3, n=120, k=4)
    weights = torch.cat([weights[..., :3], torch.full_like(weights[..., :1], 1e-4)], dim=-1)  # one part unused
    weights = weights / weights.sum(-1, keepdim=True)
    start = part_rigid_motion(tracks, weights)
    for sweeps in (1, 3):
        fast = refine_part_motion(tracks, weights, start, sweeps=sweeps)
        torch.testing.assert_close(fast.double(), _slow_refine(tracks, weights, start, sweeps), atol=2e-4, rtol=0)
