"""Stage-1 networks: build at tiny and paper sizes, forward shapes, gradients, near-identity start."""

from __future__ import annotations

import pytest
import torch

from functools import partial

from fourd.nn import (
    DeformationNet,
    LearnedMotion,
    SDFNet,
    TriplanePointNetEncoder,
    UNet2d,
    correspondence_loss,
    count_parameters,
    part_centers,
)
from fourd.nn.skinning import Rig
from fourd.ops.triplane import PLANES, sample_planes

TINY_ENCODER = dict(
    plane_resolution=8, encoder_hidden=8, encoder_blocks=2, unet_depth=2, unet_base_channels=4
)
TINY_SDF = dict(latent_dim=8, plane_channels=4, ae_channels=[8, 8], decoder_layers=3, decoder_hidden=16, **TINY_ENCODER)
TINY_DEF = dict(
    num_parts=4, plane_channels=4, classifier_hidden=[16], **TINY_ENCODER,
    motion=partial(LearnedMotion, latent_dim=8, decoder_layers=3, decoder_hidden=16),
)  # fmt: skip


def seq(b=2, t=3, n=20, seed=0):
    g = torch.Generator().manual_seed(seed)
    v0 = torch.rand(b, 1, n, 3, generator=g) - 0.5
    drift = 0.05 * torch.randn(b, t, 1, 3, generator=g).cumsum(1)
    return v0 + drift, torch.linspace(0, 1, t).expand(b, t)


def test_paper_sizes_build_and_count():
    sdf, deform = SDFNet(), DeformationNet()
    n_sdf, n_def = count_parameters(sdf), count_parameters(deform)
    print(f"paper SDFNet parameters: {n_sdf:,}; DeformationNet parameters: {n_def:,}")
    # the 9 x 512 MLPs alone are ~2.2M each; sanity bounds, not exact counts
    assert 5e6 < n_sdf < 5e7 and 3e6 < n_def < 5e7
    assert sdf.decoder.layers[0].in_features == 3 + 128 and len(sdf.decoder.layers) == 9
    assert all(layer.out_features == 512 for layer in sdf.decoder.layers)
    assert deform.motion.gru.hidden_size == 64 == deform.latent_dim and deform.num_parts == 40
    assert deform.motion.decoder.out.out_features == 7 and len(deform.motion.decoder.layers) == 9
    assert count_parameters(sdf, trainable_only=True) == n_sdf
    sdf.requires_grad_(False)
    assert count_parameters(sdf, trainable_only=True) == 0


def test_unet_and_encoder_shapes():
    unet = UNet2d(3, 5, base_channels=4, depth=3)
    assert unet(torch.randn(2, 3, 8, 8)).shape == (2, 5, 8, 8)
    with pytest.raises(ValueError, match="divisible"):
        unet(torch.randn(1, 3, 6, 6))
    for use_unet in (False, True):
        enc = TriplanePointNetEncoder(hidden_dim=8, out_dim=6, plane_resolution=8, num_blocks=3, unet=use_unet,
                                      unet_depth=2, unet_base_channels=4)  # fmt: skip
        planes = enc(torch.rand(2, 30, 3) - 0.5)
        assert set(planes) == {"xy", "xz", "yz"}
        assert all(p.shape == (2, 6, 8, 8) for p in planes.values())
    with pytest.raises(ValueError, match="points"):
        enc(torch.rand(2, 30, 4))


def test_encoder_is_permutation_invariant():
    enc = TriplanePointNetEncoder(hidden_dim=8, out_dim=4, plane_resolution=8, num_blocks=3, unet=False)
    p = torch.rand(1, 40, 3) - 0.5
    perm = torch.randperm(40)
    a, b = enc(p), enc(p[:, perm])
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-5)


def test_sdfnet_forward_latent_and_gradients():
    net = SDFNet(**TINY_SDF)
    v = torch.rand(2, 50, 3) - 0.5
    q = torch.rand(2, 33, 3) - 0.5
    out = net(v, q)
    assert out["sdf"].shape == (2, 33) and out["latent"].shape == (2, 8) and "kl" not in out
    planes = net.decode_planes(out["latent"])
    assert all(p.shape == (2, 4, 8, 8) for p in planes.values())
    # the latent alone decodes the same field
    assert torch.allclose(net.sdf_from_latent(out["latent"], q), out["sdf"], atol=1e-6)
    assert torch.allclose(net.encode(v), out["latent"], atol=1e-6)
    out["sdf"].abs().mean().backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing
    for name in ("encoder", "autoencoder", "decoder"):
        assert sum(p.grad.abs().sum() for p in getattr(net, name).parameters()) > 0, name


