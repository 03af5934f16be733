"""Gaussian diffusion over flat latents: forward noising, the training objective, DDPM and DDIM samplers.

Continuous time ``s`` in [0, 1] (paper Section 3.2): ``z_s = sqrt(alpha_bar(s)) z_0 + sqrt(1 - alpha_bar(s)) eps``,
``s = 0`` data, ``s = 1`` noise. The default objective is x0 prediction (paper Eq. 5, as in DALLE-2's prior);
``"eps"`` (noise prediction) is also supported.

Model interface (any ``nn.Module`` or callable)::

    model(x (B, D) float, s (B,) float in [0, 1], cond=None or tensor (B, ...), cond_mask=None or bool (B,))
        -> (B, D) prediction of x0 (objective "x0") or of eps (objective "eps")

``cond_mask[b] = True`` means "drop the condition of sample b" (the network then uses its learned null
condition); this is how classifier-free guidance is trained (``cond_mask_prob``) and sampled
(:meth:`GaussianDiffusion.guided_prediction`). ``cond=None`` means no condition at all.

Timesteps: with ``num_train_timesteps = N > 0``, training draws ``s`` from the grid ``{1/N, ..., N/N}`` and
samplers walk a grid of ``steps + 1`` times from 1 to 0 rounded onto it (``steps <= N``). ``N = 0`` trains on
continuous ``s ~ U(0, 1]`` and samples on an even grid.
"""

from __future__ import annotations

from typing import Callable, Optional, Sequence

import torch

from .schedules import get_schedule

__all__ = ["GaussianDiffusion"]

OBJECTIVES = ("x0", "eps")
SAMPLERS = ("ddpm", "ddim")


def _check_batch(name: str, x: torch.Tensor, batch: int) -> None:
    if not torch.is_tensor(x) or x.ndim < 1 or x.shape[0] != batch:
        shape = tuple(x.shape) if torch.is_tensor(x) else type(x).__name__
        raise ValueError(f"{name} must have batch size {batch} on its first axis, got shape {shape}")


