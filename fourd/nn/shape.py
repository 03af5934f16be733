"""Neural SDF representation (paper Sec. 3.1, "Neural SDF representation").

``V^0 (B, N, 3) --tri-plane PointNet--> 3 planes (B, C, R, R) --conv encoder--> s (B, D)``
``s --conv-transpose decoder--> 3 planes --sample at x, concat x--> MLP --> signed distance``

The 1-D shape feature ``s`` is the bottleneck every forward pass goes through, so ``s`` alone decodes a
shape (``sdf_from_latent``), which is what stage 2 (latent diffusion) generates.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from fourd.nn.triplane import TriplanePointNetEncoder, make_activation
from fourd.ops.extract import extract_mesh
from fourd.ops.triplane import PLANES, sample_planes

__all__ = ["SDFNet", "PlaneAutoEncoder", "SDFDecoder", "kl_divergence"]


def kl_divergence(mean: Tensor, logvar: Tensor) -> Tensor:
    """KL(N(mean, exp(logvar)) || N(0, I)), summed over D, averaged over B. mean, logvar: (B, D) -> scalar."""
    return 0.5 * (mean.pow(2) + logvar.exp() - 1.0 - logvar).sum(dim=-1).mean()


class PlaneAutoEncoder(nn.Module):
    """Compress three (B, C, R, R) planes (stacked to 3C channels) into one vector (B, D) and back.

    ``channels`` lists the widths of the stride-2 convolutions; there are ``len(channels)`` of them, so
    the bottleneck grid is ``R / 2^len(channels)`` on a side before the linear layer to D.
    ``out_dim`` of the encoder is D, or 2D (mean, log-variance) if ``variational``.
    """

    def __init__(
        self,
        plane_channels: int,
        plane_resolution: int,
        latent_dim: int,
        *,
        channels: list[int] | tuple[int, ...] = (128, 256, 256, 256),
        activation: str = "silu",
        variational: bool = False,
    ):
        super().__init__()
        channels = [int(c) for c in channels]
        if not channels:
            raise ValueError("channels must list at least one conv width")
        factor = 2 ** len(channels)
        if plane_resolution % factor:
            raise ValueError(
                f"plane_resolution {plane_resolution} must be divisible by 2^len(channels) = {factor}"
            )
        self.plane_channels = plane_channels
        self.plane_resolution = plane_resolution
        self.latent_dim = latent_dim
        self.variational = variational
        self.grid = plane_resolution // factor
        in_ch = 3 * plane_channels
        enc: list[nn.Module] = []
        c = in_ch
        for w in channels:
            enc += [nn.Conv2d(c, w, 4, stride=2, padding=1), make_activation(activation)]
            c = w
        self.conv_encoder = nn.Sequential(*enc)
        flat = channels[-1] * self.grid * self.grid
        self.to_latent = nn.Linear(flat, 2 * latent_dim if variational else latent_dim)
        self.from_latent = nn.Linear(latent_dim, flat)
        dec: list[nn.Module] = [make_activation(activation)]
        ups = list(reversed(channels))[1:] + [channels[0]]
        c = channels[-1]
        for w in ups:
            dec += [nn.ConvTranspose2d(c, w, 4, stride=2, padding=1), make_activation(activation)]
            c = w
        dec.append(nn.Conv2d(c, in_ch, 3, padding=1))
        self.conv_decoder = nn.Sequential(*dec)
        self._bottleneck_channels = channels[-1]

    def encode(self, planes: dict[str, Tensor]) -> Tensor:
        """planes {"xy","xz","yz"}: (B, C, R, R) -> (B, D), or (B, 2D) = [mean | logvar] if variational."""
        for k in PLANES:
            p = planes.get(k) if isinstance(planes, dict) else None
            want = (self.plane_channels, self.plane_resolution, self.plane_resolution)
            if p is None or p.ndim != 4 or tuple(p.shape[1:]) != want:
                got = None if p is None else tuple(p.shape)
                raise ValueError(f"planes[{k!r}] must have shape (B, {', '.join(map(str, want))}), got {got}")
        x = torch.cat([planes[k] for k in PLANES], dim=1)  # (B, 3C, R, R)
        return self.to_latent(self.conv_encoder(x).flatten(1))

    def decode(self, latent: Tensor) -> dict[str, Tensor]:
        """latent: (B, D) float -> {"xy","xz","yz"}: (B, C, R, R)."""
        if latent.ndim != 2 or latent.shape[1] != self.latent_dim:
            raise ValueError(f"latent must have shape (B, {self.latent_dim}), got {tuple(latent.shape)}")
        x = self.from_latent(latent).reshape(-1, self._bottleneck_channels, self.grid, self.grid)
        x = self.conv_decoder(x)  # (B, 3C, R, R)
        return dict(zip(PLANES, x.split(self.plane_channels, dim=1)))


class SDFDecoder(nn.Module):
    """DeepSDF-style MLP: ``num_layers`` hidden layers of ``hidden_dim`` with the input concatenated again
    at layer ``num_layers // 2``; input (..., in_dim) -> (..., out_dim)."""

    def __init__(
        self,
        in_dim: int,
        *,
        hidden_dim: int = 512,
        num_layers: int = 9,
        out_dim: int = 1,
        activation: str = "softplus",
        softplus_beta: float = 100.0,
        skip: bool = True,
    ):
        super().__init__()
        if num_layers < 1:
            raise ValueError(f"num_layers must be >= 1, got {num_layers}")
        self.in_dim = in_dim
        self.skip_layer = num_layers // 2 if (skip and num_layers > 1) else None
        self.layers = nn.ModuleList()
        for i in range(num_layers):
            cin = in_dim if i == 0 else hidden_dim
            if i == self.skip_layer:
                cin = hidden_dim + in_dim
            self.layers.append(nn.Linear(cin, hidden_dim))
        self.act = make_activation(activation, softplus_beta=softplus_beta)
        self.out = nn.Linear(hidden_dim, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        if x.shape[-1] != self.in_dim:
            raise ValueError(f"x must have shape (..., {self.in_dim}), got {tuple(x.shape)}")
        h = x
        for i, layer in enumerate(self.layers):
            if i == self.skip_layer:
                h = torch.cat([h, x], dim=-1) / math.sqrt(2.0)
            h = self.act(layer(h))
        return self.out(h)


class SDFNet(nn.Module):
    """Conditional neural SDF with a 1-D shape feature. Defaults are the paper's sizes.

    Args:
        latent_dim: D, width of the shape feature s (paper 256).
        plane_channels: C, tri-plane width (paper 128).
        plane_resolution: R (64).
        encoder_hidden, encoder_blocks, encoder_unet, unet_depth, unet_base_channels, encoder_reduce:
            tri-plane PointNet (``TriplanePointNetEncoder``).
        ae_channels: stride-2 conv widths of the plane auto-encoder (R must be divisible by 2^len).
        ae_activation: activation inside the plane auto-encoder.
        decoder_layers, decoder_hidden: SDF MLP (9 layers of 512), skip connection at the middle.
        activation: SDF MLP activation, "softplus" (with ``softplus_beta``) or "relu".
        plane_combine: how the SDF MLP reads the three planes at a query: "sum" (ConvONet, the paper) or
            "concat" (3C features; see ``sample_planes``).
        variational: if true, the bottleneck is a diagonal Gaussian; ``encode`` samples in training and
            returns the mean in eval, and ``forward`` adds a ``kl`` term.
        bounds, padding: coordinate normalisation of the planes.
    """

    def __init__(
        self,
        latent_dim: int = 256,
        plane_channels: int = 128,
        plane_resolution: int = 64,
        encoder_hidden: int = 128,
        encoder_blocks: int = 5,
        encoder_unet: bool = True,
        unet_depth: int = 4,
        unet_base_channels: int = 32,
        encoder_reduce: str = "max",
        ae_channels: list[int] | tuple[int, ...] = (128, 256, 256, 256),
        ae_activation: str = "silu",
        decoder_layers: int = 9,
        decoder_hidden: int = 512,
        activation: str = "softplus",
        softplus_beta: float = 100.0,
        variational: bool = False,
        plane_combine: str = "sum",
        bounds: tuple[float, float] | list[float] = (-0.5, 0.5),
        padding: float = 0.1,
    ):
        super().__init__()
        self.latent_dim = latent_dim
        self.variational = variational
        self.bounds = (float(bounds[0]), float(bounds[1]))
        self.padding = float(padding)
        if plane_combine not in ("sum", "concat"):
            raise ValueError(f"plane_combine must be 'sum' or 'concat', got {plane_combine!r}")
        self.plane_combine = plane_combine
        self.encoder = TriplanePointNetEncoder(
            in_dim=3,
            hidden_dim=encoder_hidden,
            out_dim=plane_channels,
            plane_resolution=plane_resolution,
            num_blocks=encoder_blocks,
            unet=encoder_unet,
            unet_depth=unet_depth,
            unet_base_channels=unet_base_channels,
            reduce=encoder_reduce,
            bounds=self.bounds,
            padding=self.padding,
        )
        self.autoencoder = PlaneAutoEncoder(
            plane_channels,
            plane_resolution,
            latent_dim,
            channels=ae_channels,
            activation=ae_activation,
            variational=variational,
        )
        self.decoder = SDFDecoder(
            3 + plane_channels * (len(PLANES) if plane_combine == "concat" else 1),
            hidden_dim=decoder_hidden,
            num_layers=decoder_layers,
            activation=activation,
            softplus_beta=softplus_beta,
        )

    @staticmethod
    def _check_points(name: str, x: Tensor) -> None:
        if not isinstance(x, Tensor) or x.ndim != 3 or x.shape[-1] != 3:
            got = tuple(x.shape) if isinstance(x, Tensor) else type(x).__name__
            raise ValueError(f"{name} must have shape (B, {'N' if name == 'vertices' else 'P'}, 3), got {got}")

    def encode_distribution(self, vertices: Tensor) -> tuple[Tensor, Tensor | None]:
        """vertices: (B, N, 3) float -> (mean (B, D), logvar (B, D) or None if not variational)."""
        self._check_points("vertices", vertices)
        return self._distribution(self.encoder(vertices))

    def _distribution(self, planes: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        h = self.autoencoder.encode(planes)
        if not self.variational:
            return h, None
        mean, logvar = h.chunk(2, dim=-1)
        return mean, logvar

    def encode(self, vertices: Tensor) -> Tensor:
        """Shape feature s: vertices (B, N, 3) float -> (B, D). Variational: a sample in training, the mean in eval."""
        return self._sample(*self.encode_distribution(vertices))

    def _sample(self, mean: Tensor, logvar: Tensor | None) -> Tensor:
        """s from the encoder's distribution: a reparameterised sample in training when variational, else the mean."""
        if logvar is None or not self.training:
            return mean
        return mean + torch.randn_like(mean) * (0.5 * logvar).exp()

    def decode_planes(self, latent: Tensor) -> dict[str, Tensor]:
        """latent s: (B, D) float -> {"xy","xz","yz"}: (B, C, R, R)."""
        return self.autoencoder.decode(latent)

    def sdf(self, planes: dict[str, Tensor], query: Tensor) -> Tensor:
        """planes {plane: (B, C, R, R)}, query (B, P, 3) float -> signed distance (B, P), negative inside."""
        self._check_points("query", query)
        feats = sample_planes(planes, query, bounds=self.bounds, padding=self.padding,
                              combine=self.plane_combine)  # (B, P, C or 3C)
        return self.decoder(torch.cat([query, feats], dim=-1)).squeeze(-1)

    def sdf_from_latent(self, latent: Tensor, query: Tensor) -> Tensor:
        """latent (B, D), query (B, P, 3) -> (B, P)."""
        return self.sdf(self.decode_planes(latent), query)

    def forward(self, vertices: Tensor, query: Tensor, *, bypass: int = 0) -> dict[str, Tensor]:
        """vertices (B, N, 3), query (B, P, 3) -> {"sdf": (B, P), "latent": (B, D)[, "kl": scalar]}.

        ``bypass`` (a training schedule, `SDFModule`'s ``bypass_share``): the first ``bypass`` of the P queries read
        the tri-plane encoder's planes directly instead of the ones decoded from s, and the output adds
        "plane_mse", the mean squared difference of the decoded planes from the encoder's (those held fixed), relative
        to the encoder planes' mean square (so 1 is a decoder that outputs zeros)."""
        self._check_points("vertices", vertices)
        encoded = self.encoder(vertices)
        mean, logvar = self._distribution(encoded)
        latent = self._sample(mean, logvar)
        planes = self.decode_planes(latent)
        if bypass:
            if not 0 < bypass <= query.shape[1]:
                raise ValueError(f"bypass must be in [0, P={query.shape[1]}], got {bypass}")
            sdf = torch.cat([self.sdf(encoded, query[:, :bypass]), self.sdf(planes, query[:, bypass:])], dim=1)
            target = torch.stack([encoded[k].detach() for k in PLANES])
            error = torch.stack([planes[k] for k in PLANES]) - target
            out = {"sdf": sdf, "latent": latent,
                   "plane_mse": error.pow(2).mean() / target.pow(2).mean().clamp_min(1e-12)}
        else:
            out = {"sdf": self.sdf(planes, query), "latent": latent}
        if logvar is not None:
            out["kl"] = kl_divergence(mean, logvar)
        return out

    @torch.inference_mode()
    def extract_mesh(self, latent: Tensor, *, resolution: int = 128, method: str = "hierarchical",
                     batch_points: int = 65536, precision: str = "fp32"):
        """The zero level set of the SDF of one shape vector ``latent`` (D,) float, by marching cubes in the cube
        (`fourd.ops.extract.extract_mesh`) -> (vertices (M, 3) float32 numpy, faces (F, 3) int64 numpy); no surface
        inside the cube gives F = 0."""
        if not isinstance(latent, Tensor) or latent.ndim != 1:
            got = tuple(latent.shape) if isinstance(latent, Tensor) else type(latent).__name__
            raise ValueError(f"latent must have shape (D,), got {got}")
        planes = self.decode_planes(latent[None])
        return extract_mesh(lambda p: self.sdf(planes, p[None])[0], resolution, method=method,
                            batch_points=batch_points, precision=precision, device=latent.device)
