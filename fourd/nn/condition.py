"""Point-cloud condition encoder: (B, N, 3) surface points -> (B, G, C) tokens for cross-attention.

A small PointNet with local grouping (PointNet++-like, without farthest point sampling):

1. a shared per-point MLP gives features (B, N, H), max-pooled into a global feature (B, H);
2. the points are grouped into G = ``num_tokens`` clusters by a few Lloyd (k-means) iterations, started from
   an evenly strided subset of the points (the points of a condition are random surface samples, so a strided
   subset is a random one; the result depends on point order only through this start);
3. a second shared MLP sees [point feature, global feature, point - its cluster centre] and is max-pooled
   within each cluster;
4. a token MLP maps [cluster feature, global feature, cluster centre] to ``out_dim``.

Tokens are ordered by cluster index. Empty clusters (possible only if several start points coincide) get a
zero pooled feature. Grouping runs without gradient (it only picks which points pool together).
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

__all__ = ["PointCloudEncoder", "kmeans_group", "group_max_pool"]


def _mlp(sizes: list[int]) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


@torch.no_grad()
def kmeans_group(points: Tensor, num_groups: int, *, iters: int = 4) -> tuple[Tensor, Tensor]:
    """Cluster each cloud by ``iters`` Lloyd iterations from an evenly strided start.

    points: (B, N, 3) float, N >= num_groups. Returns centres (B, G, 3) float (means of their members, or the
    previous centre when a cluster empties) and assign (B, N) int64, each point's nearest final centre.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    b, n, _ = points.shape
    if not 1 <= num_groups <= n:
        raise ValueError(f"num_groups must lie in [1, N={n}], got {num_groups}")
    start = torch.linspace(0, n - 1, num_groups, device=points.device).round().long()
    centres = points[:, start].clone()  # (B, G, 3)
    for _ in range(iters):
        assign = torch.cdist(points, centres).argmin(dim=-1)  # (B, N)
        sums = torch.zeros_like(centres).scatter_add_(1, assign[..., None].expand(-1, -1, 3), points)
        counts = torch.zeros(b, num_groups, device=points.device, dtype=points.dtype)
        counts.scatter_add_(1, assign, torch.ones_like(assign, dtype=points.dtype))
        centres = torch.where(counts[..., None] > 0, sums / counts.clamp_min(1)[..., None], centres)
    assign = torch.cdist(points, centres).argmin(dim=-1)
    return centres, assign


def group_max_pool(features: Tensor, assign: Tensor, num_groups: int) -> Tensor:
    """Max of ``features`` (B, N, H) over the points of each group; ``assign`` (B, N) int64 in [0, G).

    Returns (B, G, H); a group with no points gets zeros.
    """
    if features.ndim != 3 or assign.shape != features.shape[:2]:
        raise ValueError(f"features must be (B, N, H) and assign (B, N), got {tuple(features.shape)}, {tuple(assign.shape)}")
    b, _, h = features.shape
    out = features.new_full((b, num_groups, h), float("-inf"))
    out = out.scatter_reduce(1, assign[..., None].expand(-1, -1, h), features, reduce="amax", include_self=True)
    return torch.where(torch.isinf(out), torch.zeros_like(out), out)


class PointCloudEncoder(nn.Module):
    """PointNet with k-means local grouping: points (B, N, 3) -> condition tokens (B, num_tokens, out_dim).

    Args:
        out_dim: channels C of each token (the prior's ``cond_dim``).
        num_tokens: G, number of tokens (= clusters).
        hidden: width H of the shared MLPs.
        kmeans_iters: Lloyd iterations of the grouping.
    """

    def __init__(self, out_dim: int, num_tokens: int, *, hidden: int = 128, kmeans_iters: int = 4) -> None:
        super().__init__()
        self.out_dim, self.num_tokens, self.hidden, self.kmeans_iters = out_dim, num_tokens, hidden, kmeans_iters
        self.point_mlp = _mlp([3, hidden, hidden])
        self.local_mlp = _mlp([2 * hidden + 3, hidden, hidden])
        self.token_mlp = _mlp([2 * hidden + 3, hidden, out_dim])

    def forward(self, points: Tensor) -> Tensor:
        """points: (B, N, 3) float with N >= num_tokens -> (B, num_tokens, out_dim)."""
        if not torch.is_tensor(points) or points.ndim != 3 or points.shape[-1] != 3:
            raise ValueError(f"points must be (B, N, 3) float, got {tuple(getattr(points, 'shape', ()))}")
        if points.shape[1] < self.num_tokens:
            raise ValueError(f"points must have N >= num_tokens={self.num_tokens}, got {tuple(points.shape)}")
        b, n, _ = points.shape
        f1 = self.point_mlp(points)  # (B, N, H)
        g = f1.max(dim=1).values  # (B, H)
        centres, assign = kmeans_group(points, self.num_tokens, iters=self.kmeans_iters)  # (B, G, 3), (B, N)
        own_centre = centres.gather(1, assign[..., None].expand(-1, -1, 3))  # (B, N, 3)
        f2 = self.local_mlp(torch.cat([f1, g[:, None].expand(-1, n, -1), points - own_centre], dim=-1))  # (B, N, H)
        pooled = group_max_pool(f2, assign, self.num_tokens)  # (B, G, H)
        tokens = torch.cat([pooled, g[:, None].expand(-1, self.num_tokens, -1), centres], dim=-1)
        return self.token_mlp(tokens)  # (B, G, out_dim)
