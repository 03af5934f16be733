"""Noise schedules as functions of a continuous diffusion time ``s`` in [0, 1].

Each schedule returns ``alpha_bar(s)``, the signal fraction of ``z_s = sqrt(alpha_bar) z_0 +
sqrt(1 - alpha_bar) eps`` (paper Eq. 5). All are monotone decreasing from about 1 at ``s = 0`` to about 0
at ``s = 1`` and are clipped into ``[min_alpha_bar, max_alpha_bar]`` so that neither the signal nor the noise
coefficient is exactly zero (which would make x0 <-> eps conversions divide by zero).

- ``cosine``: Nichol & Dhariwal (2021), ``cos^2(pi/2 (s + o) / (1 + o))`` normalised to 1 at ``s = 0``.
- ``linear``: the continuous-time limit of DDPM's linear beta schedule (Song et al. 2021, VP-SDE):
  ``exp(-(beta_min s + (beta_max - beta_min) s^2 / 2))``; the defaults match betas 1e-4 .. 2e-2 over 1000 steps.
- ``sigmoid``: Chen (2023), "On the importance of noise scheduling for diffusion models".
"""

from __future__ import annotations

import functools
import math
from typing import Callable

import torch

__all__ = [
    "cosine_alpha_bar",
    "linear_alpha_bar",
    "sigmoid_alpha_bar",
    "get_schedule",
    "SCHEDULES",
    "DEFAULT_MIN_ALPHA_BAR",
    "DEFAULT_MAX_ALPHA_BAR",
]

#: lower clip of alpha_bar: noise std at s = 1 is sqrt(1 - 1e-5), signal std sqrt(1e-5)
DEFAULT_MIN_ALPHA_BAR = 1e-5
#: upper clip of alpha_bar: noise std at s = 0 is sqrt(1e-5) ~ 3e-3
DEFAULT_MAX_ALPHA_BAR = 1.0 - 1e-5


def _check_s(s: torch.Tensor) -> torch.Tensor:
    if not torch.is_tensor(s):
        s = torch.as_tensor(s, dtype=torch.float32)
    if not torch.is_floating_point(s):
        raise ValueError(f"s must be a floating-point tensor of times in [0, 1], got dtype {s.dtype}")
    return s


def _finish(alpha_bar64: torch.Tensor, s: torch.Tensor, min_alpha_bar: float, max_alpha_bar: float) -> torch.Tensor:
    if not 0.0 < min_alpha_bar < max_alpha_bar <= 1.0:
        raise ValueError(f"need 0 < min_alpha_bar < max_alpha_bar <= 1, got {min_alpha_bar}, {max_alpha_bar}")
    return alpha_bar64.clamp(min_alpha_bar, max_alpha_bar).to(s.dtype)


def cosine_alpha_bar(
    s: torch.Tensor,
    *,
    offset: float = 0.008,
    min_alpha_bar: float = DEFAULT_MIN_ALPHA_BAR,
    max_alpha_bar: float = DEFAULT_MAX_ALPHA_BAR,
) -> torch.Tensor:
    """Cosine schedule. ``s``: (...) float in [0, 1]; returns (...) alpha_bar of the same dtype."""
    s = _check_s(s)
    s64 = s.double().clamp(0.0, 1.0)
    f = torch.cos((s64 + offset) / (1.0 + offset) * (math.pi / 2)) ** 2
    f0 = math.cos(offset / (1.0 + offset) * (math.pi / 2)) ** 2
    return _finish(f / f0, s, min_alpha_bar, max_alpha_bar)


def linear_alpha_bar(
    s: torch.Tensor,
    *,
    beta_min: float = 0.1,
    beta_max: float = 20.0,
    min_alpha_bar: float = DEFAULT_MIN_ALPHA_BAR,
    max_alpha_bar: float = DEFAULT_MAX_ALPHA_BAR,
) -> torch.Tensor:
    """Linear-beta (VP) schedule. ``s``: (...) float in [0, 1]; returns (...) alpha_bar of the same dtype."""
    s = _check_s(s)
    s64 = s.double().clamp(0.0, 1.0)
    log_ab = -(beta_min * s64 + 0.5 * (beta_max - beta_min) * s64**2)
    return _finish(torch.exp(log_ab), s, min_alpha_bar, max_alpha_bar)


def sigmoid_alpha_bar(
    s: torch.Tensor,
    *,
    start: float = -3.0,
    end: float = 3.0,
    tau: float = 1.0,
    min_alpha_bar: float = DEFAULT_MIN_ALPHA_BAR,
    max_alpha_bar: float = DEFAULT_MAX_ALPHA_BAR,
) -> torch.Tensor:
    """Sigmoid schedule. ``s``: (...) float in [0, 1]; returns (...) alpha_bar of the same dtype."""
    if not end > start or tau <= 0:
        raise ValueError(f"sigmoid schedule needs end > start and tau > 0, got start={start}, end={end}, tau={tau}")
    s = _check_s(s)
    s64 = s.double().clamp(0.0, 1.0)
    v_start = 1.0 / (1.0 + math.exp(-start / tau))
    v_end = 1.0 / (1.0 + math.exp(-end / tau))
    v = torch.sigmoid((s64 * (end - start) + start) / tau)
    return _finish((v_end - v) / (v_end - v_start), s, min_alpha_bar, max_alpha_bar)


SCHEDULES: dict[str, Callable[..., torch.Tensor]] = {
    "cosine": cosine_alpha_bar,
    "linear": linear_alpha_bar,
    "sigmoid": sigmoid_alpha_bar,
}


def get_schedule(name: str, **kwargs) -> Callable[[torch.Tensor], torch.Tensor]:
    """The schedule ``alpha_bar(s)`` called ``name`` (one of ``SCHEDULES``), with ``kwargs`` bound."""
    if name not in SCHEDULES:
        raise ValueError(f"unknown noise schedule {name!r}; choose one of {sorted(SCHEDULES)}")
    fn = SCHEDULES[name]
    return functools.partial(fn, **kwargs) if kwargs else fn