def test_sdfnet_concat_planes_reads_each_plane_apart():
    torch.manual_seed(0)
    net = SDFNet(plane_combine="concat", **TINY_SDF)
    assert net.decoder.in_dim == 3 + 3 * TINY_SDF["plane_channels"]
    v, q = torch.rand(2, 30, 3) - 0.5, torch.rand(2, 7, 3) - 0.5
    planes = net.decode_planes(net.encode(v))
    # the decoder reads [query | xy | xz | yz features], each plane sampled on its own
    c = TINY_SDF["plane_channels"]
    feats = torch.cat([q, *(sample_planes({k: planes[k]}, q) for k in PLANES)], dim=-1)
    assert torch.allclose(net.sdf(planes, q), net.decoder(feats).squeeze(-1), atol=1e-6)
    assert feats.shape[-1] == 3 + 3 * c
    with pytest.raises(ValueError, match="plane_combine"):
        SDFNet(plane_combine="mean", **TINY_SDF)


def test_sdfnet_relu_and_shape_checks():
    net = SDFNet(activation="relu", **TINY_SDF)
    assert net(torch.rand(1, 10, 3) - 0.5, torch.rand(1, 4, 3))["sdf"].shape == (1, 4)
    with pytest.raises(ValueError, match="vertices"):
        net.encode(torch.rand(10, 3))
    with pytest.raises(ValueError, match="latent"):
        net.decode_planes(torch.rand(1, 9))
    with pytest.raises(ValueError, match="divisible"):
        SDFNet(**{**TINY_SDF, "ae_channels": [4, 4, 4, 4]})


def test_variational_sdfnet():
    torch.manual_seed(0)
    net = SDFNet(variational=True, **TINY_SDF)
    v, q = torch.rand(2, 30, 3) - 0.5, torch.rand(2, 7, 3) - 0.5
    out = net(v, q)
    assert out["kl"].ndim == 0 and out["kl"] >= 0
    assert not torch.allclose(net.encode(v), net.encode(v))  # samples in training
    net.eval()
    mean, logvar = net.encode_distribution(v)
    assert logvar.shape == (2, 8)
    assert torch.allclose(net.encode(v), mean) and torch.allclose(net(v, q)["latent"], mean)
    net.train()
    (out["sdf"].abs().mean() + out["kl"]).backward()
    assert all(p.grad is not None for p in net.parameters())


def test_deformationnet_forward_shapes_and_near_identity_start():
    torch.manual_seed(0)
    net = DeformationNet(**TINY_DEF)
    v, times = seq()
    out = net(v, times)
    b, t, n, _ = v.shape
    assert out["weights"].shape == (b, n, 4)
    assert torch.allclose(out["weights"].sum(-1), torch.ones(b, n), atol=1e-5)
    assert out["centers"].shape == (b, 4, 3) and out["motion"].shape == (b, 4, 8)
    assert out["transforms"].shape == (b, t, 4, 7) and out["vertices"].shape == v.shape
    assert torch.allclose(out["transforms"][..., 3:].norm(dim=-1), torch.ones(b, t, 4), atol=1e-5)
    # untrained: translations ~ centres, quaternions ~ identity, so every frame ~ V^0
    assert (out["transforms"][..., :3] - out["centers"][:, None]).abs().max() < 0.05
    assert (out["vertices"] - v[:, :1]).abs().max() < 0.05
    assert torch.allclose(out["centers"], part_centers(v[:, 0], out["weights"]), atol=1e-6)
    other = net(v, times, query_times=torch.rand(b, 5))
    assert other["transforms"].shape == (b, 5, 4, 7) and other["vertices"].shape == (b, 5, n, 3)


@pytest.mark.parametrize("skinning", ["lbs", "dqs"])
def test_deformationnet_gradients_flow(skinning):
    torch.manual_seed(1)
    net = DeformationNet(skinning=skinning, **TINY_DEF)
    v, times = seq(seed=1)
    out = net(v, times)
    correspondence_loss(out["vertices"], v).backward()
    missing = [n for n, p in net.named_parameters() if p.grad is None or not torch.isfinite(p.grad).all()]
    assert not missing, missing
    for name in ("skinning_predictor.encoder", "skinning_predictor.classifier", "motion.encoder", "motion.gru",
                 "motion.decoder"):
        assert sum(p.grad.abs().sum() for p in net.get_submodule(name).parameters()) > 0, name


def test_deformationnet_modules_separately():
    net = DeformationNet(**TINY_DEF)
    v, times = seq(b=1, t=4, n=12, seed=2)
    w = net.skinning_weights(v[:, 0])
    c = net.part_centers(v[:, 0], w)
    m = net.encode(v, Rig(w, c))
    tr = net.decode_transforms(m, times, centers=c)
    assert torch.allclose(net.deform(v[:, 0], w, c, tr), net(v, times)["vertices"], atol=1e-6)
    assert torch.equal(net.animate(v[:, 0], m, times), net.deform(v[:, 0], w, c, tr))
    with pytest.raises(ValueError, match="centers"):
        net.encode(v, Rig(w, c[:, :2]))
    with pytest.raises(ValueError, match="times"):
        net.decode_transforms(m, times[0], centers=c)
    with pytest.raises(ValueError, match="skinning"):
        DeformationNet(skinning="foo", **TINY_DEF)


