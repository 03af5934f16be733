"""DALLE-2-style diffusion prior: a causal transformer that predicts the clean latent z_0 = [s | m].

Paper Section 3.2 uses the DALLE-2 prior (Ramesh et al. 2022) as the denoiser Omega over the flat latent
``z = concat(s, m)`` (shape feature ``s`` of ``shape_dim`` = 256, motion features ``m`` of ``num_parts`` (K=40)
x ``motion_dim`` (64), flattened part-major). Conditioning on a point cloud follows latent diffusion
(Rombach et al. 2022): condition tokens from an encoder (``fourd.nn.condition.PointCloudEncoder``) are attended
to by a cross-attention layer in every block. A learned null condition replaces the condition of every sample
whose ``cond_mask`` is True (classifier-free guidance dropout), and is also what ``cond=None`` means.

Token sequence (all of width ``width``, each with a learned position embedding), in this order:

- ``layout="single"`` (DALLE-2): ``[time, latent, query]``; the latent is one token (a linear map of all of z),
  the prediction is read from the final (query) token and mapped back to ``latent_dim``.
- ``layout="tokenised"``: ``[time, shape_1..shape_S, motion_1..motion_K, query_1..query_L]`` with
  ``S = shape_tokens`` tokens for equal chunks of ``s``, one token per part's motion feature, and ``L = S + K``
  learned query tokens. Under the causal mask a latent token cannot see the tokens after it, so outputs are read
  from the query tokens, which come last and see the whole latent: ``query_j`` is mapped back to the j-th latent
  chunk (shape chunk j for j <= S, else part j - S's motion feature), and the chunks are concatenated in the
  latent's own layout ``[s | m_1 | ... | m_K]``.

Defaults: DALLE-2's prior is a 1 B-parameter, 24-layer, 2048-wide model for 768-D CLIP latents; the paper
does not give its size. Defaults here are a smaller width 512, depth 12, heads 8 (about 43 M parameters for the
paper's D = 256 + 40 * 64 = 2816, 56 M with 256-channel cross-attention), sensible for ~1.7 k training sequences;
change them in the model config.
"""

from __future__ import annotations

import math
from typing import Optional

import torch
import torch.nn.functional as F
from torch import Tensor, nn

__all__ = ["PriorTransformer", "timestep_embedding"]

LAYOUTS = ("single", "tokenised")


