"""The stage-1 training options: each changes what it should on a tiny case, and is off by default."""

from __future__ import annotations

import math

from functools import partial

import hydra
import pytest
import torch

from fourd.nn import DeformationNet, LearnedMotion
from fourd.systems.deformation import DeformationModule, part_usage_kl

TINY = dict(num_parts=4, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
            encoder_unet=False, classifier_hidden=[16],
            motion=partial(LearnedMotion, latent_dim=8, decoder_layers=2, decoder_hidden=16))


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
    assert (net.skinning, net.skinning_temperature, cfg.model.usage_weight, cfg.model.augment_mirror) == \
        ("lbs", 1.0, 0.0, 0.0)
    assert net.motion._target_ == "fourd.nn.motion.learned.LearnedMotion" and net.motion.latent_dim == 64
    module = hydra.utils.instantiate(cfg.model)
    assert module.usage_weight == 0.0 and isinstance(module.net.motion, LearnedMotion)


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
    from fourd.nn.motion.keyframes import resample_frames

    seq = torch.randn(3, t, 5, generator=torch.Generator().manual_seed(t * 31 + frames))
    got = resample_frames(seq, frames)
    assert got.shape == (3, frames, 5)
    torch.testing.assert_close(got.double(), _loop_resample(seq, frames), atol=1e-5, rtol=1e-5)
    if t == frames:
        assert got is seq
    with pytest.raises(ValueError, match="seq"):
        resample_frames(seq[0], frames)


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
    """The schedule (`BypassSchedule`) sets a share that falls linearly to 0 over its epochs (by the step's fraction
    of an epoch); the module bypasses that share of its points in training only; the plane term reaches the plane
    auto-encoder (and the encoder through its input), never the SDF MLP."""
    from types import SimpleNamespace

    from fourd.callbacks.bypass import BypassSchedule
    from fourd.nn.shape import SDFNet
    from fourd.systems.sdf import SDFModule

    opt = lambda p: torch.optim.Adam(p)  # noqa: E731
    module = SDFModule(SDFNet(**SDF_TINY), optimizer=opt, plane_weight=1.0).train()
    assert module.bypass_points(100) == 0  # the paper's network until a schedule says otherwise
    schedule = BypassSchedule(share=0.5, epochs=4)
    fake = SimpleNamespace(num_training_batches=10, accumulate_grad_batches=1, global_step=0)
    seen = {}
    for step in (0, 10, 20, 30, 35, 40, 80):
        fake.global_step = step
        schedule.on_train_batch_start(fake, module, None, 0)
        seen[step] = module.bypass_points(100)
    assert seen == {0: 50, 10: 38, 20: 25, 30: 12, 35: 6, 40: 0, 80: 0}, seen
    fake.accumulate_grad_batches = 2  # 5 optimiser steps per epoch
    fake.global_step = 10
    schedule.on_train_batch_start(fake, module, None, 0)
    assert module.bypass_points(100) == 25
    fake.global_step = 0
    schedule.on_train_batch_start(fake, module, None, 0)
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
    with pytest.raises(ValueError, match="share"):
        BypassSchedule(share=1.0, epochs=1)
    with pytest.raises(ValueError, match="epochs"):
        BypassSchedule(share=0.5, epochs=0)
    with pytest.raises(TypeError, match="SDFModule"):
        schedule.on_train_batch_start(fake, DeformationModule(DeformationNet(**TINY), optimizer=opt), None, 0)
    with pytest.raises(ValueError, match="plane_weight"):
        SDFModule(SDFNet(**SDF_TINY), optimizer=opt, plane_weight=-1.0)


def test_paper_sdf_config_keeps_eq1_and_no_bypass(compose):
    """model=sdf without an experiment: the paper's Eq. 1 and every point through the bottleneck; the quickstart's
    bypass schedule and sign term live in its experiment config."""
    cfg = compose("train", ["model=sdf"])
    assert (cfg.model.sign_weight, cfg.model.plane_weight) == (0.0, 0.0) and "sdf_bypass" not in cfg.callbacks
    module = hydra.utils.instantiate(cfg.model).train()
    assert module.bypass_share == 0.0 and module.bypass_points(2048) == 0
    quick = compose("train", ["experiment=quickstart_sdf"])
    assert (quick.callbacks.sdf_bypass.share, quick.callbacks.sdf_bypass.epochs) == (0.5, 60)


def test_bypass_schedule_runs_in_training(compose, tmp_path, anime_dir):
    """Through train(): the schedule's share reaches the module (plane_mse logged while it is on)."""
    from conftest import TINY_SDF, tiny_train_overrides
    from fourd.pipeline.training import train

    over = tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + ["model=sdf"] + TINY_SDF + [
        "+callbacks.sdf_bypass._target_=fourd.callbacks.bypass.BypassSchedule", "+callbacks.sdf_bypass.share=0.5",
        "+callbacks.sdf_bypass.epochs=2", "callbacks.sdf_meshes.every_n_epochs=0", "logger=csv"]
    result = train(compose("train", over), tmp_path / "run")
    assert "train/plane_mse_epoch" in result["metrics"] or "train/plane_mse" in result["metrics"], result["metrics"]
