"""The learned motion code reading part poses, and the keyframe poses as its teacher (fourd.ops.parts.part_poses,
part_pose_distance, LearnedMotion(reads="poses"), DeformationModule(teacher_weight=...))."""

from __future__ import annotations

from functools import partial

import pytest
import torch

from fourd.nn import DeformationNet, KeyframeMotion, LearnedMotion
from fourd.ops.parts import part_pose_distance, part_poses, part_rigid_motion, refine_part_motion
from fourd.ops.rotations import axis_angle_to_quaternion, matrix_to_quaternion, quaternion_to_matrix
from fourd.systems.deformation import DeformationModule

TINY = dict(num_parts=3, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2, unet_depth=2,
            unet_base_channels=4, classifier_hidden=[16])


def two_part_tracks(t: int = 4, n: int = 30, seed: int = 0):
    """Tracks of two rigid parts (one-hot weights), each turning and shifting over t frames."""
    g = torch.Generator().manual_seed(seed)
    rest = torch.rand(n, 3, generator=g) - 0.5
    labels = torch.arange(n) % 2
    frames = [rest]
    for i in range(1, t):
        out = rest.clone()
        for p in range(2):
            sel = labels == p
            c = rest[sel].mean(0)
            rot = quaternion_to_matrix(axis_angle_to_quaternion(torch.tensor([0.0, 0.3 * i * (p + 1), 0.1 * i])))
            out[sel] = (rest[sel] - c) @ rot.T + c + torch.tensor([0.05 * i, -0.02 * i * p, 0.0])
        frames.append(out)
    return torch.stack(frames)[None], torch.nn.functional.one_hot(labels, 2).float()[None]


def naive_pose_distance(rest, weights, centers, transforms, poses):
    b, t, k, _ = poses.shape
    total = 0.0
    for bi in range(b):
        for ti in range(t):
            for ni in range(rest.shape[1]):
                for ki in range(k):
                    x = rest[bi, ni] - centers[bi, ki]
                    pred = quaternion_to_matrix(transforms[bi, ti, ki, 3:]) @ x + transforms[bi, ti, ki, :3]
                    ref = poses[bi, ti, ki, 3:].reshape(3, 3) @ x + centers[bi, ki] + poses[bi, ti, ki, :3]
                    total += weights[bi, ni, ki] * (pred - ref).norm()
    return total / (b * t * rest.shape[1])


def test_part_poses_are_the_refined_kabsch_fits():
    tracks, weights = two_part_tracks()
    soft = (weights * 0.8 + 0.1).softmax(-1)
    for sweeps in (0, 2):
        torch.testing.assert_close(part_poses(tracks, soft, sweeps=sweeps),
                                   refine_part_motion(tracks, soft, part_rigid_motion(tracks, soft), sweeps=sweeps))


def test_pose_distance_is_zero_at_the_poses_and_matches_a_loop():
    tracks, weights = two_part_tracks()
    rest = tracks[:, 0]
    centers = (weights.transpose(1, 2) @ rest) / weights.sum(1)[..., None]  # (1, K, 3)
    poses = part_poses(tracks, weights)
    rot = poses[..., 3:].reshape(*poses.shape[:3], 3, 3)
    exact = torch.cat([centers[:, None] + poses[..., :3], matrix_to_quaternion(rot)], dim=-1)  # (1, T, K, 7)
    assert part_pose_distance(rest, weights, centers, exact, poses) < 1e-5
    g = torch.Generator().manual_seed(1)
    off = exact + 0.05 * torch.randn(exact.shape, generator=g)
    off[..., 3:] = off[..., 3:] / off[..., 3:].norm(dim=-1, keepdim=True)
    soft = torch.rand(weights.shape, generator=g).softmax(-1)
    got = part_pose_distance(rest, soft, centers, off, poses)
    assert got > 1e-3
    torch.testing.assert_close(got, naive_pose_distance(rest, soft, centers, off, poses), rtol=1e-4, atol=1e-6)
    # a part carrying no weight does not count
    one = torch.zeros_like(soft)
    one[..., 0] = 1.0
    moved = exact.clone()
    moved[:, :, 1, :3] += 0.3
    assert part_pose_distance(rest, one, centers, moved, poses) < 1e-5


def test_learned_code_reading_poses_builds_no_plane_encoder_and_reads_the_weights():
    net = DeformationNet(**TINY, motion=partial(LearnedMotion, latent_dim=6, reads="poses", pose_sweeps=1,
                                                decoder_layers=2, decoder_hidden=8))
    assert net.motion.encoder is None and net.motion.reads_weights
    assert net.motion.gru.input_size == 12 + 3
    g = torch.Generator().manual_seed(2)
    v = 0.3 * torch.rand(2, 5, 20, 3, generator=g)
    times = torch.linspace(0, 1, 5).expand(2, 5)
    out = net(v, times)
    assert out["motion"].shape == (2, 3, 6) and out["vertices"].shape == v.shape
    # the GRU reads exactly the refined poses of the tracks under the predicted rig
    rig = net.rig(v[:, 0])
    feats = net.motion.frame_features(v, rig)
    torch.testing.assert_close(feats, part_poses(v, rig.weights, sweeps=1))
    # tracks that are other points than the rig's (completion inputs) are rigged from their own frame 0
    other = 0.3 * torch.rand(2, 5, 11, 3, generator=g)
    assert net(v, times, motion_points=other)["motion"].shape == (2, 3, 6)
    with pytest.raises(ValueError, match="reads"):
        LearnedMotion(encoder={}, reads="tracks")


