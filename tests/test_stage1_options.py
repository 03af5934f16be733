"""Issue 15's stage-1 loss options: each changes what it should on a tiny case, and is off by default."""

from __future__ import annotations

import math

import hydra
import numpy as np
import pytest
import torch

from fourd.nn import DeformationNet
from fourd.systems.deformation import DeformationModule, articulation_scale, part_usage_kl

TINY = dict(num_parts=4, latent_dim=8, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
            encoder_unet=False, classifier_hidden=[16], decoder_layers=2, decoder_hidden=16)


def test_part_usage_kl_values():
    k = 4
    uniform = torch.full((2, 10, k), 1 / k)
    assert float(part_usage_kl(uniform)) == pytest.approx(0.0, abs=1e-6)
    one = torch.zeros(1, 10, k)
    one[..., 2] = 1
    assert float(part_usage_kl(one)) == pytest.approx(math.log(k), rel=1e-5)
    with pytest.raises(ValueError, match="weights"):
        part_usage_kl(torch.ones(10, k))


def _usage_after_training(weight: float) -> float:
    torch.manual_seed(0)
    module = DeformationModule(DeformationNet(**TINY), optimizer=lambda p: torch.optim.Adam(p, lr=1e-2),
                               usage_weight=weight)
    g = torch.Generator().manual_seed(1)
    v = (torch.rand(2, 1, 64, 3, generator=g) - 0.5).expand(2, 3, 64, 3).clone()
    v[:, 1:] += 0.05  # a translation every part can explain: Eq. 4 alone has no reason to spread the parts
    batch = {"vertices": v, "times": torch.linspace(0, 1, 3).expand(2, 3)}
    opt = module.optimizer_factory(module.parameters())
    for _ in range(30):
        parts, _ = module.losses(batch)
        opt.zero_grad()
        parts["loss"].backward()
        opt.step()
    with torch.no_grad():
        return float(part_usage_kl(module.net.skinning_weights(v[:, 0])))


def test_usage_weight_spreads_the_parts():
    assert "usage_kl" not in DeformationModule(DeformationNet(**TINY), optimizer=torch.optim.Adam).losses(
        {"vertices": torch.rand(1, 2, 16, 3) - 0.5, "times": torch.tensor([[0.0, 1.0]])})[0]
    off, on = _usage_after_training(0.0), _usage_after_training(1.0)
    assert on < 0.5 * off, (on, off)
    with pytest.raises(ValueError, match="usage_weight"):
        DeformationModule(DeformationNet(**TINY), optimizer=torch.optim.Adam, usage_weight=-1)


def test_paper_deformation_config_keeps_plain_eq4(compose):
    """model=deformation without an experiment: the paper's softmax skinning and loss; the quickstart's CPU choices
    live in its experiment config."""
    cfg = compose("train", ["model=deformation"])
    net = cfg.model.net
    assert (net.skinning_prior, net.skinning_temperature, cfg.model.usage_weight) == ("none", 1.0, 0.0)
    assert (net.motion_encoder, net.motion_pooling, net.part_features, net.decoder_init) == \
        ("gru", "centers", "moments", "default")
    module = hydra.utils.instantiate(cfg.model)
    assert module.usage_weight == 0.0 and module.net.skinning_prior == "none"


def _loop_resample(seq, frames):
    """Naive reference: numpy's interp per (batch, channel) over evenly spaced frame positions."""
    import numpy as np

    b, t, c = seq.shape
    out = np.zeros((b, frames, c))
    src, dst = np.arange(t), np.linspace(0, t - 1, frames)
    for bi in range(b):
        for ci in range(c):
            out[bi, :, ci] = np.interp(dst, src, seq[bi, :, ci].double().numpy())
    return torch.as_tensor(out)


