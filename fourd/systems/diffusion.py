"""`LatentDiffusionModule`: stage 2, diffusion over z = [s | m] encoded by the frozen stage-1 networks (Sec. 3.2).

Stage 1 is a frozen submodule (`fourd.stage1.Stage1`, as latent-diffusion holds its first stage): its
weights are part of this system's state dict and its configs and provenance (source paths, sha256) are stored in
the checkpoint's ``stage1`` section, so a stage-2 checkpoint decodes the same whatever later happens to the
stage-1 run folders. The latent layout (shape_dim, num_parts, motion_dim) is read from the stage-1 networks.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Callable, Dict, Optional, Union

import torch
from torch import nn

from fourd.checkpoints import CheckpointError
from fourd.diffusion import GaussianDiffusion
from fourd.stage1 import Stage1
from fourd.systems.base import BaseModule


class LatentDiffusionModule(BaseModule):
    """Args:
        prior: the denoiser (`fourd.nn.prior.PriorTransformer`) as a partial that takes the latent layout
            (``latent_dim``, ``shape_dim``, ``num_parts``, ``motion_dim``), or a built module of that layout.
        diffusion: the `GaussianDiffusion` process (schedule, objective, samplers).
        stage1: the frozen `Stage1`, or ``{"sdf": .ckpt or run folder, "deformation": ...}`` to load it from
            (``prefer``: a run folder's one best checkpoint, or ``last``).
        latents_file: where the encoded latents live (made by train.py when missing or stale).
        condition: ``"none"`` (unconditional) or ``"pointcloud"`` (the batch's ``condition_points``).
        condition_encoder: the point-cloud encoder (`fourd.nn.condition.PointCloudEncoder`) when conditional.
        condition_dropout: probability of dropping the condition per sample (classifier-free guidance).
        sampler: ``{"name": ddpm|ddim, "steps", "eta", "guidance_scale"}`` for previews and generation.
    """

    monitor = "val/loss"

    def __init__(self, prior: nn.Module, diffusion: GaussianDiffusion, *, optimizer: Callable,
                 scheduler: Optional[Callable] = None, stage1: Union[Stage1, Dict[str, str]],
                 latents_file: Optional[str] = None, condition: str = "none",
                 condition_encoder: Optional[nn.Module] = None, condition_dropout: float = 0.1,
                 sampler: Optional[Dict] = None):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        if condition not in ("none", "pointcloud"):
            raise ValueError(f"model.condition must be 'none' or 'pointcloud' for diffusion, got {condition!r}")
        if condition == "pointcloud" and condition_encoder is None:
            raise ValueError("model.condition=pointcloud needs model.condition_encoder")
        if isinstance(stage1, Mapping):
            stage1 = Stage1.from_checkpoints(stage1["sdf"], stage1["deformation"], prefer=stage1.get("prefer", "best"))
        self.stage1 = stage1
        layout = stage1.layout
        self.shape_dim, self.num_parts, self.motion_dim = layout["shape_dim"], layout["num_parts"], layout["motion_dim"]
        self.latent_dim = self.shape_dim + self.num_parts * self.motion_dim
        if not isinstance(prior, nn.Module):
            prior = prior(latent_dim=self.latent_dim, **layout)
        self.prior = prior
        self.diffusion = diffusion
        self.condition = condition
        self.condition_encoder = condition_encoder if condition == "pointcloud" else None
        self.condition_dropout = condition_dropout
        self.latents_file = latents_file
        self.sampler = {"name": "ddim", "steps": 50, "eta": 0.0, "guidance_scale": 1.0, **(sampler or {})}
        self.register_buffer("latent_mean", torch.zeros(self.latent_dim))
        self.register_buffer("latent_std", torch.ones(self.latent_dim))
        self.register_buffer("stats_set", torch.tensor(False))

    # ------------------------------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: Dict[str, Any]) -> None:
        super().on_save_checkpoint(checkpoint)
        checkpoint["stage1"] = self.stage1.stored()

    @classmethod
    def checkpoint_objects(cls, checkpoint: Dict[str, Any], source: str) -> Dict[str, Any]:
        if not isinstance(checkpoint.get("stage1"), dict):
            raise CheckpointError(f"{source}: a stage-2 checkpoint without its embedded stage 1 (made before stage 1 "
                                  "was embedded?); retrain stage 2")
        return {"stage1": Stage1.from_stored(checkpoint["stage1"], source)}

    def datamodule_kwargs(self) -> Dict[str, str]:
        return {"latents": self.latents_file}

    def setup(self, stage: Optional[str] = None) -> None:
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if stage == "fit" and dm is not None and not bool(self.stats_set):
            dm.setup(stage)
            mean, std = (torch.as_tensor(dm.latent_stats[k]) for k in ("mean", "std"))
            if mean.shape != (self.latent_dim,):
                raise ValueError(f"latents in {self.latents_file} have {mean.shape[0]} dimensions; the model expects "
                                 f"shape_dim + num_parts * motion_dim = {self.latent_dim}")
            self.latent_mean.copy_(mean)
            self.latent_std.copy_(std)
            self.stats_set.fill_(True)

    # ------------------------------------------------------------------------------------------ latents
    def normalize(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.latent_mean) / self.latent_std

    def denormalize(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.latent_std + self.latent_mean

    def split_latent(self, z: torch.Tensor):
        """z (B, D) -> shape (B, shape_dim), motion (B, num_parts, motion_dim)."""
        return z[:, : self.shape_dim], z[:, self.shape_dim :].reshape(-1, self.num_parts, self.motion_dim)

    def encode_condition(self, points: Optional[torch.Tensor]) -> Optional[torch.Tensor]:
        """points (B, C, 3) -> condition tokens (B, M, cond_dim), or None when unconditional."""
        if self.condition_encoder is None or points is None:
            return None
        return self.condition_encoder(points)

    # ------------------------------------------------------------------------------------------ training
    def losses(self, batch, generator: Optional[torch.Generator] = None) -> Dict[str, torch.Tensor]:
        x0 = self.normalize(batch["latent"])
        cond = self.encode_condition(batch.get("condition_points"))
        loss = self.diffusion.training_loss(self.prior, x0, cond=cond,
                                            cond_mask_prob=self.condition_dropout if cond is not None else 0.0,
                                            generator=generator)
        return {"loss": loss}

    def training_step(self, batch, batch_idx):
        parts = self.losses(batch)
        self.check_finite(parts["loss"], parts)
        self.log("train/loss", parts["loss"], prog_bar=True, on_step=True, on_epoch=True, batch_size=len(batch["latent"]),
                 sync_dist=True)
        return parts["loss"]

    def validation_step(self, batch, batch_idx):
        gen = torch.Generator(device=self.device).manual_seed(1000 + batch_idx)  # the same noise every epoch
        parts = self.losses(batch, generator=gen)
        self.log("val/loss", parts["loss"], prog_bar=True, on_epoch=True, batch_size=len(batch["latent"]), sync_dist=True)

    # ------------------------------------------------------------------------------------------ sampling
    @torch.no_grad()
    def sample(self, num: int, *, condition_points: Optional[torch.Tensor] = None, seed: int = 0,
               sampler: Optional[Dict] = None) -> torch.Tensor:
        """``num`` latents z (num, D), denormalised; ``condition_points`` (num, C, 3) when conditional."""
        opts = {**self.sampler, **(sampler or {})}
        cond = self.encode_condition(condition_points)
        gen = torch.Generator(device=self.device).manual_seed(seed)
        x = self.diffusion.sample(self.prior, (num, self.latent_dim), sampler=opts["name"], steps=opts["steps"],
                                  eta=opts["eta"], cond=cond, guidance_scale=opts["guidance_scale"] if cond is not None else 1.0,
                                  generator=gen, device=self.device)
        return self.denormalize(x)

    def decode(self, z: torch.Tensor, num_frames: int = 16, *, resolution: int = 128, **kwargs):
        """z (D,) -> `MeshSequence` at ``num_frames`` times in [0, 1] (`Stage1.decode`)."""
        shape, motion = self.split_latent(z[None])
        times = torch.linspace(0, 1, num_frames, device=z.device)
        return self.stage1.decode(shape[0], motion[0], times, resolution=resolution, **kwargs)
