"""Plain ``nn.Module`` networks (no Lightning). Imports only ``fourd.ops``."""

from __future__ import annotations

from torch import nn

from fourd.nn.deformation import DeformationNet, correspondence_loss
from fourd.nn.motion import KeyframeMotion, LearnedMotion, MotionCode
from fourd.nn.shape import PlaneAutoEncoder, SDFDecoder, SDFNet, kl_divergence
from fourd.nn.skinning import Rig, SkinningPredictor, part_centers
from fourd.nn.triplane import ResnetBlockFC, TriplanePointNetEncoder, UNet2d

__all__ = [
    "count_parameters",
    "DeformationNet",
    "correspondence_loss",
    "part_centers",
    "Rig",
    "SkinningPredictor",
    "MotionCode",
    "LearnedMotion",
    "KeyframeMotion",
    "PlaneAutoEncoder",
    "SDFDecoder",
    "SDFNet",
    "kl_divergence",
    "ResnetBlockFC",
    "TriplanePointNetEncoder",
    "UNet2d",
]


def count_parameters(module: nn.Module, *, trainable_only: bool = False) -> int:
    """Number of parameters of ``module`` (only those with ``requires_grad`` if ``trainable_only``)."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad or not trainable_only)
