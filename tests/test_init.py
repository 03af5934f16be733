"""fourd.nn.init: fan-in against a direct count, He initialisation keeps the signal's scale where the defaults lose
it, and the networks' ``init`` options (paper configs keep PyTorch's defaults)."""

from __future__ import annotations

import pytest
import torch
from torch import nn

from fourd.nn.init import fan_in, kaiming_init_
from fourd.nn.shape import PlaneAutoEncoder, SDFDecoder


def _counted_fan_in(layer: nn.Module, in_shape) -> int:
    """Inputs that reach one interior output, counted through autograd with all-ones weights."""
    layer = type(layer)(**layer._init_kwargs)
    with torch.no_grad():
        layer.weight.fill_(1.0)
    x = torch.ones(1, *in_shape, requires_grad=True)
    y = layer(x)
    idx = (0, 0, *(s // 2 for s in y.shape[2:])) if y.ndim == 4 else (0, 0)
    y[idx].backward()
    return int((x.grad != 0).sum())


@pytest.mark.parametrize("layer,in_shape", [
    (dict(cls=nn.Linear, in_features=7, out_features=3), (7,)),
    (dict(cls=nn.Conv2d, in_channels=5, out_channels=4, kernel_size=4, stride=2, padding=1), (5, 16, 16)),
    (dict(cls=nn.Conv2d, in_channels=3, out_channels=2, kernel_size=3, padding=1), (3, 9, 9)),
    (dict(cls=nn.ConvTranspose2d, in_channels=6, out_channels=2, kernel_size=4, stride=2, padding=1), (6, 8, 8)),
])
def test_fan_in_matches_a_direct_count(layer, in_shape):
    cls = layer.pop("cls")
    m = cls(**layer)
    m._init_kwargs = layer
    assert fan_in(m) == _counted_fan_in(m, in_shape)
    with pytest.raises(TypeError, match="fan_in"):
        fan_in(nn.GRU(3, 4))


def test_kaiming_keeps_the_signal_through_a_relu_stack():
    torch.manual_seed(0)
    layers = [nn.Linear(64, 64) for _ in range(8)]
    x = torch.randn(4096, 64)

    def out_std():
        h = x
        for layer in layers:
            h = torch.relu(layer(h))
        return float(h.std(0).mean())  # how much the output varies with the input

    default = out_std()
    kaiming_init_(layers)
    kept = out_std()
    assert default < 0.01 < 0.1 < kept < 3.0
    assert all(float(m.bias.abs().max()) == 0.0 for m in layers)
    last = nn.Linear(64, 1)
    kaiming_init_([last], linear=[last])
    assert float(last.weight.std()) == pytest.approx(1 / 8, rel=0.3)  # gain 1: std 1 / sqrt(64)


def test_plane_autoencoder_init_lets_shapes_through_the_bottleneck():
    """At PyTorch's default init two different inputs decode to nearly the same planes (the difference ~1e-6 of
    the input's); with init="kaiming" the difference keeps a usable size."""
    torch.manual_seed(0)
    planes = {k: torch.randn(4, 8, 16, 16) for k in ("xy", "xz", "yz")}

    def spread(init):
        torch.manual_seed(1)
        ae = PlaneAutoEncoder(8, 16, 32, channels=[16, 32, 32], init=init)
        out = ae.decode(ae.encode(planes))
        return float(torch.stack(list(out.values())).std(1).mean())

    assert spread("default") < 1e-4 < 1e-2 < spread("kaiming")
    with pytest.raises(ValueError, match="init"):
        PlaneAutoEncoder(8, 16, 32, channels=[16], init="xavier")
    torch.manual_seed(2)
    x = torch.randn(512, 10)
    assert float(SDFDecoder(10, hidden_dim=32, num_layers=5, init="kaiming")(x).std()) > \
        10 * float(SDFDecoder(10, hidden_dim=32, num_layers=5)(x).std())


def test_paper_configs_keep_default_init(compose):
    for model, keys in (("sdf", ("ae_init", "decoder_init")), ("deformation", ("decoder_init",))):
        net = compose("train", [f"model={model}"]).model.net
        assert all(net[k] == "default" for k in keys)