def _expand(v: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """(B,) -> (B, 1, ..., 1) broadcastable against ``like`` (B, ...)."""
    return v.reshape(v.shape[0], *([1] * (like.ndim - 1)))


class GaussianDiffusion:
    """Diffusion process (no parameters): noising, loss, samplers, classifier-free guidance.

    Args (keyword-only, plain values so Hydra can build it):
        schedule: name of the ``alpha_bar`` schedule, one of ``fourd.diffusion.schedules.SCHEDULES``.
        objective: ``"x0"`` (the model predicts z_0; paper Eq. 5) or ``"eps"`` (the model predicts the noise).
        num_train_timesteps: size N of the time grid (0 = continuous time); see the module docstring.
        clip_x0: if set, predicted x0 is clamped to ``[-clip_x0, clip_x0]`` while sampling (latents are
            normalised to roughly unit scale, so e.g. 5.0 only removes outliers); None = no clamping.
        default_steps: sampler steps when ``sample`` is called without ``steps`` (None = N, or 1000 if N = 0).
    """

    def __init__(
        self,
        *,
        schedule: str = "cosine",
        objective: str = "x0",
        num_train_timesteps: int = 1000,
        clip_x0: Optional[float] = None,
        default_steps: Optional[int] = None,
    ) -> None:
        if objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
        if num_train_timesteps < 0:
            raise ValueError(f"num_train_timesteps must be >= 0, got {num_train_timesteps}")
        if clip_x0 is not None and clip_x0 <= 0:
            raise ValueError(f"clip_x0 must be positive or None, got {clip_x0}")
        self.schedule_name = schedule
        self.alpha_bar_fn: Callable[[torch.Tensor], torch.Tensor] = get_schedule(schedule)
        self.objective = objective
        self.num_train_timesteps = int(num_train_timesteps)
        self.clip_x0 = None if clip_x0 is None else float(clip_x0)
        self.default_steps = default_steps

    # ------------------------------------------------------------------ schedule helpers
    def alpha_bar(self, s: torch.Tensor) -> torch.Tensor:
        """``alpha_bar(s)``; ``s``: (...) float in [0, 1] -> (...) same dtype."""
        return self.alpha_bar_fn(s)

    def sample_train_times(self, batch: int, *, device=None, generator: Optional[torch.Generator] = None) -> torch.Tensor:
        """Training times (batch,) float32: uniform on the grid {1/N, ..., 1} (or on (0, 1] if N = 0)."""
        n = self.num_train_timesteps
        if n > 0:
            idx = torch.randint(1, n + 1, (batch,), device=device, generator=generator)
            return idx.float() / n
        u = torch.rand(batch, device=device, generator=generator)
        return 1.0 - u  # (0, 1]

    def sampling_times(self, steps: int, *, device=None) -> torch.Tensor:
        """Decreasing times (steps + 1,) float32 from 1 to 0 that a sampler walks (rounded onto the grid)."""
        n = self.num_train_timesteps
        if steps < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        if n > 0:
            if steps > n:
                raise ValueError(f"steps ({steps}) cannot exceed num_train_timesteps ({n})")
            idx = torch.round(torch.linspace(n, 0, steps + 1, dtype=torch.float64)).long()
            return (idx.double() / n).float().to(device)
        return torch.linspace(1.0, 0.0, steps + 1, device=device)

    # ------------------------------------------------------------------ forward process
    def q_sample(
        self,
        x0: torch.Tensor,
        s: torch.Tensor,
        noise: Optional[torch.Tensor] = None,
        *,
        generator: Optional[torch.Generator] = None,
    ) -> torch.Tensor:
        """Noise data to time ``s``: ``sqrt(ab) x0 + sqrt(1 - ab) noise``.

        x0: (B, ...) float; s: (B,) float in [0, 1]; noise: like x0 (None = fresh standard normal).
        Returns (B, ...) like x0.
        """
        if not torch.is_tensor(x0) or x0.ndim < 1 or not torch.is_floating_point(x0):
            raise ValueError(f"x0 must be a float tensor (B, ...), got {getattr(x0, 'shape', type(x0))}")
        if not torch.is_tensor(s) or s.shape != (x0.shape[0],):
            raise ValueError(f"s must be (B,) = ({x0.shape[0]},), got {getattr(s, 'shape', type(s))}")
        if noise is None:
            noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        elif noise.shape != x0.shape:
            raise ValueError(f"noise must match x0 {tuple(x0.shape)}, got {tuple(noise.shape)}")
        ab = _expand(self.alpha_bar(s.to(x0.dtype)), x0)
        return ab.sqrt() * x0 + (1.0 - ab).sqrt() * noise

    def predict_x0(self, output: torch.Tensor, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """x0 estimate (B, D) from a model ``output`` (B, D) at noisy ``x`` (B, D), times ``s`` (B,)."""
        if self.objective == "x0":
            return output
        ab = _expand(self.alpha_bar(s.to(x.dtype)), x)
        return (x - (1.0 - ab).sqrt() * output) / ab.sqrt()

    def predict_eps(self, x0: torch.Tensor, x: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
        """Noise estimate (B, D) implied by an x0 estimate ``x0`` (B, D) at noisy ``x`` (B, D), times ``s`` (B,)."""
        ab = _expand(self.alpha_bar(s.to(x.dtype)), x)
        return (x - ab.sqrt() * x0) / (1.0 - ab).sqrt()

    # ------------------------------------------------------------------ training
    def training_loss(
        self,
        model: Callable,
        x0: torch.Tensor,
        *,
        cond: Optional[torch.Tensor] = None,
        cond_mask_prob: float = 0.0,
        s: Optional[torch.Tensor] = None,
        noise: Optional[torch.Tensor] = None,
        generator: Optional[torch.Generator] = None,
    ) -> torch.Tensor:
        """Mean squared error between the model output and its target (x0, or eps) — a scalar tensor.

        x0: (B, D) float clean latents; cond: (B, ...) condition or None; cond_mask_prob: probability of
        dropping each sample's condition (classifier-free guidance training; ignored without ``cond``);
        s: (B,) float times (None = drawn by ``sample_train_times``); noise: (B, D) (None = fresh normal).
        """
        if not torch.is_tensor(x0) or x0.ndim != 2 or not torch.is_floating_point(x0):
            raise ValueError(f"x0 must be a (B, D) float tensor, got {getattr(x0, 'shape', type(x0))}")
        if not 0.0 <= cond_mask_prob <= 1.0:
            raise ValueError(f"cond_mask_prob must lie in [0, 1], got {cond_mask_prob}")
        b = x0.shape[0]
        if s is None:
            s = self.sample_train_times(b, device=x0.device, generator=generator).to(x0.dtype)
        if noise is None:
            noise = torch.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        x_s = self.q_sample(x0, s, noise)
        cond_mask = None
        if cond is not None:
            _check_batch("cond", cond, b)
            cond_mask = torch.rand(b, device=x0.device, generator=generator) < cond_mask_prob
        out = model(x_s, s, cond=cond, cond_mask=cond_mask)
        if out.shape != x0.shape:
            raise ValueError(f"model output must be {tuple(x0.shape)}, got {tuple(out.shape)}")
        target = x0 if self.objective == "x0" else noise
        return torch.mean((out - target) ** 2)

    # ------------------------------------------------------------------ guidance
    def guided_prediction(
        self,
        model: Callable,
        x: torch.Tensor,
        s: torch.Tensor,
        cond: Optional[torch.Tensor],
        guidance_scale: float = 1.0,
    ) -> torch.Tensor:
        """Classifier-free guided model output (B, D): ``uncond + scale * (cond - uncond)``.

        x: (B, D) noisy latents; s: (B,) times; cond: (B, ...) or None. ``uncond`` is the model with
        ``cond_mask`` all True (its null condition). Scale 0 is exactly the unconditional output, scale 1
        exactly the conditional one (each then needs a single forward pass); otherwise both are computed in
        one doubled batch. Without ``cond`` the scale is ignored and ``model(x, s)`` is returned.
        """
        if cond is None:
            return model(x, s, cond=None, cond_mask=None)
        b = x.shape[0]
        _check_batch("cond", cond, b)
        if guidance_scale == 1.0:
            return model(x, s, cond=cond, cond_mask=torch.zeros(b, dtype=torch.bool, device=x.device))
        if guidance_scale == 0.0:
            return model(x, s, cond=cond, cond_mask=torch.ones(b, dtype=torch.bool, device=x.device))
        mask = torch.cat([torch.zeros(b, dtype=torch.bool), torch.ones(b, dtype=torch.bool)]).to(x.device)
        out = model(torch.cat([x, x]), torch.cat([s, s]), cond=torch.cat([cond, cond]), cond_mask=mask)
        out_cond, out_uncond = out[:b], out[b:]
        return out_uncond + guidance_scale * (out_cond - out_uncond)

    # ------------------------------------------------------------------ sampling
    def _x0_and_eps(self, model, x, s_vec, cond, guidance_scale):
        out = self.guided_prediction(model, x, s_vec, cond, guidance_scale)
        x0 = self.predict_x0(out, x, s_vec)
        if self.clip_x0 is not None:
            x0 = x0.clamp(-self.clip_x0, self.clip_x0)
        eps = self.predict_eps(x0, x, s_vec)
        return x0, eps

    @torch.no_grad()
    def sample(
        self,
        model: Callable,
        shape: Sequence[int],
        *,
        sampler: str = "ddpm",
        steps: Optional[int] = None,
        eta: float = 0.0,
        cond: Optional[torch.Tensor] = None,
        guidance_scale: float = 1.0,
        generator: Optional[torch.Generator] = None,
        device=None,
        dtype: torch.dtype = torch.float32,
        noise: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """Draw latents (B, D) by iterative denoising from ``s = 1`` to ``s = 0``.

        shape: (B, D); sampler: ``"ddpm"`` (ancestral, posterior variance) or ``"ddim"`` (``eta`` = 0
        deterministic, 1 = DDPM-like variance); steps: number of denoising steps (None = ``default_steps``);
        cond: (B, ...) condition or None; guidance_scale: see :meth:`guided_prediction`; generator: seeds all
        randomness (the same generator state gives the same samples); noise: (B, D) starting noise z_1
        (None = drawn from ``generator``). The last step returns the (clipped) x0 prediction.
        """
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler must be one of {SAMPLERS}, got {sampler!r}")
        if eta < 0:
            raise ValueError(f"eta must be >= 0, got {eta}")
        shape = tuple(int(v) for v in shape)
        if len(shape) != 2:
            raise ValueError(f"shape must be (B, D), got {shape}")
        if steps is None:
            steps = self.default_steps or (self.num_train_timesteps or 1000)
        if device is None:
            device = noise.device if noise is not None else (generator.device if generator is not None else "cpu")
        if cond is not None:
            _check_batch("cond", cond, shape[0])
        if noise is None:
            x = torch.randn(shape, generator=generator, device=device, dtype=dtype)
        else:
            if tuple(noise.shape) != shape:
                raise ValueError(f"noise must be {shape}, got {tuple(noise.shape)}")
            x = noise.to(device=device, dtype=dtype)

        times = self.sampling_times(steps, device=device).to(dtype)  # (steps + 1,)
        abs_ = self.alpha_bar(times)
        b = shape[0]
        for i in range(steps):
            s_t, s_prev = times[i], times[i + 1]
            s_vec = s_t.expand(b).contiguous()
            x0, eps = self._x0_and_eps(model, x, s_vec, cond, guidance_scale)
            if i == steps - 1:
                x = x0
                break
            ab_t, ab_prev = abs_[i], abs_[i + 1]
            if sampler == "ddpm":
                alpha = ab_t / ab_prev
                beta = 1.0 - alpha
                coef_x0 = ab_prev.sqrt() * beta / (1.0 - ab_t)
                coef_xt = alpha.sqrt() * (1.0 - ab_prev) / (1.0 - ab_t)
                var = beta * (1.0 - ab_prev) / (1.0 - ab_t)
                z = torch.randn(shape, generator=generator, device=device, dtype=dtype)
                x = coef_x0 * x0 + coef_xt * x + var.clamp_min(0).sqrt() * z
            else:
                sigma = eta * ((1.0 - ab_prev) / (1.0 - ab_t) * (1.0 - ab_t / ab_prev)).clamp_min(0).sqrt()
                dir_coef = (1.0 - ab_prev - sigma**2).clamp_min(0).sqrt()
                x = ab_prev.sqrt() * x0 + dir_coef * eps
                if eta > 0:
                    z = torch.randn(shape, generator=generator, device=device, dtype=dtype)
                    x = x + sigma * z
        return x