@pytest.mark.parametrize("b,n,k", [(1, 1, 1), (2, 9, 3), (3, 6, 5)])
def test_part_centers_match_naive(b, n, k):
    g = torch.Generator().manual_seed(n)
    v = torch.randn(b, n, 3, generator=g, dtype=torch.float64)
    w = torch.rand(b, n, k, generator=g, dtype=torch.float64)
    fast = part_centers(v, w)
    for bi in range(b):
        for ki in range(k):
            ref = sum(w[bi, ni, ki] * v[bi, ni] for ni in range(n)) / sum(w[bi, ni, ki] for ni in range(n))
            assert torch.allclose(fast[bi, ki], ref, atol=1e-12)


@pytest.mark.parametrize("order", [1, 2])
def test_correspondence_loss_matches_naive(order):
    g = torch.Generator().manual_seed(order)
    pred = torch.randn(2, 3, 4, 3, generator=g, dtype=torch.float64)
    target = torch.randn(2, 3, 4, 3, generator=g, dtype=torch.float64)
    total, count = 0.0, 0
    for idx in torch.cartesian_prod(torch.arange(2), torch.arange(3), torch.arange(4)):
        diff = pred[tuple(idx)] - target[tuple(idx)]
        total += diff.abs().sum() if order == 1 else diff.pow(2).sum().sqrt()
        count += 1
    assert torch.allclose(correspondence_loss(pred, target, order=order), total / count, atol=1e-12)
    with pytest.raises(ValueError, match="target"):
        correspondence_loss(pred, target[:, :2])


def test_hydra_instantiate_with_list_configs():
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    cfg = OmegaConf.create({"_target_": "fourd.nn.SDFNet", **TINY_SDF, "bounds": [-0.5, 0.5]})
    net = instantiate(cfg)
    assert net(torch.rand(1, 10, 3) - 0.5, torch.rand(1, 3, 3) - 0.5)["sdf"].shape == (1, 3)
    tiny = {k: v for k, v in TINY_DEF.items() if k != "motion"}
    for motion in ({"_target_": "fourd.nn.motion.learned.LearnedMotion", "_partial_": True, "latent_dim": 8,
                    "decoder_layers": 2, "decoder_hidden": 8},
                   {"_target_": "fourd.nn.motion.keyframes.KeyframeMotion", "keyframes": 3}):
        net = instantiate(OmegaConf.create({"_target_": "fourd.nn.DeformationNet", **tiny, "motion": motion}))
        v, times = seq(b=1)
        assert net(v, times)["vertices"].shape == v.shape
        assert net.latent_dim == (8 if "_partial_" in motion else 18)  # the width is the motion code's


def test_learned_code_reads_the_shared_encoder_settings():
    """The learned code's per-frame encoder is built with the skinning predictor's settings (stated once)."""
    net = DeformationNet(**TINY_DEF)
    a, b = net.skinning_predictor.encoder, net.motion.encoder
    assert a is not b and a.out_dim == b.out_dim == 4 and a.plane_resolution == b.plane_resolution == 8
    assert [p.shape for p in a.parameters()] == [p.shape for p in b.parameters()]
    with pytest.raises(TypeError, match="MotionCode"):
        DeformationNet(**dict(TINY_DEF, motion=lambda encoder: torch.nn.Linear(2, 2)))


def test_paper_gru_without_the_centres():
    """center_input=false: the paper's GRU, reading the plane features alone (one input per channel)."""
    net = DeformationNet(**dict(TINY_DEF, motion=partial(LearnedMotion, latent_dim=8, center_input=False,
                                                          decoder_layers=2, decoder_hidden=8)))
    assert net.motion.gru.input_size == 4
    assert DeformationNet(**TINY_DEF).motion.gru.input_size == 4 + 3
    v, times = seq(b=1)
    assert net(v, times)["motion"].shape == (1, 4, 8)


def test_skinning_temperature():
    torch.manual_seed(0)
    v, _ = seq(b=2, n=200)
    base = DeformationNet(**TINY_DEF)
    sharp = DeformationNet(**dict(TINY_DEF, skinning_temperature=0.25))
    sharp.load_state_dict(base.state_dict())
    w, ws = base.skinning_weights(v[:, 0]), sharp.skinning_weights(v[:, 0])
    logits = torch.log(w)  # softmax(l / T) = softmax(log softmax(l) / T)
    assert torch.allclose(ws, (logits / 0.25).softmax(-1), atol=1e-5)
    with pytest.raises(ValueError, match="temperature"):
        DeformationNet(**dict(TINY_DEF, skinning_temperature=0.0))
