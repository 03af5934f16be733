"""`DeformationModule`: trains the neural deformation representation (skinning predictor, motion encoder,
transformation decoder; correspondence loss, Eq. 4)."""

from __future__ import annotations

from typing import Callable, Dict, Optional

import torch

from fourd.data.formats import MeshSequence
from fourd.nn.deformation import DeformationNet, correspondence_loss
from fourd.systems.base import BaseModule, val_dataset


def part_usage_kl(weights: torch.Tensor) -> torch.Tensor:
    """``log K - H(u)`` averaged over the batch, u (B, K) the mean skinning weight of each part over a shape's
    vertices: 0 when every part carries the same share, log K when one part carries everything.
    weights: (B, N, K) float -> scalar."""
    if weights.ndim != 3:
        raise ValueError(f"weights must have shape (B, N, K), got {tuple(weights.shape)}")
    u = weights.mean(1).clamp_min(1e-12)  # (B, K)
    return (u * (u * weights.shape[-1]).log()).sum(-1).mean()


class DeformationModule(BaseModule):
    """Args:
        net: the `DeformationNet`.
        optimizer, scheduler: partials (see `BaseModule`).
        norm_order: order l of the norm in the correspondence loss (Eq. 4): 2 (Euclidean) or 1.
        usage_weight: weight of the part-usage term ``log K - H(u)``, u the shape's mean skinning weight per part
            (the KL divergence of u from uniform use): it pulls weight towards parts no vertex uses (0: off, the
            paper's plain Eq. 4).
        image_every_n_epochs: draw reconstructed sequences and skinning weights every so many epochs (0: never).
        image_frames: frames in the TensorBoard strip.
        input_key: batch key the motion encoder reads: "vertices", or "input_points" (completion: the motion comes
            from the noisy point tracks; skinning weights and centres still come from the clean frame-0 vertices,
            as at inference they come from the frame-0 mesh).
    """

    monitor = "val/correspondence"

    def __init__(self, net: DeformationNet, *, optimizer: Callable, scheduler: Optional[Callable] = None,
                 norm_order: float = 2, usage_weight: float = 0.0, image_every_n_epochs: int = 5,
                 image_frames: int = 6, input_key: str = "vertices"):
        super().__init__(optimizer=optimizer, scheduler=scheduler)
        self.net = net
        self.norm_order = norm_order
        if usage_weight < 0:
            raise ValueError(f"model.usage_weight must be >= 0, got {usage_weight}")
        self.usage_weight = float(usage_weight)
        self.image_every_n_epochs = image_every_n_epochs
        self.image_frames = image_frames
        if input_key not in ("vertices", "input_points"):
            raise ValueError(f"model.input_key must be 'vertices' or 'input_points', got {input_key!r}")
        self.input_key = input_key

    def forward_batch(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        """The deformation net on a batch, the motion encoded from ``batch[input_key]`` (the rig always comes from
        the clean frame-0 vertices, as at inference it comes from the frame-0 mesh)."""
        motion_points = None if self.input_key == "vertices" else batch[self.input_key]
        return self.net(batch["vertices"], batch["times"], motion_points=motion_points)

    def losses(self, batch: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        out = self.forward_batch(batch)
        loss = correspondence_loss(out["vertices"], batch["vertices"], order=self.norm_order)
        with torch.no_grad():  # mean L2 distance of the predicted vertex tracks, whatever the loss's norm
            err = (out["vertices"] - batch["vertices"]).norm(dim=-1).mean()
        parts = {"correspondence": err}
        if self.usage_weight > 0:
            parts["usage_kl"] = part_usage_kl(out["weights"])
            loss = loss + self.usage_weight * parts["usage_kl"]
        parts["loss"] = loss
        return parts, out

    def training_step(self, batch, batch_idx):
        parts, _ = self.losses(batch)
        self.check_finite(parts["loss"], parts)
        bs = batch["vertices"].shape[0]
        for k, v in parts.items():
            self.log(f"train/{k}", v, prog_bar=k == "loss", on_step=True, on_epoch=True, batch_size=bs, sync_dist=True)
        return parts["loss"]

    def validation_step(self, batch, batch_idx):
        parts, out = self.losses(batch)
        bs = batch["vertices"].shape[0]
        for k, v in parts.items():
            self.log(f"val/{k}", v, prog_bar=k == "correspondence", on_epoch=True, batch_size=bs, sync_dist=True)
        if batch_idx == 0 and self.visual_epoch(self.image_every_n_epochs) and self.tensorboard is not None:
            self._pictures(batch, out)

    def _pictures(self, batch, out) -> None:
        from fourd.io.preview import color_by_part, comparison_image

        dataset = val_dataset(self)
        if dataset is None:
            return
        gt = dataset.get_mesh(int(batch["index"][0]))
        mesh_v0 = torch.as_tensor(gt.vertices[0], device=self.device)[None]
        rig = self.net.rig(mesh_v0)
        pred = self.net.animate(mesh_v0, out["motion"][:1], batch["times"][:1], rig)[0]
        weights = rig.weights[0]
        pred = MeshSequence(pred.detach().cpu().numpy(), gt.faces)
        rows = [("predicted", pred), ("ground truth", gt)]
        self.log_image("val/sequence", comparison_image(rows, num_frames=self.image_frames, size=160, share_camera=True))
        colors = color_by_part(weights.detach().cpu().numpy())
        parts = comparison_image([("skinning weights (strongest part)", gt.select_frames([0]))], num_frames=1,
                                 size=256, colors=[colors])
        self.log_image("val/skinning", parts)
        self.log_mesh("val/skinning_3d", gt.vertices[0], gt.faces, colors)
