"""`Stage1`: the frozen stage-1 representations as one object, the single inference path that generation,
retargeting, completion, encoding and the stage-2 system all take.

    encode:  vertices (B, T, N, 3) -> shape s (B, Ds) from frame 0, motion m (B, K, Dm) from the tracks
    decode:  s, m, times -> ONE frame-0 mesh extraction -> rig of its vertices -> transforms at times -> LBS

The chain rig -> encode -> animate lives on `fourd.nn.deformation.DeformationNet` (``rig``, ``encode``,
``animate``); this object adds the SDF, loading from checkpoints (safely: `fourd.checkpoints`; earlier layouts
through `fourd.upgrade`), unbatched conveniences and the provenance of the weights (each source checkpoint's path
and sha256), which a stage-2 checkpoint stores beside the embedded weights. `decode` is the one decode path of a
latent: sampling (`fourd.pipeline.generate`), the stage-2 system and its previews all take it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Dict, Optional, Tuple

import numpy as np
import torch
from torch import Tensor, nn

from fourd.checkpoints import CheckpointError, checkpoint_file, file_sha256, instantiate, read_checkpoint
from fourd.data.formats import MeshSequence
from fourd.nn.skinning import Rig

__all__ = ["Stage1", "Decoded", "STAGE1_SYSTEMS"]

#: the LightningModule class each stage-1 checkpoint must hold
STAGE1_SYSTEMS = {"sdf": "fourd.systems.sdf.SDFModule", "deformation": "fourd.systems.deformation.DeformationModule"}


@dataclass
class Decoded:
    """One decoded latent: the `MeshSequence` (T, N, 3), the extracted rest vertices V^0 (N, 3) and their rig
    (weights (N, K), centres (K, 3)), the part transforms (T, K, 7) that skinned them (tensors), and the seconds the
    extraction took."""

    sequence: MeshSequence
    rest_vertices: Tensor
    rig: Rig
    transforms: Tensor
    extract_seconds: float


class Stage1(nn.Module):
    """Frozen SDF and deformation networks (eval mode, no gradients).

    Args:
        sdf: the `SDFNet` (None: a deformation-only object, e.g. to retarget user meshes; ``decode`` then fails).
        deformation: the `DeformationNet`.
        sources: per network ``{"path", "sha256", "config", "input_key", "dataset"}`` of the checkpoint it came from.
    """

    def __init__(self, sdf: Optional[nn.Module], deformation: nn.Module, *, sources: Optional[Dict] = None):
        super().__init__()
        self.sdf = sdf
        self.deformation = deformation
        self.sources = dict(sources or {})
        self.eval().requires_grad_(False)

    # ------------------------------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoints(cls, sdf, deformation, *, device="cpu", prefer: str = "best") -> "Stage1":
        """From an SDF and a deformation checkpoint (``.ckpt`` files, or run folders: their one best checkpoint,
        or ``last.ckpt`` with ``prefer="last"``), loaded safely and strictly. ``sdf=None``: deformation only."""
        nets, sources = {}, {}
        for key, path in (("sdf", sdf), ("deformation", deformation)):
            if path is None:
                if key == "deformation":
                    raise ValueError("Stage1.from_checkpoints: a deformation checkpoint is required")
                nets[key] = None
                continue
            file = checkpoint_file(path, prefer=prefer)
            ckpt = read_checkpoint(file, expected_target=STAGE1_SYSTEMS[key])
            model = ckpt["fourd_config"]["model"]
            net = instantiate(model["net"], f"{file} (model.net)")
            state = {k[len("net."):]: v for k, v in ckpt["state_dict"].items() if k.startswith("net.")}
            try:
                net.load_state_dict(state, strict=True)
            except RuntimeError as exc:
                raise CheckpointError(f"{file}: weights do not match the network its config builds: "
                                      f"{str(exc).splitlines()[0]}") from None
            nets[key] = net
            sources[key] = {"path": str(file), "sha256": file_sha256(file), "config": model["net"],
                            "input_key": model.get("input_key", "vertices"),
                            "dataset": ckpt["fourd_config"].get("dataset")}
        return cls(nets["sdf"], nets["deformation"], sources=sources).to(device)

    @classmethod
    def from_stored(cls, stored: Dict, source: str) -> "Stage1":
        """The networks described by a stage-2 checkpoint's ``stage1`` section (:meth:`stored`), built safely
        from their configs; their weights come with the stage-2 state dict."""
        nets = {}
        for key in ("sdf", "deformation"):
            entry = stored.get(key)
            if not isinstance(entry, dict) or not isinstance(entry.get("config"), dict):
                raise CheckpointError(f"{source}: its stage1.{key} section has no network config")
            nets[key] = instantiate(entry["config"], f"{source} (stage1.{key})")
        return cls(nets["sdf"], nets["deformation"], sources=stored)

    def stored(self) -> Dict:
        """What a stage-2 checkpoint keeps of this object besides the weights: configs and provenance."""
        return {k: dict(v) for k, v in self.sources.items()}

    def train(self, mode: bool = True) -> "Stage1":
        return super().train(False)  # frozen: always in eval mode, also inside a training stage-2 system

    # ------------------------------------------------------------------------------------------ facts
    @property
    def layout(self) -> Dict[str, int]:
        """The latent layout z = [s (shape_dim) | m (num_parts x motion_dim)]."""
        if self.sdf is None:
            raise ValueError("this Stage1 has no SDF network: no shape latent")
        return {"shape_dim": int(self.sdf.latent_dim), "num_parts": int(self.deformation.num_parts),
                "motion_dim": int(self.deformation.latent_dim)}

    @property
    def device(self) -> torch.device:
        return next(self.deformation.parameters()).device

    def fingerprint(self) -> Dict[str, Optional[str]]:
        """The sha256 of each source checkpoint (None for networks not loaded from a file)."""
        return {k: (self.sources.get(k) or {}).get("sha256") for k in ("sdf", "deformation")}

    # ------------------------------------------------------------------------------------------ inference
    @torch.inference_mode()
    def encode(self, vertices: Tensor, *, motion_points: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
        """vertices (B, T, N, 3) -> shape (B, Ds) from frame 0, motion (B, K, Dm). ``motion_points`` (B, T, I, 3):
        encode the motion from these tracks instead (completion inputs), with the rig of ``vertices[:, 0]``."""
        if vertices.ndim != 4 or vertices.shape[-1] != 3:
            raise ValueError(f"vertices must have shape (B, T, N, 3), got {tuple(vertices.shape)}")
        if self.sdf is None:
            raise ValueError("this Stage1 has no SDF network: cannot encode shapes")
        shape = self.sdf.encode(vertices[:, 0])
        return shape, self.encode_motion(vertices, motion_points=motion_points)

    @torch.inference_mode()
    def encode_motion(self, vertices: Tensor, *, motion_points: Optional[Tensor] = None) -> Tensor:
        """The motion part of :meth:`encode`: (B, T, N, 3) -> (B, K, Dm)."""
        rig = self.deformation.rig(vertices[:, 0])
        if motion_points is None:
            return self.deformation.encode(vertices, rig)
        return self.deformation.encode(motion_points, rig, same_points=False)

    @torch.inference_mode()
    def rig(self, v0: Tensor) -> Rig:
        """v0 (N, 3) -> `Rig` of weights (N, K) and centres (K, 3)."""
        rig = self.deformation.rig(self._points(v0, "v0")[None])
        return Rig(rig.weights[0], rig.centers[0])

    @torch.inference_mode()
    def pose(self, motion: Tensor, times: Tensor, rig: Rig) -> Tensor:
        """The part transforms (T, K, 7) ``[t, q]`` of motion (K, Dm) at times (T,) for a rig of (N, K), (K, 3)
        (what :meth:`animate` skins with; the rigged GLB export's joint animation)."""
        times = torch.as_tensor(times, dtype=torch.float32, device=rig.centers.device)
        return self.deformation.decode_transforms(motion[None], times[None], centers=rig.centers[None])[0]

    @torch.inference_mode()
    def animate(self, v0: Tensor, motion: Tensor, times: Tensor, *, rig: Optional[Rig] = None) -> Tensor:
        """Skin v0 (N, 3) with motion (K, Dm) at times (T,) -> (T, N, 3); the rig comes from ``v0`` itself
        (``rig``: that rig, already computed by :meth:`rig`)."""
        v0 = self._points(v0, "v0")
        times = torch.as_tensor(times, dtype=torch.float32, device=v0.device)
        if times.ndim != 1 or len(times) < 1:
            raise ValueError(f"times must have shape (T,) with T >= 1, got {tuple(times.shape)}")
        batched = None if rig is None else Rig(rig.weights[None], rig.centers[None])
        return self.deformation.animate(v0[None], motion[None], times[None], batched)[0]

    @torch.inference_mode()
    def extract(self, shape: Tensor, *, resolution: int = 128, method: str = "hierarchical",
                batch_points: int = 65536, precision: str = "fp32") -> Tuple[Tensor, np.ndarray, float]:
        """The frame-0 mesh of shape vector (Ds,): (vertices (N, 3) tensor on the networks' device, faces (F, 3)
        int64 numpy, seconds taken). No surface inside the cube raises ValueError."""
        if self.sdf is None:
            raise ValueError("this Stage1 has no SDF network: cannot decode shapes")
        t0 = time.perf_counter()
        v, f = self.sdf.extract_mesh(shape, resolution=resolution, method=method, batch_points=batch_points,
                                     precision=precision)
        seconds = time.perf_counter() - t0
        if len(f) == 0:
            raise ValueError("the decoded SDF has no zero level set inside the cube: no surface to extract")
        return torch.as_tensor(v, device=shape.device), np.asarray(f, dtype=np.int64), seconds

    @torch.inference_mode()
    def decode(self, shape: Tensor, motion: Tensor, times: Tensor, *, resolution: int = 128,
               method: str = "hierarchical", batch_points: int = 65536, precision: str = "fp32") -> MeshSequence:
        """shape (Ds,), motion (K, Dm), times (T,) in [0, 1] -> `MeshSequence` (T, N, 3): one frame-0 extraction,
        the rig of its vertices, the transforms at ``times``, skinning. An empty level set is a ValueError."""
        return self.decode_rigged(shape, motion, times, resolution=resolution, method=method,
                                  batch_points=batch_points, precision=precision).sequence

    @torch.inference_mode()
    def decode_rigged(self, shape: Tensor, motion: Tensor, times: Tensor, *, resolution: int = 128,
                      method: str = "hierarchical", batch_points: int = 65536, precision: str = "fp32") -> Decoded:
        """:meth:`decode`, with the rig and transforms it skinned with and the extraction's time (`Decoded`)."""
        times = torch.as_tensor(times, dtype=torch.float32, device=shape.device)
        if times.ndim != 1 or len(times) < 1:
            raise ValueError(f"times must have shape (T,) with T >= 1, got {tuple(times.shape)}")
        v0, faces, seconds = self.extract(shape, resolution=resolution, method=method, batch_points=batch_points,
                                          precision=precision)
        rig = self.rig(v0)
        transforms = self.pose(motion, times, rig)  # (T, K, 7)
        verts = self.deformation.deform(v0[None], rig.weights[None], rig.centers[None], transforms[None])[0]
        return Decoded(MeshSequence(verts.cpu().numpy(), faces), v0, rig, transforms, seconds)

    def _points(self, v: Tensor, name: str) -> Tensor:
        v = torch.as_tensor(v, dtype=torch.float32, device=self.device)
        if v.ndim != 2 or v.shape[-1] != 3:
            raise ValueError(f"{name} must have shape (N, 3), got {tuple(v.shape)}")
        return v
