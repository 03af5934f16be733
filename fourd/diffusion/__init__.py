"""Latent diffusion process (paper Section 3.2): noise schedules, x0/eps objectives, DDPM and DDIM samplers,
classifier-free guidance. Imports only torch; the denoising networks live in ``fourd.nn.prior``."""

from .gaussian import GaussianDiffusion
from .schedules import SCHEDULES, cosine_alpha_bar, get_schedule, linear_alpha_bar, sigmoid_alpha_bar

__all__ = [
    "GaussianDiffusion",
    "SCHEDULES",
    "cosine_alpha_bar",
    "linear_alpha_bar",
    "sigmoid_alpha_bar",
    "get_schedule",
]
