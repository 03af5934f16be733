"""Mesh metrics of the SDF representation during validation, as a Lightning callback (configured beside the model
in ``callbacks.sdf_meshes``, conf/model/sdf.yaml).

`SDFMeshes` extracts the frame-0 meshes of the first validation items from their shape vectors every
``every_n_epochs`` epochs and logs ``val/iou`` (against the items' occupancy labels) and ``val/chamfer_l1``
(against the ground-truth mesh's surface; a field with no surface counts IoU 0 and the cube's size as its
Chamfer-L1), with a picture and a TensorBoard mesh of the first.
"""

from __future__ import annotations

import lightning as L
import numpy as np
import torch

from fourd.callbacks.drawing import drawing_epoch, log_image, log_mesh, tensorboard, val_dataset
from fourd.data.formats import MeshSequence
from fourd.eval.reconstruction import chamfer_l1, iou_from_mesh
from fourd.io.preview import comparison_image
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface

__all__ = ["SDFMeshes"]


class SDFMeshes(L.Callback):
    """Args:
        every_n_epochs: mesh the validation items every so many epochs (0: never).
        resolution: marching-cubes grid samples per axis.
        num_items: items of the first validation batch meshed per pass.
        chamfer_points: surface points per mesh for Chamfer-L1.
    """

    def __init__(self, every_n_epochs: int = 25, resolution: int = 128, num_items: int = 2,
                 chamfer_points: int = 10000):
        if every_n_epochs < 0:
            raise ValueError(f"every_n_epochs must be >= 0, got {every_n_epochs}")
        self.every_n_epochs, self.resolution = int(every_n_epochs), int(resolution)
        self.num_items, self.chamfer_points = int(num_items), int(chamfer_points)

    def on_validation_batch_end(self, trainer, pl_module, outputs, batch, batch_idx, dataloader_idx=0):
        if batch_idx == 0 and drawing_epoch(trainer, self.every_n_epochs):
            with torch.no_grad():
                self.measure(trainer, pl_module, batch)

    def _surface(self, v, f, rng):
        fi, bary = sample_surface(v, f, self.chamfer_points, rng)
        return interpolate_surface(np.asarray(v, np.float64), f, fi, bary)

    def measure(self, trainer, module, batch) -> None:
        net = module.net
        latents = net.encode(batch[module.input_key][:, 0])
        dataset = val_dataset(trainer)
        ious, chamfers, images = [], [], []
        rng = np.random.default_rng(0)
        for i in range(min(self.num_items, latents.shape[0])):
            v, f = net.extract_mesh(latents[i], resolution=self.resolution)
            occ_p = batch["occupancy_points"][i, 0].cpu().numpy()
            occ = batch["occupancy"][i, 0].cpu().numpy() > 0.5
            gt = dataset.get_mesh(int(batch["index"][i])) if dataset is not None else None
            gt_points = (self._surface(gt.vertices[0], gt.faces, rng) if gt is not None
                         else batch["condition_points"][i].cpu().numpy())
            if len(f) == 0:
                ious.append(0.0)
                chamfers.append(1.0)  # no surface: the cube's size as the error
                continue
            ious.append(iou_from_mesh(v, f, occ_p, occ))
            chamfers.append(chamfer_l1(self._surface(v, f, rng), gt_points))
            if gt is not None:
                images.append((v, f, gt))
        module.log("val/iou", float(np.mean(ious)), batch_size=1, sync_dist=True)
        module.log("val/chamfer_l1", float(np.mean(chamfers)), batch_size=1, sync_dist=True)
        if images and tensorboard(trainer) is not None:
            v, f, gt = images[0]
            rows = [("predicted frame 0", MeshSequence(v[None], f)), ("ground truth", gt.select_frames([0]))]
            log_image(trainer, "val/mesh", comparison_image(rows, num_frames=1, size=192, share_camera=True))
            log_mesh(trainer, "val/mesh_3d", v, f)