@pytest.mark.parametrize("t,frames", [(16, 16), (9, 16), (16, 5), (1, 4), (2, 2), (7, 1)])
def test_resample_frames_matches_interp(t, frames):
    from fourd.nn.deformation import resample_frames

    seq = torch.randn(3, t, 5, generator=torch.Generator().manual_seed(t * 31 + frames))
    got = resample_frames(seq, frames)
    assert got.shape == (3, frames, 5)
    torch.testing.assert_close(got.double(), _loop_resample(seq, frames), atol=1e-5, rtol=1e-5)
    if t == frames:
        assert got is seq
    with pytest.raises(ValueError, match="seq"):
        resample_frames(seq[0], frames)


def test_mlp_motion_encoder_reads_every_frame_and_any_frame_count():
    """motion_encoder=mlp: m depends on every frame (a change in the middle frame changes it), accepts another T
    than motion_frames, trains its MLP, and the paper's default stays the GRU."""
    torch.manual_seed(0)
    kw = dict(TINY, motion_pooling="parts", motion_planes=False)
    net = DeformationNet(**kw, motion_encoder="mlp", motion_frames=6, motion_hidden=[32])
    assert not hasattr(net, "gru") and DeformationNet(**TINY).gru is not None
    g = torch.Generator().manual_seed(2)
    v = torch.rand(2, 6, 30, 3, generator=g) - 0.5
    rig = net.rig(v[:, 0])
    m = net.encode(v, rig)
    assert m.shape == (2, 4, 8)
    moved = v.clone()
    moved[:, 3] += 0.1
    assert (net.encode(moved, rig) - m).abs().max() > 1e-4
    assert net.encode(v[:, :4], rig).shape == (2, 4, 8)  # T = 4 resampled to 6
    out = net(v, torch.linspace(0, 1, 6).expand(2, 6))
    out["vertices"].sum().backward()
    assert net.motion_mlp[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="motion_encoder"):
        DeformationNet(**TINY, motion_encoder="lstm")
    with pytest.raises(ValueError, match="motion_frames"):
        DeformationNet(**TINY, motion_encoder="mlp", motion_frames=0)


class _FixedField(torch.nn.Module):
    """Stands in for SDFNet: returns a given field at the query points."""

    def __init__(self, field):
        super().__init__()
        self.field = field
        self.weight = torch.nn.Parameter(torch.zeros(()))

    def forward(self, v0, query):
        return {"sdf": self.field(query) + self.weight, "latent": torch.zeros(len(query), 1)}


def test_sign_term_value_and_what_it_pays_for():
    """sign_weight: the term is the BCE of sigmoid(-f / T) against the inside (closed form), adds to Eq. 1 with its
    weight, is absent at weight 0, and prices the sign on a thin part: a field that is +|d| there (an unsigned
    distance) is almost free under L1 but costly under the sign term."""
    from fourd.systems.sdf import SDFModule

    g = torch.Generator().manual_seed(0)
    query = torch.rand(2, 400, 3, generator=g) - 0.5
    slab = query[..., 0].abs() - 0.01  # a slab 0.02 thick: negative inside

    def batch():
        return {"vertices": torch.zeros(2, 1, 5, 3), "sdf_points": query, "sdf_values": slab}

    opt = lambda p: torch.optim.Adam(p)  # noqa: E731
    true = SDFModule(_FixedField(lambda q: q[..., 0].abs() - 0.01), optimizer=opt, sign_weight=0.5,
                     sign_temperature=0.005)
    unsigned = SDFModule(_FixedField(lambda q: (q[..., 0].abs() - 0.01).abs()), optimizer=opt, sign_weight=0.5,
                         sign_temperature=0.005)
    parts = unsigned.losses(batch())
    inside = (slab < 0).float()
    logits = -(slab.abs()) / 0.005
    logsig = torch.nn.functional.logsigmoid
    expect = -(inside * logsig(logits) + (1 - inside) * logsig(-logits)).mean()  # log(1 - sigmoid(x)) = logsig(-x)
    torch.testing.assert_close(parts["sign"], expect)
    torch.testing.assert_close(parts["loss"], parts["sdf_l1"] + 0.5 * parts["sign"])
    exact = true.losses(batch())
    assert float(parts["sdf_l1"] - exact["sdf_l1"]) < 0.001  # L1: an unsigned field is nearly as good
    assert float(parts["sign"] - exact["sign"]) > 0.005  # the sign term tells them apart
    plain = SDFModule(_FixedField(lambda q: q[..., 0].abs()), optimizer=opt).losses(batch())
    assert "sign" not in plain and torch.equal(plain["loss"], plain["sdf_l1"])
    with pytest.raises(ValueError, match="sign_weight"):
        SDFModule(_FixedField(lambda q: q[..., 0]), optimizer=opt, sign_weight=-1.0)
    with pytest.raises(ValueError, match="sign_temperature"):
        SDFModule(_FixedField(lambda q: q[..., 0]), optimizer=opt, sign_temperature=0.0)