def timestep_embedding(s: Tensor, dim: int, *, scale: float = 1000.0, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embedding (B, dim) of continuous times ``s`` (B,) float (multiplied by ``scale`` first)."""
    if s.ndim != 1:
        raise ValueError(f"s must be (B,), got {tuple(s.shape)}")
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=s.device, dtype=torch.float32) / half)
    ang = (s.float() * scale)[:, None] * freqs[None]  # (B, dim/2)
    emb = torch.cat([torch.cos(ang), torch.sin(ang)], dim=-1)
    if dim % 2:
        emb = F.pad(emb, (0, 1))
    return emb


class Attention(nn.Module):
    """Multi-head attention; self-attention when ``context`` is None (optionally causal), else cross-attention."""

    def __init__(self, width: int, heads: int, *, context_dim: Optional[int] = None, dropout: float = 0.0):
        super().__init__()
        if width % heads:
            raise ValueError(f"width ({width}) must be divisible by heads ({heads})")
        self.heads = heads
        self.dropout = dropout
        self.q = nn.Linear(width, width)
        self.kv = nn.Linear(context_dim or width, 2 * width)
        self.out = nn.Linear(width, width)

    def forward(self, x: Tensor, context: Optional[Tensor] = None, *, causal: bool = False) -> Tensor:
        b, n, c = x.shape
        ctx = x if context is None else context
        q = self.q(x).view(b, n, self.heads, c // self.heads).transpose(1, 2)  # (B, H, N, C/H)
        k, v = self.kv(ctx).view(b, ctx.shape[1], 2, self.heads, c // self.heads).permute(2, 0, 3, 1, 4)
        y = F.scaled_dot_product_attention(
            q, k, v, is_causal=causal and context is None, dropout_p=self.dropout if self.training else 0.0
        )  # (B, H, N, C/H)
        return self.out(y.transpose(1, 2).reshape(b, n, c))


class Block(nn.Module):
    """Pre-norm transformer block: (causal) self-attention, optional cross-attention, MLP."""

    def __init__(self, width: int, heads: int, *, mlp_ratio: float, cross: bool, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(width)
        self.attn = Attention(width, heads, dropout=dropout)
        self.cross = cross
        if cross:
            self.norm_x = nn.LayerNorm(width)
            self.cross_attn = Attention(width, heads, dropout=dropout)
        self.norm2 = nn.LayerNorm(width)
        hidden = int(width * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(), nn.Linear(hidden, width), nn.Dropout(dropout))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: Tensor, context: Optional[Tensor], *, causal: bool) -> Tensor:
        x = x + self.drop(self.attn(self.norm1(x), causal=causal))
        if self.cross:
            x = x + self.drop(self.cross_attn(self.norm_x(x), context))
        return x + self.mlp(self.norm2(x))


class PriorTransformer(nn.Module):
    """Causal transformer denoiser with the ``fourd.diffusion`` model interface (see module docstring).

    Args:
        latent_dim: D, size of the flat latent. For ``layout="tokenised"`` it must equal
            ``shape_dim + num_parts * motion_dim``.
        layout: ``"single"`` (one latent token) or ``"tokenised"`` (shape chunks + one token per part).
        shape_dim, num_parts, motion_dim, shape_tokens: the latent's layout (used by ``"tokenised"``);
            ``shape_dim`` must be divisible by ``shape_tokens``.
        width, depth, heads, mlp_ratio: transformer size.
        cond_dim: channels of the condition tokens; None builds an unconditional model (no cross-attention).
        dropout: attention / residual dropout.
        causal: causal self-attention (DALLE-2); False gives full attention.
        time_scale: multiplies ``s`` in [0, 1] before the sinusoidal embedding (1000 ~ DDPM step indices).
    """

    def __init__(
        self,
        latent_dim: int,
        *,
        layout: str = "single",
        shape_dim: int = 256,
        num_parts: int = 40,
        motion_dim: int = 64,
        shape_tokens: int = 1,
        width: int = 512,
        depth: int = 12,
        heads: int = 8,
        mlp_ratio: float = 4.0,
        cond_dim: Optional[int] = None,
        dropout: float = 0.0,
        causal: bool = True,
        time_scale: float = 1000.0,
    ) -> None:
        super().__init__()
        if layout not in LAYOUTS:
            raise ValueError(f"layout must be one of {LAYOUTS}, got {layout!r}")
        if layout == "tokenised":
            if latent_dim != shape_dim + num_parts * motion_dim:
                raise ValueError(
                    f"tokenised layout needs latent_dim == shape_dim + num_parts * motion_dim = "
                    f"{shape_dim} + {num_parts} * {motion_dim}, got {latent_dim}"
                )
            if shape_tokens < 1 or shape_dim % shape_tokens:
                raise ValueError(f"shape_dim ({shape_dim}) must be divisible by shape_tokens ({shape_tokens})")
        self.latent_dim = latent_dim
        self.layout = layout
        self.shape_dim, self.num_parts, self.motion_dim, self.shape_tokens = shape_dim, num_parts, motion_dim, shape_tokens
        self.width = width
        self.cond_dim = cond_dim
        self.causal = causal
        self.time_scale = time_scale

        self.time_mlp = nn.Sequential(nn.Linear(width, 4 * width), nn.SiLU(), nn.Linear(4 * width, width))
        if layout == "single":
            self.num_latent_tokens = 1
            self.latent_in = nn.Linear(latent_dim, width)
            self.latent_out = nn.Linear(width, latent_dim)
        else:
            self.num_latent_tokens = shape_tokens + num_parts
            chunk = shape_dim // shape_tokens
            self.shape_in, self.shape_out = nn.Linear(chunk, width), nn.Linear(width, chunk)
            self.motion_in, self.motion_out = nn.Linear(motion_dim, width), nn.Linear(width, motion_dim)
        n_queries = 1 if layout == "single" else self.num_latent_tokens
        self.queries = nn.Parameter(torch.randn(n_queries, width) * 0.02)
        self.seq_len = 1 + self.num_latent_tokens + n_queries
        self.pos_emb = nn.Parameter(torch.randn(self.seq_len, width) * 0.02)
        if cond_dim is not None:
            self.cond_proj = nn.Sequential(nn.Linear(cond_dim, width), nn.LayerNorm(width))
            self.null_cond = nn.Parameter(torch.randn(1, width) * 0.02)  # (1, C) learned null condition token
        self.blocks = nn.ModuleList(
            Block(width, heads, mlp_ratio=mlp_ratio, cross=cond_dim is not None, dropout=dropout) for _ in range(depth)
        )
        self.norm_out = nn.LayerNorm(width)

    # ------------------------------------------------------------------ pieces
    def _check_inputs(self, x: Tensor, s: Tensor, cond: Optional[Tensor], cond_mask: Optional[Tensor]) -> None:
        if not torch.is_tensor(x) or x.ndim != 2 or x.shape[1] != self.latent_dim:
            raise ValueError(f"x must be (B, {self.latent_dim}) float, got {tuple(getattr(x, 'shape', ()))}")
        b = x.shape[0]
        if not torch.is_tensor(s) or s.shape != (b,):
            raise ValueError(f"s must be (B,) = ({b},) float in [0, 1], got {tuple(getattr(s, 'shape', ()))}")
        if cond is not None:
            if self.cond_dim is None:
                raise ValueError("cond was given but this PriorTransformer was built with cond_dim=None")
            if cond.ndim not in (2, 3) or cond.shape[0] != b or cond.shape[-1] != self.cond_dim:
                raise ValueError(
                    f"cond must be (B, M, {self.cond_dim}) or (B, {self.cond_dim}) with B={b}, got {tuple(cond.shape)}"
                )
        if cond_mask is not None and (cond_mask.dtype != torch.bool or cond_mask.shape != (b,)):
            raise ValueError(f"cond_mask must be (B,) = ({b},) bool, got {tuple(cond_mask.shape)} {cond_mask.dtype}")

    def embed_latent(self, x: Tensor) -> Tensor:
        """Latent tokens (B, L, C) of the flat latent ``x`` (B, D)."""
        if self.layout == "single":
            return self.latent_in(x)[:, None]  # (B, 1, C)
        b = x.shape[0]
        shape = x[:, : self.shape_dim].reshape(b, self.shape_tokens, -1)  # (B, S, D_s/S)
        motion = x[:, self.shape_dim :].reshape(b, self.num_parts, self.motion_dim)  # (B, K, 64)
        return torch.cat([self.shape_in(shape), self.motion_in(motion)], dim=1)  # (B, S+K, C)

    def read_latent(self, h: Tensor) -> Tensor:
        """Flat latent (B, D) from the query-token outputs ``h`` (B, Q, C)."""
        if self.layout == "single":
            return self.latent_out(h[:, -1])
        b = h.shape[0]
        shape = self.shape_out(h[:, : self.shape_tokens]).reshape(b, -1)  # (B, D_s)
        motion = self.motion_out(h[:, self.shape_tokens :]).reshape(b, -1)  # (B, K*64)
        return torch.cat([shape, motion], dim=1)

    def condition_tokens(self, cond: Optional[Tensor], cond_mask: Optional[Tensor], batch: int) -> Optional[Tensor]:
        """Cross-attention context (B, M, C): projected ``cond``, the null token where ``cond_mask`` is True."""
        if self.cond_dim is None:
            return None
        null = self.null_cond.unsqueeze(0)  # (1, 1, C)
        if cond is None:
            return null.expand(batch, -1, -1)
        if cond.ndim == 2:
            cond = cond[:, None]  # (B, 1, cond_dim)
        ctx = self.cond_proj(cond)  # (B, M, C)
        if cond_mask is not None:
            ctx = torch.where(cond_mask[:, None, None], null.expand_as(ctx), ctx)
        return ctx

    def forward_tokens(
        self, x: Tensor, s: Tensor, cond: Optional[Tensor] = None, cond_mask: Optional[Tensor] = None
    ) -> Tensor:
        """Final hidden states (B, seq_len, C) of every token (after the output LayerNorm)."""
        self._check_inputs(x, s, cond, cond_mask)
        b = x.shape[0]
        t = self.time_mlp(timestep_embedding(s, self.width, scale=self.time_scale).to(x.dtype))[:, None]  # (B, 1, C)
        tokens = torch.cat([t, self.embed_latent(x), self.queries.expand(b, -1, -1)], dim=1)  # (B, seq_len, C)
        h = tokens + self.pos_emb
        ctx = self.condition_tokens(cond, cond_mask, b)
        for block in self.blocks:
            h = block(h, ctx, causal=self.causal)
        return self.norm_out(h)

    def forward(
        self, x: Tensor, s: Tensor, cond: Optional[Tensor] = None, cond_mask: Optional[Tensor] = None
    ) -> Tensor:
        """Predicted latent (B, D).

        x: (B, D) float noisy latent; s: (B,) float times in [0, 1]; cond: (B, M, cond_dim) or (B, cond_dim)
        float condition tokens, or None (= null condition); cond_mask: (B,) bool, True = drop the condition.
        """
        h = self.forward_tokens(x, s, cond, cond_mask)
        n_queries = self.queries.shape[0]
        return self.read_latent(h[:, -n_queries:])
