"""The closed-form keyframe motion code (`fourd.nn.motion.keyframes`, ``motion=keyframes``) and its pieces."""

from __future__ import annotations

import pytest
import torch
from scipy.spatial.transform import Rotation

from fourd.nn import DeformationNet, KeyframeMotion, LearnedMotion
from fourd.nn.motion.keyframes import keyframe_weights
from fourd.ops.rotations import axis_angle_to_quaternion, quaternion_to_axis_angle, quaternion_to_matrix

TINY = dict(num_parts=2, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2, encoder_unet=False,
            classifier_hidden=[16])


def test_quaternion_to_axis_angle_matches_scipy_and_inverts():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(50, 4, generator=g, dtype=torch.float64)
    ref = Rotation.from_quat(q[:, [1, 2, 3, 0]].numpy()).as_rotvec()  # scipy: (x, y, z, w), angle in [0, pi]
    got = quaternion_to_axis_angle(q * 3.0)  # any scale, either sign
    torch.testing.assert_close(got, torch.from_numpy(ref), atol=1e-10, rtol=0)
    torch.testing.assert_close(quaternion_to_axis_angle(-q), got, atol=1e-10, rtol=0)
    small = torch.tensor([[1e-9, 2e-9, -1e-9]], dtype=torch.float64)
    torch.testing.assert_close(quaternion_to_axis_angle(axis_angle_to_quaternion(small)), small, atol=1e-15, rtol=0)
    assert quaternion_to_axis_angle(torch.tensor([1.0, 0, 0, 0])).abs().max() == 0


def _naive_keyframe_weights(t: float, f: int) -> list:
    """Reference: the two keyframes around t, weighed by distance (keyframe j at j / (f - 1))."""
    w = [0.0] * f
    if f == 1:
        return [1.0]
    pos = min(max(t, 0.0), 1.0) * (f - 1)
    lo = min(int(pos), f - 2)
    w[lo] += 1 - (pos - lo)
    w[lo + 1] += pos - lo
    return w


@pytest.mark.parametrize("f", [1, 2, 5, 16])
def test_keyframe_weights_match_naive(f):
    times = torch.tensor([-0.2, 0.0, 0.13, 0.5, 0.77, 1.0, 1.4], dtype=torch.float64)
    got = keyframe_weights(times, f)
    ref = torch.tensor([_naive_keyframe_weights(float(t), f) for t in times], dtype=torch.float64)
    torch.testing.assert_close(got, ref, atol=1e-12, rtol=0)
    with pytest.raises(ValueError, match="keyframes"):
        keyframe_weights(times, 0)


def _two_part_motion(frames: int, seed: int = 0):
    """Two halves of a point cloud (x < 0, x >= 0), each moving rigidly about its own centroid along its own path."""
    g = torch.Generator().manual_seed(seed)
    rest = torch.rand(80, 3, generator=g) - 0.5
    labels = (rest[:, 0] >= 0).long()
    t = torch.linspace(0, 1, frames)
    out = []
    for ti in t:
        moved = rest.clone()
        for p in range(2):
            sel = labels == p
            c = rest[sel].mean(0)
            rot = quaternion_to_matrix(axis_angle_to_quaternion(torch.tensor([0.0, 0.0, 1.2 if p else -0.7]) * ti))
            moved[sel] = (rest[sel] - c) @ rot.T + c + torch.tensor([0.2, 0.1 * p, 0.0]) * ti
        out.append(moved)
    return torch.stack(out)[None], labels, t[None]


def test_keyframe_code_reproduces_rigid_parts_exactly():
    """With one-hot skinning on two rigidly moving parts, the closed-form code skins the rest pose back onto every
    frame; keyframes interpolate between frames; the code has 6 numbers per keyframe; nothing of g_m or g_trans is
    built."""
    torch.manual_seed(0)
    net = DeformationNet(**TINY, motion=KeyframeMotion(keyframes=5))
    assert list(net.motion.parameters()) == [] and net.latent_dim == 30
    tracks, labels, times = _two_part_motion(5)
    weights = torch.nn.functional.one_hot(labels, 2).float()[None]
    from fourd.nn.skinning import Rig, part_centers

    rig = Rig(weights, part_centers(tracks[:, 0], weights))
    code = net.encode(tracks, rig)
    assert code.shape == (1, 2, 30)
    torch.testing.assert_close(code.reshape(1, 2, 5, 6)[:, :, 0], torch.zeros(1, 2, 6), atol=1e-6, rtol=0)
    torch.testing.assert_close(code.reshape(1, 2, 5, 6)[0, 1, -1, 3:], torch.tensor([0.0, 0.0, 1.2]), atol=1e-4,
                               rtol=0)
    got = net.animate(tracks[:, 0], code, times, rig)
    torch.testing.assert_close(got, tracks, atol=1e-4, rtol=0)
    # 9 frames encoded into 5 keyframes: the odd frames are keyframes, the even ones interpolated
    tracks9, _, times9 = _two_part_motion(9)
    code9 = net.encode(tracks9, rig)
    torch.testing.assert_close(code9, code, atol=1e-4, rtol=0)  # the same motion, sampled more densely
    between = net.animate(tracks9[:, 0], code9, times9, rig)
    torch.testing.assert_close(between[:, ::2], tracks9[:, ::2], atol=1e-4, rtol=0)
    assert (between[:, 1::2] - tracks9[:, 1::2]).norm(dim=-1).max() < 0.02  # a chord of a small arc


