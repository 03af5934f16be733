"""Weight initialisation that keeps a signal's scale through a stack of layers.

PyTorch's layer defaults (uniform with bound 1 / sqrt(fan_in)) give each weight a variance of 1 / (3 fan_in), so
the signal's variance shrinks about six-fold through every layer followed by a ReLU-like activation. Through the
plane auto-encoder's bottleneck and the SDF MLP that is 1e-6 and 1e-2 of the input variation at the start of
training: whatever the input shape, the field is about the same (`PlaneAutoEncoder`, ``init``). He ("kaiming")
initialisation draws N(0, gain^2 / fan_in) instead: gain sqrt(2) before a ReLU-like activation, 1 where none
follows.
"""

from __future__ import annotations

import math
from typing import Iterable

import torch
from torch import nn

__all__ = ["INITS", "check_init", "fan_in", "kaiming_init_"]

INITS = ("default", "kaiming")


def fan_in(layer: nn.Module) -> int:
    """Inputs one output of a Linear, Conv2d or ConvTranspose2d reads (a transposed convolution's output reads
    C_in (k / stride)^2 of its inputs, not the C_out k^2 PyTorch's fan computation takes from the weight's shape)."""
    if not isinstance(layer, (nn.Linear, nn.Conv2d, nn.ConvTranspose2d)):
        raise TypeError(f"fan_in: expected Linear, Conv2d or ConvTranspose2d, got {type(layer).__name__}")
    w = layer.weight
    if isinstance(layer, nn.ConvTranspose2d):  # weight (C_in, C_out, kh, kw)
        return w.shape[0] * max(w.shape[2] // layer.stride[0], 1) * max(w.shape[3] // layer.stride[1], 1)
    return w[0].numel()


def kaiming_init_(layers: Iterable[nn.Module], *, linear: Iterable[nn.Module] = ()) -> None:
    """He-normal weights and zero biases for ``layers`` in place: gain sqrt(2), or 1 for those in ``linear`` (no
    activation follows them)."""
    plain = {id(m) for m in linear}
    with torch.no_grad():
        for m in layers:
            gain = 1.0 if id(m) in plain else math.sqrt(2.0)
            m.weight.normal_(0.0, gain / math.sqrt(fan_in(m)))
            if m.bias is not None:
                m.bias.zero_()


def check_init(init: str) -> str:
    """``init`` itself, or a ValueError naming the choices."""
    if init not in INITS:
        raise ValueError(f"init must be one of {INITS}, got {init!r}")
    return init
