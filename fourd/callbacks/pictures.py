"""TensorBoard pictures of the systems during validation, as Lightning callbacks (the systems only train; what is
drawn, and how often, is configured beside each model in ``callbacks.<name>``: conf/model/*.yaml).

* `DeformationPictures`: a validation sequence skinned by the deformation net beside its ground truth, and the
  skinning weights (strongest part per vertex) as a picture and a TensorBoard mesh;
* `DiffusionSamples`: samples of the prior decoded by the frozen stage 1 (conditional: beside their condition).

Both draw on the first validation batch every ``every_n_epochs`` epochs (0: never), never in the sanity check, and
only when a TensorBoard logger is attached.
"""

from __future__ import annotations

import torch

from fourd.callbacks.drawing import FirstValidationBatch, log_image, log_mesh, val_dataset
from fourd.data.formats import MeshSequence
from fourd.io.preview import color_by_part, comparison_image

__all__ = ["DeformationPictures", "DiffusionSamples"]


class DeformationPictures(FirstValidationBatch):
    """``val/sequence`` (predicted beside ground truth, ``frames`` frames), ``val/skinning`` and ``val/skinning_3d``
    of the first validation item: the full ground-truth mesh rigged from itself and skinned with the motion encoded
    from the batch (`DeformationNet.rig` / ``animate``, as generation does)."""

    def __init__(self, every_n_epochs: int = 25, frames: int = 6):
        super().__init__(every_n_epochs)
        self.frames = int(frames)

    def draw(self, trainer, module, batch) -> None:
        dataset = val_dataset(trainer)
        if dataset is None:
            return
        out = module.forward_batch({k: v[:1] if torch.is_tensor(v) else v for k, v in batch.items()})
        gt = dataset.get_mesh(int(batch["index"][0]))
        mesh_v0 = torch.as_tensor(gt.vertices[0], device=module.device)[None]
        rig = module.net.rig(mesh_v0)
        pred = module.net.animate(mesh_v0, out["motion"], batch["times"][:1], rig)[0]
        pred = MeshSequence(pred.cpu().numpy(), gt.faces)
        log_image(trainer, "val/sequence", comparison_image([("predicted", pred), ("ground truth", gt)],
                                                            num_frames=self.frames, size=160, share_camera=True))
        colors = color_by_part(rig.weights[0].cpu().numpy())
        log_image(trainer, "val/skinning", comparison_image(
            [("skinning weights (strongest part)", gt.select_frames([0]))], num_frames=1, size=256, colors=[colors]))
        log_mesh(trainer, "val/skinning_3d", gt.vertices[0], gt.faces, colors)


class DiffusionSamples(FirstValidationBatch):
    """``val/samples``: ``num_samples`` samples of the prior (seed 0), decoded at ``resolution`` over ``frames``
    frames (conditional: each beside the batch's condition points it was sampled for)."""

    def __init__(self, every_n_epochs: int = 100, num_samples: int = 2, resolution: int = 64, frames: int = 6):
        super().__init__(every_n_epochs)
        self.num_samples, self.resolution, self.frames = int(num_samples), int(resolution), int(frames)

    def draw(self, trainer, module, batch) -> None:
        n = min(self.num_samples, len(batch["latent"]))
        cond = batch["condition_points"][:n] if module.condition_encoder is not None else None
        z = module.sample(n, condition_points=cond, seed=0)
        rows = []
        for i in range(n):
            try:
                seq = module.decode(z[i], self.frames, resolution=self.resolution)
            except ValueError:
                continue  # an early model may decode no surface
            rows.append((f"sample {i}", seq))
            if cond is not None:
                rows.append((f"condition {i}", cond[i].cpu().numpy()[None].repeat(self.frames, 0)))
        if rows:
            log_image(trainer, "val/samples", comparison_image(rows, num_frames=self.frames, size=128))