def test_keyframe_code_trains_the_rig_and_checks_its_settings():
    """The only parameters are the skinning predictor's and they learn through the skinning; the width is
    6 * keyframes, derived; the paper's default stays the learned code; the code reads the tracks' own weights."""
    torch.manual_seed(0)
    net = DeformationNet(**TINY, motion=KeyframeMotion(keyframes=3))
    assert net.latent_dim == 18
    tracks, _, times = _two_part_motion(3)
    out = net(tracks, times)
    out["vertices"].sub(tracks).norm(dim=-1).mean().backward()
    grads = [p.grad for p in net.skinning_predictor.classifier.parameters()]
    assert all(gr is not None for gr in grads) and sum(float(gr.abs().sum()) for gr in grads) > 0
    for bad, match in [(dict(keyframes=0), "keyframes"), (dict(code_sweeps=-1), "code_sweeps")]:
        with pytest.raises(ValueError, match=match):
            KeyframeMotion(**bad)
    assert isinstance(DeformationNet(**TINY).motion, LearnedMotion)
    from fourd.nn.skinning import Rig

    with pytest.raises(ValueError, match="rig.weights"):
        net.motion.encode(tracks, Rig(None, out["centers"].detach()))
    # other points than the rig's (completion): their weights are predicted from their own frame 0
    other = tracks[:, :, ::2]
    with torch.no_grad():
        want = net.motion.encode(other, Rig(net.skinning_weights(other[:, 0]), out["centers"]))
        torch.testing.assert_close(net.encode(other, net.rig(tracks[:, 0]), same_points=False), want)


def test_keyframe_code_runs_through_training_stage2_and_retargeting(tiny_checkpoints, tmp_path):
    """The quickstart's motion code end to end at tiny sizes: train.py trains its rig, stage 2 trains on its latent
    layout (4 parts x 6 * keyframes), its checkpoint loads safely back into the same net, generation skins with it,
    and a motion retargeted from a rigidly moving sequence moves the new shape the same way."""
    import numpy as np
    import trimesh
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from conftest import CONF_DIR, TINY_DIFFUSION, TINY_KEYFRAMES
    from fourd.data.formats import MeshSequence
    from fourd.pipeline.generate import generate
    from fourd.pipeline.retarget import retarget
    from fourd.stage1 import Stage1
    from fourd.pipeline.training import train
    from fourd.systems.diffusion import LatentDiffusionModule

    base = tiny_checkpoints["base"]
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        dfm = train(hydra_compose("train", base + ["model=deformation"] + TINY_KEYFRAMES),
                    tmp_path / "deformation")["last"]
        stage1 = [f"model.stage1.sdf={tiny_checkpoints['sdf']}", f"model.stage1.deformation={dfm}"]
        diff = train(hydra_compose("train", base + ["model=diffusion"] + TINY_DIFFUSION + stage1),
                     tmp_path / "diffusion")["last"]
    module = LatentDiffusionModule.load_from_checkpoint(diff)
    assert module.latent_dim == 16 + 4 * 18
    assert isinstance(module.stage1.deformation.motion, KeyframeMotion)
    for s in generate(module, 1, num_frames=4, resolution=16):
        assert s.error is not None or s.sequence.num_frames == 4
    rig_net = Stage1.from_checkpoints(None, dfm)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v = np.asarray(sphere.vertices, np.float32)
    shift = np.array([0.1, 0.0, -0.05], np.float32)
    moving = MeshSequence(np.stack([v + shift * t for t in np.linspace(0, 1, 5)]).astype(np.float32), sphere.faces)
    out = retarget(rig_net, shape_source=MeshSequence(v[None], sphere.faces), motion_source=moving, motion_points=200)
    np.testing.assert_allclose(out.vertices, moving.vertices, atol=5e-3)  # every part translates with the body