def test_shape_frames_all_reads_one_frame_per_item_with_its_own_samples():
    """shape_frames=all: in training each item is one random frame, its encoder input and SDF samples from that same
    frame, and over steps every frame is drawn; in eval (validation) and with shape_frames=first it is frame 0;
    'all' without per-frame SDF samples, or samples whose frame count differs from the input's, is an error."""
    from fourd.systems.sdf import SDFModule

    B, T, V, P = 3, 5, 4, 6
    frame = torch.arange(T, dtype=torch.float32)  # every array of frame t holds the value t
    batch = {"vertices": frame.view(1, T, 1, 1).expand(B, T, V, 3).clone(),
             "sdf_points": frame.view(1, T, 1, 1).expand(B, T, P, 3).clone(),
             "sdf_values": frame.view(1, T, 1).expand(B, T, P).clone()}
    opt = lambda p: torch.optim.Adam(p)  # noqa: E731
    module = SDFModule(_FixedField(lambda q: q[..., 0]), optimizer=opt, shape_frames="all").train()
    drawn = set()
    for _ in range(40):
        v, q, s = module.shapes(batch)
        assert v.shape == (B, V, 3) and q.shape == (B, P, 3) and s.shape == (B, P)
        t = v[:, 0, 0]
        assert torch.equal(q[:, 0, 0], t) and torch.equal(s[:, 0], t)  # one frame for the input and the samples
        drawn |= set(t.long().tolist())
    assert drawn == set(range(T))
    module.eval()
    assert all(float(x.max()) == 0.0 for x in module.shapes(batch))
    first = SDFModule(_FixedField(lambda q: q[..., 0]), optimizer=opt).train()
    assert all(float(x.max()) == 0.0 for x in first.shapes(batch))
    frame0 = {"vertices": batch["vertices"], "sdf_points": batch["sdf_points"][:, 0], "sdf_values": batch["sdf_values"][:, 0]}
    assert all(float(x.max()) == 0.0 for x in first.shapes(frame0))
    with pytest.raises(ValueError, match="sdf_all_frames"):
        module.train().shapes(frame0)
    with pytest.raises(ValueError, match="sdf_points"):
        module.shapes({**batch, "vertices": batch["vertices"][:, :2]})
    with pytest.raises(ValueError, match="shape_frames"):
        SDFModule(_FixedField(lambda q: q[..., 0]), optimizer=opt, shape_frames="random")


def _naive_articulation(v):
    """Reference: per frame, scipy's best rotation of the centred rest cloud onto the centred frame, then the mean
    distance of the tracks from that rigid motion."""
    from scipy.spatial.transform import Rotation

    out = []
    for seq in v.double().numpy():
        c0, errs = seq[0].mean(0), []
        for frame in seq:
            ct = frame.mean(0)
            rot, _ = Rotation.align_vectors(frame - ct, seq[0] - c0)
            errs.append(np.linalg.norm(rot.apply(seq[0] - c0) + ct - frame, axis=-1).mean())
        out.append(np.mean(errs))
    return np.array(out)


