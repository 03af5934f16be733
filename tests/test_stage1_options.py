"""Issue 15's stage-1 loss options: each changes what it should on a tiny case, and is off by default."""

from __future__ import annotations

import math

import hydra
import pytest
import torch

from fourd.nn import DeformationNet
from fourd.systems.deformation import DeformationModule, part_usage_kl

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
    module = hydra.utils.instantiate(cfg.model)
    assert module.usage_weight == 0.0 and module.net.skinning_prior == "none"
