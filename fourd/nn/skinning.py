"""The skinning predictor g_skin (paper Sec. 3.1, "Neural deformation representation", Eq. 2).

A tri-plane PointNet encodes the rest vertices V^0, its planes are sampled back at the vertices, and a dense
per-point classifier reads each vertex with its features; a softmax over the K parts gives the skinning weights
W (B, N, K). The part centres are the weighted means of the vertices, ``C_k = sum_n W_nk V_n / sum_n W_nk``.
Weights and centres together are the `Rig` every motion code and the skinning read.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import torch
from torch import Tensor, nn

from fourd.nn.triplane import TriplanePointNetEncoder, make_activation
from fourd.ops.parts import weighted_part_mean
from fourd.ops.triplane import sample_planes

__all__ = ["Rig", "SkinningPredictor", "part_centers", "mlp"]


class Rig(NamedTuple):
    """The skinning rig of rest vertices: weights (B, N, K) (softmax over K) and part centres (B, K, 3).

    A motion code's ``encode`` reads the rig of the tracked points; where the tracks are other points than the
    rig's and the code does not read weights (`fourd.nn.motion.MotionCode.reads_weights`), ``weights`` is None.
    """

    weights: Optional[Tensor]
    centers: Tensor


def mlp(in_dim: int, hidden, out_dim: int, activation: str) -> nn.Sequential:
    """Linear layers of widths ``hidden`` with ``activation`` after each, then a linear layer to ``out_dim``."""
    layers: list[nn.Module] = []
    c = in_dim
    for w in hidden:
        layers += [nn.Linear(c, int(w)), make_activation(activation)]
        c = int(w)
    layers.append(nn.Linear(c, out_dim))
    return nn.Sequential(*layers)


def part_centers(vertices: Tensor, weights: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Skinning-weighted part centres, the paper's Eq. 2: ``C_k = sum_n W_{n,k} V_n / sum_n W_{n,k}``.

    Args:
        vertices: (B, N, 3) float V^0.
        weights: (B, N, K) float.
        eps: lower bound on each part's total weight (an empty part gets centre ~0).
    Returns:
        (B, K, 3) float.
    """
    if vertices.ndim != 3 or vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (B, N, 3), got {tuple(vertices.shape)}")
    if weights.ndim != 3 or weights.shape[:2] != vertices.shape[:2]:
        raise ValueError(
            f"weights must have shape (B, N, K) with (B, N) = {tuple(vertices.shape[:2])}, got {tuple(weights.shape)}"
        )
    return weighted_part_mean(vertices[:, None], weights, eps=eps)[:, 0]


class SkinningPredictor(nn.Module):
    """g_skin: rest vertices (B, N, 3) -> skinning weights (B, N, K).

    Args:
        num_parts: K.
        encoder: `TriplanePointNetEncoder` keyword arguments (``out_dim`` is the plane width C).
        hidden: widths of the per-point classifier's hidden layers.
        activation: the classifier's activation.
        temperature: the softmax reads logits / temperature (1: the paper's plain softmax; below 1 sharper parts).
    """

    def __init__(self, num_parts: int, *, encoder: dict, hidden: list[int] | tuple[int, ...] = (256, 128),
                 activation: str = "relu", temperature: float = 1.0):
        super().__init__()
        if not temperature > 0:
            raise ValueError(f"skinning_temperature must be > 0, got {temperature}")
        self.num_parts = int(num_parts)
        self.temperature = float(temperature)
        self.encoder = TriplanePointNetEncoder(**encoder)
        self.classifier = mlp(3 + self.encoder.out_dim, hidden, num_parts, activation)

    def forward(self, v0: Tensor) -> Tensor:
        """v0: (B, N, 3) float rest vertices -> weights (B, N, K), softmax over K of logits / temperature."""
        if v0.ndim != 3 or v0.shape[-1] != 3:
            raise ValueError(f"v0 must have shape (B, N, 3), got {tuple(v0.shape)}")
        planes = self.encoder(v0)
        feats = sample_planes(planes, v0, bounds=self.encoder.bounds, padding=self.encoder.padding)  # (B, N, C)
        logits = self.classifier(torch.cat([v0, feats], dim=-1))  # (B, N, K)
        return (logits / self.temperature).softmax(dim=-1)

    def rig(self, v0: Tensor) -> Rig:
        """The rig of rest vertices v0 (B, N, 3): weights (B, N, K) and part centres (B, K, 3) (Eq. 2)."""
        weights = self(v0)
        return Rig(weights, part_centers(v0, weights))