def test_articulation_scale_ignores_rigid_motion_and_matches_a_naive_fit():
    from scipy.spatial.transform import Rotation

    g = torch.Generator().manual_seed(0)
    rest = torch.rand(2, 60, 3, generator=g) - 0.5
    frames = []
    for t, angle in enumerate([0.0, 0.4, 1.1]):
        rot = torch.as_tensor(Rotation.from_rotvec([0.3 * angle, angle, 0.0]).as_matrix(), dtype=torch.float32)
        frames.append(rest @ rot.T + torch.tensor([0.2 * t, 0.0, -0.1 * t]))
    v = torch.stack(frames, dim=1)  # (2, 3, 60, 3): a rigid motion only
    assert float(articulation_scale(v).max()) < 1e-5
    v[1, 1:, :15] += torch.tensor([0.0, 0.08, 0.0])  # the second one also moves a quarter of itself
    got = articulation_scale(v)
    assert float(got[1]) > 0.01 and float(got[0]) < 1e-5
    np.testing.assert_allclose(got.numpy(), _naive_articulation(v), atol=1e-5)
    with pytest.raises(ValueError, match="vertices"):
        articulation_scale(torch.rand(60, 3))


def test_item_scale_divides_each_sequence_by_its_articulation():
    torch.manual_seed(0)
    net = DeformationNet(**TINY)
    g = torch.Generator().manual_seed(2)
    v = (torch.rand(2, 1, 40, 3, generator=g) - 0.5).expand(2, 3, 40, 3).clone()
    v[0, 1:] += 0.3  # travels, rigidly: scale 0, floored
    v[1, 1:, :10] += 0.1  # in place, a limb moves
    batch = {"vertices": v, "times": torch.linspace(0, 1, 3).expand(2, 3)}
    plain = DeformationModule(net, optimizer=torch.optim.Adam)
    scaled = DeformationModule(net, optimizer=torch.optim.Adam, item_scale="articulation", item_scale_floor=0.01)
    parts, out = scaled.losses(batch)
    per_item = (out["vertices"] - v).norm(dim=-1).mean((1, 2))
    divisor = articulation_scale(v).clamp_min(0.01)
    assert float(divisor[0]) == pytest.approx(0.01) and float(divisor[1]) > 0.01
    torch.testing.assert_close(parts["loss"], (per_item / divisor).mean())
    torch.testing.assert_close(parts["correspondence"], plain.losses(batch)[0]["correspondence"])  # logged plainly
    assert float(plain.losses(batch)[0]["loss"]) == pytest.approx(float(per_item.mean()), rel=1e-5)
    with pytest.raises(ValueError, match="item_scale"):
        DeformationModule(net, optimizer=torch.optim.Adam, item_scale="still")
    with pytest.raises(ValueError, match="item_scale_floor"):
        DeformationModule(net, optimizer=torch.optim.Adam, item_scale="articulation", item_scale_floor=0)


SDF_TINY = dict(latent_dim=8, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                encoder_unet=False, ae_channels=[8], decoder_layers=2, decoder_hidden=16)


def test_sdf_bypass_reads_the_encoder_planes_for_its_points_only():
    """SDFNet.forward(bypass=k): the first k queries are the MLP on the encoder's planes, the rest on the planes
    decoded from s, each equal to computing it by hand; plane_mse is the decoded planes' squared error relative to
    the encoder planes' mean square; bypass=0 is the plain forward."""
    from fourd.nn.shape import SDFNet
    from fourd.ops.triplane import PLANES

    torch.manual_seed(0)
    net = SDFNet(**SDF_TINY).eval()
    v, q = torch.rand(2, 30, 3) - 0.5, torch.rand(2, 10, 3) - 0.5
    with torch.no_grad():
        plain = net(v, q)
        out = net(v, q, bypass=4)
        encoded = net.encoder(v)
        decoded = net.decode_planes(net.encode(v))
        assert torch.allclose(out["sdf"][:, :4], net.sdf(encoded, q[:, :4]), atol=1e-6)
        assert torch.allclose(out["sdf"][:, 4:], net.sdf(decoded, q[:, 4:]), atol=1e-6)
        assert torch.allclose(plain["sdf"], net.sdf(decoded, q), atol=1e-6) and "plane_mse" not in plain
        assert not torch.allclose(out["sdf"][:, :4], plain["sdf"][:, :4], atol=1e-4)  # the two paths differ
        err = sum(float((decoded[k] - encoded[k]).pow(2).sum()) for k in PLANES)
        ms = sum(float(encoded[k].pow(2).sum()) for k in PLANES)
        assert float(out["plane_mse"]) == pytest.approx(err / ms, rel=1e-4)
    with pytest.raises(ValueError, match="bypass"):
        net(v, q, bypass=11)