def _module(motion, **kwargs):
    net = DeformationNet(**TINY, motion=motion)
    return DeformationModule(net, optimizer=partial(torch.optim.Adam, lr=1e-3), **kwargs)


def test_teacher_term_trains_the_motion_code_alone():
    learned = partial(LearnedMotion, latent_dim=6, reads="poses", center_input=False, decoder_layers=2,
                      decoder_hidden=8)
    module = _module(learned, teacher_weight=2.0)
    tracks, _ = two_part_tracks(t=4, n=30)
    batch = {"vertices": tracks.expand(2, -1, -1, -1).contiguous(), "times": torch.linspace(0, 1, 4).expand(2, 4)}
    parts, out = module.losses(batch)
    plain, _ = _module(learned).losses(batch)
    assert "teacher" in parts and "teacher" not in plain
    torch.testing.assert_close(parts["loss"], parts["correspondence"] + 2.0 * parts["teacher"])
    # the teacher's gradient reaches the motion code; with a code that reads nothing of the rig but its (detached)
    # poses, never the skinning predictor
    module.zero_grad()
    parts["teacher"].backward()
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in module.net.motion.parameters())
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in module.net.skinning_predictor.parameters())
    with pytest.raises(ValueError, match="learns nothing"):
        _module(KeyframeMotion(keyframes=4), teacher_weight=1.0)
    with pytest.raises(ValueError, match="teacher_weight"):
        _module(learned, teacher_weight=-1.0)


def test_pose_transforms_skin_each_part_as_its_pose_moves_it():
    from fourd.ops.lbs import skin
    from fourd.ops.parts import pose_transforms

    tracks, weights = two_part_tracks(t=4, n=30)
    rest = tracks[:, 0]
    centers = (weights.transpose(1, 2) @ rest) / weights.sum(1)[..., None]
    poses = part_poses(tracks, weights)
    got = skin(rest, weights, centers, pose_transforms(poses, centers))  # (1, T, N, 3)
    for ti in range(4):  # the pose applied by hand to each point of its (one-hot) part
        for ni in range(rest.shape[1]):
            k = int(weights[0, ni].argmax())
            want = (poses[0, ti, k, 3:].reshape(3, 3) @ (rest[0, ni] - centers[0, k]) + centers[0, k]
                    + poses[0, ti, k, :3])
            torch.testing.assert_close(got[0, ti, ni], want, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(got, tracks, rtol=1e-4, atol=1e-4)  # rigid parts: the poses give the tracks back


def test_rig_through_poses_trains_the_rig_on_the_poses_and_the_code_on_the_rig_held_fixed():
    learned = partial(LearnedMotion, latent_dim=6, reads="planes", decoder_layers=2, decoder_hidden=8)
    module = _module(learned, rig_through="poses", teacher_weight=0.5)
    tracks, _ = two_part_tracks(t=4, n=30)
    batch = {"vertices": tracks.expand(2, -1, -1, -1).contiguous(), "times": torch.linspace(0, 1, 4).expand(2, 4)}
    parts, out = module.losses(batch)
    torch.testing.assert_close(parts["loss"], parts["correspondence"] + parts["rig_correspondence"]
                               + 0.5 * parts["teacher"])
    # the code's pass is the network's own forward (what inference animates with)
    torch.testing.assert_close(out["vertices"], module.net(batch["vertices"], batch["times"])["vertices"])

    def touched(loss):
        module.zero_grad()
        loss.backward(retain_graph=True)
        return ({n for n, p in module.net.skinning_predictor.named_parameters() if p.grad is not None
                 and p.grad.abs().sum() > 0},
                {n for n, p in module.net.motion.named_parameters() if p.grad is not None and p.grad.abs().sum() > 0})

    from fourd.nn.deformation import correspondence_distances

    rig_from_code, code_from_code = touched(correspondence_distances(out["vertices"], batch["vertices"]).mean())
    assert not rig_from_code and code_from_code  # the code's Eq. 4 holds the rig fixed
    rig_from_rig, code_from_rig = touched(parts["rig_correspondence"])
    assert rig_from_rig and not code_from_rig  # the rig's Eq. 4 reaches only the skinning predictor
    # the paper's training (rig_through=code): the code's Eq. 4 reaches the rig too
    plain = _module(learned)
    plain.load_state_dict(module.state_dict())
    p_parts, _ = plain.losses(batch)
    assert "rig_correspondence" not in p_parts
    torch.testing.assert_close(p_parts["correspondence"], parts["correspondence"])
    plain.zero_grad()
    p_parts["loss"].backward()  # Eq. 4 alone
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in plain.net.skinning_predictor.parameters())
    with pytest.raises(ValueError, match="rig_through"):
        _module(learned, rig_through="both")
    with pytest.raises(ValueError, match="learns nothing"):
        _module(KeyframeMotion(keyframes=4), rig_through="poses")
