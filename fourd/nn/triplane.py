"""Tri-plane PointNet encoder (ConvONet's LocalPoolPointnet) and a small 2-D U-Net.

The encoder lifts points to features with residual fully connected blocks; between blocks every point's
feature is concatenated with the features max-pooled over the tri-plane cells it lies in, so points
exchange information locally. The last per-point features are averaged into three R x R planes, and an
optional U-Net (shared by the three planes) refines each plane.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fourd.ops.triplane import PLANES, local_pool, scatter_to_planes

__all__ = ["ResnetBlockFC", "UNet2d", "TriplanePointNetEncoder", "make_activation"]


def make_activation(name: str, *, softplus_beta: float = 100.0) -> nn.Module:
    """``"relu"``, ``"softplus"`` (with ``softplus_beta``), ``"silu"`` or ``"leaky_relu"``."""
    if name == "relu":
        return nn.ReLU()
    if name == "softplus":
        return nn.Softplus(beta=softplus_beta)
    if name == "silu":
        return nn.SiLU()
    if name == "leaky_relu":
        return nn.LeakyReLU(0.2)
    raise ValueError(f"activation must be relu, softplus, silu or leaky_relu, got {name!r}")


class ResnetBlockFC(nn.Module):
    """``x + fc_1(act(fc_0(act(x))))`` with a linear shortcut when widths differ; ``fc_1`` starts at zero."""

    def __init__(self, in_dim: int, out_dim: int | None = None, hidden_dim: int | None = None):
        super().__init__()
        out_dim = in_dim if out_dim is None else out_dim
        hidden_dim = min(in_dim, out_dim) if hidden_dim is None else hidden_dim
        self.fc_0 = nn.Linear(in_dim, hidden_dim)
        self.fc_1 = nn.Linear(hidden_dim, out_dim)
        self.act = nn.ReLU()
        self.shortcut = None if in_dim == out_dim else nn.Linear(in_dim, out_dim, bias=False)
        nn.init.zeros_(self.fc_1.weight)

    def forward(self, x: Tensor) -> Tensor:
        dx = self.fc_1(self.act(self.fc_0(self.act(x))))
        return (x if self.shortcut is None else self.shortcut(x)) + dx


class UNet2d(nn.Module):
    """A plain 2-D U-Net: ``depth`` levels, two 3x3 conv + ReLU per level, max-pool down,
    transposed-conv up, skip concatenation, 1x1 output conv.

    Input (B, in_channels, R, R) -> output (B, out_channels, R, R); R must be divisible by 2^(depth-1).
    """

    def __init__(self, in_channels: int, out_channels: int, *, base_channels: int = 32, depth: int = 4):
        super().__init__()
        if depth < 1:
            raise ValueError(f"depth must be >= 1, got {depth}")
        self.depth = depth
        widths = [base_channels * 2**i for i in range(depth)]
        self.down = nn.ModuleList()
        c = in_channels
        for w in widths:
            self.down.append(self._block(c, w))
            c = w
        self.up_conv = nn.ModuleList()
        self.up = nn.ModuleList()
        for w in reversed(widths[:-1]):
            self.up_conv.append(nn.ConvTranspose2d(c, w, kernel_size=2, stride=2))
            self.up.append(self._block(2 * w, w))
            c = w
        self.out = nn.Conv2d(c, out_channels, kernel_size=1)

    @staticmethod
    def _block(cin: int, cout: int) -> nn.Sequential:
        return nn.Sequential(
            nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(), nn.Conv2d(cout, cout, 3, padding=1), nn.ReLU()
        )

    def forward(self, x: Tensor) -> Tensor:
        """x: (B, C_in, R, R) float -> (B, C_out, R, R)."""
        if x.ndim != 4:
            raise ValueError(f"x must have shape (B, C, R, R), got {tuple(x.shape)}")
        factor = 2 ** (self.depth - 1)
        if x.shape[-1] % factor or x.shape[-2] % factor:
            raise ValueError(f"x spatial size {tuple(x.shape[-2:])} must be divisible by {factor}")
        skips = []
        for i, block in enumerate(self.down):
            if i > 0:
                x = torch.nn.functional.max_pool2d(x, 2)
            x = block(x)
            skips.append(x)
        for up_conv, block, skip in zip(self.up_conv, self.up, reversed(skips[:-1])):
            x = block(torch.cat([up_conv(x), skip], dim=1))
        return self.out(x)


class TriplanePointNetEncoder(nn.Module):
    """Points (B, N, 3) -> tri-plane features {"xy", "xz", "yz"}: (B, C, R, R).

    Args:
        in_dim: point feature width (3 for xyz).
        hidden_dim: width of the residual blocks.
        out_dim: plane channels C (paper 128).
        plane_resolution: R (paper 64).
        num_blocks: residual blocks (ConvONet 5).
        unet: refine every plane with a shared ``UNet2d``.
        unet_depth, unet_base_channels: U-Net size.
        reduce: pooling between blocks ("max" like ConvONet, or "mean").
        plane_reduce: pooling of the final features onto the planes ("mean" like ConvONet).
        bounds, padding: coordinate normalisation (see ``fourd.ops.triplane``).
    """

    def __init__(
        self,
        in_dim: int = 3,
        hidden_dim: int = 128,
        out_dim: int = 128,
        plane_resolution: int = 64,
        num_blocks: int = 5,
        unet: bool = True,
        unet_depth: int = 4,
        unet_base_channels: int = 32,
        reduce: str = "max",
        plane_reduce: str = "mean",
        bounds: tuple[float, float] | list[float] = (-0.5, 0.5),
        padding: float = 0.1,
    ):
        super().__init__()
        if num_blocks < 1:
            raise ValueError(f"num_blocks must be >= 1, got {num_blocks}")
        self.in_dim = in_dim
        self.out_dim = out_dim
        self.plane_resolution = plane_resolution
        self.reduce = reduce
        self.plane_reduce = plane_reduce
        self.bounds = (float(bounds[0]), float(bounds[1]))
        self.padding = float(padding)
        self.fc_pos = nn.Linear(in_dim, 2 * hidden_dim)
        self.blocks = nn.ModuleList([ResnetBlockFC(2 * hidden_dim, hidden_dim) for _ in range(num_blocks)])
        self.fc_c = nn.Linear(hidden_dim, out_dim)
        self.unet = UNet2d(out_dim, out_dim, base_channels=unet_base_channels, depth=unet_depth) if unet else None

    def point_features(self, points: Tensor) -> Tensor:
        """points: (B, N, in_dim) float (first three columns are xyz) -> per-point features (B, N, C)."""
        if points.ndim != 3 or points.shape[-1] != self.in_dim:
            raise ValueError(f"points must have shape (B, N, {self.in_dim}), got {tuple(points.shape)}")
        xyz = points[..., :3]
        net = self.blocks[0](self.fc_pos(points))  # (B, N, hidden)
        for block in self.blocks[1:]:
            pooled = local_pool(
                xyz, net, self.plane_resolution, bounds=self.bounds, padding=self.padding, reduce=self.reduce
            )
            net = block(torch.cat([net, pooled], dim=-1))  # (B, N, hidden)
        return self.fc_c(net)  # (B, N, C)

    def forward(self, points: Tensor) -> dict[str, Tensor]:
        """points: (B, N, in_dim) float -> {"xy", "xz", "yz"}: (B, C, R, R) float."""
        feats = self.point_features(points)
        planes = scatter_to_planes(
            points[..., :3],
            feats,
            self.plane_resolution,
            bounds=self.bounds,
            padding=self.padding,
            reduce=self.plane_reduce,
        )
        if self.unet is not None:
            b = feats.shape[0]
            stacked = torch.cat([planes[k] for k in PLANES], dim=0)  # (3B, C, R, R), one shared U-Net
            refined = self.unet(stacked)
            planes = {k: refined[i * b : (i + 1) * b] for i, k in enumerate(PLANES)}
        return planes