def test_sdf_bypass_schedule_falls_to_zero_and_plane_weight_trains_the_autoencoder_only():
    """bypass_share falls linearly to 0 over bypass_epochs (by the step's fraction of an epoch), is 0 in eval; the
    plane term reaches the plane auto-encoder (and the encoder through its input), never the SDF MLP."""
    from types import SimpleNamespace

    from fourd.nn.shape import SDFNet
    from fourd.systems.sdf import SDFModule

    opt = lambda p: torch.optim.Adam(p)  # noqa: E731
    module = SDFModule(SDFNet(**SDF_TINY), optimizer=opt, bypass_share=0.5, bypass_epochs=4, plane_weight=1.0).train()
    with pytest.raises(RuntimeError, match="Trainer"):
        module.bypass_points(100)  # its schedule counts the Trainer's epochs, or a plain loop's loop_epoch
    module.loop_epoch = 2.0
    assert module.bypass_points(100) == 25
    module.loop_epoch = None
    fake = SimpleNamespace(num_training_batches=10, accumulate_grad_batches=1, global_step=0)
    module.trainer = fake  # what bypass_points reads of a Trainer
    seen = {}
    for step in (0, 10, 20, 30, 35, 40, 80):
        fake.global_step = step
        seen[step] = module.bypass_points(100)
    assert seen == {0: 50, 10: 38, 20: 25, 30: 12, 35: 6, 40: 0, 80: 0}, seen
    fake.accumulate_grad_batches = 2  # 5 optimiser steps per epoch
    fake.global_step = 10
    assert module.bypass_points(100) == 25
    fake.global_step = 0
    assert module.eval().bypass_points(100) == 0
    module.train()
    batch = {"vertices": torch.rand(2, 1, 30, 3) - 0.5, "sdf_points": torch.rand(2, 12, 3) - 0.5,
             "sdf_values": torch.rand(2, 12) - 0.5}
    grads = {}
    for w in (0.0, 1.0):
        module.plane_weight = w
        module.zero_grad()
        module.losses(batch)["loss"].backward()
        grads[w] = {n: p.grad.clone() for n, p in module.named_parameters() if p.grad is not None}
    assert "plane_mse" in module.losses(batch)

    def moved(prefix):
        return any(not torch.allclose(grads[0.0][n], grads[1.0][n]) for n in grads[1.0] if n.startswith(prefix))
    assert moved("net.autoencoder.") and moved("net.encoder.") and not moved("net.decoder.")
    with pytest.raises(ValueError, match="bypass_share"):
        SDFModule(SDFNet(**SDF_TINY), optimizer=opt, bypass_share=1.0, bypass_epochs=1)
    with pytest.raises(ValueError, match="bypass_epochs"):
        SDFModule(SDFNet(**SDF_TINY), optimizer=opt, bypass_share=0.5)
    with pytest.raises(ValueError, match="plane_weight"):
        SDFModule(SDFNet(**SDF_TINY), optimizer=opt, plane_weight=-1.0)


def test_paper_sdf_config_keeps_eq1_and_no_bypass(compose):
    """model=sdf without an experiment: the paper's Eq. 1 and every point through the bottleneck; the quickstart's
    bypass schedule and sign term live in its experiment config."""
    cfg = compose("train", ["model=sdf"])
    assert (cfg.model.sign_weight, cfg.model.bypass_share, cfg.model.plane_weight) == (0.0, 0.0, 0.0)
    module = hydra.utils.instantiate(cfg.model).train()
    assert module.bypass_share == 0.0 and module.bypass_points(2048) == 0  # no Trainer needed when off
