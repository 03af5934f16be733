"""The paper's learned motion code (Sec. 3.1, "Neural deformation representation", Eq. 3-4).

* motion encoder g_m: a GRU reads part k's features over the T frames; its last hidden state is the motion feature
  m_k (B, K, D). What it reads per frame is ``reads``:
  ``planes`` (the paper): a tri-plane PointNet encodes every frame's points and each frame's planes are sampled at
  the rest-pose part centres c_k;
  ``poses``: the part's rigid pose in that frame, its weighted Kabsch motion from frame 0 refitted to the blend
  (`fourd.ops.parts.part_poses`: displacement and rotation matrix, 12 numbers), which the tracks in
  correspondence give directly. The paper's sampling reads the frame-t planes where the part *was* at rest, which
  after a large motion is empty space; the pose is what the transformation decoder has to give back.
  With ``center_input`` the GRU also reads c_k itself (the paper's GRU reads the plane features alone:
  ``center_input: false`` restores it).
* transformation decoder g_trans: an MLP on concat(m_k, t) gives part k's transform at time t. It predicts the
  translation as ``c_k + delta`` and the quaternion as ``(1, 0, 0, 0) + dq``, normalised, both with near-zero
  initial residuals (output layer weights of std ``init_scale``, zero bias), so an untrained code starts at the
  identity motion.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from fourd.nn.motion.base import MotionCode
from fourd.nn.shape import SDFDecoder
from fourd.nn.skinning import Rig
from fourd.nn.triplane import TriplanePointNetEncoder
from fourd.ops.parts import part_poses
from fourd.ops.triplane import sample_planes

__all__ = ["LearnedMotion"]


class LearnedMotion(MotionCode):
    """g_m and g_trans. Defaults are the paper's sizes.

    Args:
        encoder: `TriplanePointNetEncoder` keyword arguments of the per-frame encoder (`DeformationNet` passes the
            settings its skinning predictor's encoder has: the config states them once); unused with
            ``reads: poses``, which builds no per-frame encoder.
        latent_dim: D, the motion feature width per part (paper 64).
        reads: what the GRU reads per part and frame: "planes" (the paper) or "poses" (module docstring).
        pose_sweeps: ``reads: poses`` only: `fourd.ops.parts.refine_part_motion` passes of the poses.
        gru_layers: stacked GRU layers.
        center_input: the GRU also reads the centre coordinates c_k beside the plane features.
        decoder_layers, decoder_hidden: the transformation MLP (9 layers of 512), skip at the middle.
        decoder_activation: its activation.
        init_scale: std of its output layer's weights (near-identity start).
    """

    def __init__(self, *, encoder: dict, latent_dim: int = 64, reads: str = "planes", pose_sweeps: int = 0,
                 gru_layers: int = 1, center_input: bool = True, decoder_layers: int = 9, decoder_hidden: int = 512,
                 decoder_activation: str = "relu", init_scale: float = 1e-3):
        super().__init__()
        if latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
        if reads not in ("planes", "poses"):
            raise ValueError(f"model.net.motion.reads must be 'planes' or 'poses', got {reads!r}")
        if pose_sweeps < 0:
            raise ValueError(f"model.net.motion.pose_sweeps must be >= 0, got {pose_sweeps}")
        self.latent_dim = int(latent_dim)
        self.reads, self.pose_sweeps = reads, int(pose_sweeps)
        self.reads_weights = reads == "poses"
        self.center_input = bool(center_input)
        if reads == "planes":
            self.encoder = TriplanePointNetEncoder(**encoder)  # g_m's per-frame tri-plane PointNet
            features = self.encoder.out_dim
        else:
            self.encoder = None
            features = 12
        self.gru = nn.GRU(features + (3 if self.center_input else 0), self.latent_dim,
                          num_layers=gru_layers, batch_first=True)
        self.decoder = SDFDecoder(self.latent_dim + 1, hidden_dim=decoder_hidden, num_layers=decoder_layers,
                                  out_dim=7, activation=decoder_activation)  # g_trans
        nn.init.normal_(self.decoder.out.weight, std=init_scale)
        nn.init.zeros_(self.decoder.out.bias)
        self.register_buffer("identity_quaternion", torch.tensor([1.0, 0.0, 0.0, 0.0]), persistent=False)

    def frame_features(self, tracks: Tensor, rig: Rig) -> Tensor:
        """What the GRU reads of part k in frame t, before the centres: (B, T, K, C) (``planes``) or (B, T, K, 12)
        (``poses``)."""
        if self.reads == "poses":
            return part_poses(tracks, rig.weights, sweeps=self.pose_sweeps)
        b, t, n, _ = tracks.shape
        centers = rig.centers
        k = centers.shape[1]
        planes = self.encoder(tracks.reshape(b * t, n, 3))  # {plane: (B*T, C, R, R)}
        query = centers[:, None].expand(b, t, k, 3).reshape(b * t, k, 3)
        feats = sample_planes(planes, query, bounds=self.encoder.bounds, padding=self.encoder.padding)  # (B*T, K, C)
        return feats.reshape(b, t, k, -1)

    def _encode(self, tracks: Tensor, rig: Rig) -> Tensor:
        b, t = tracks.shape[:2]
        centers = rig.centers
        k = centers.shape[1]
        feats = self.frame_features(tracks, rig)
        if self.center_input:
            feats = torch.cat([feats, centers[:, None].expand(b, t, k, 3)], dim=-1)  # (B, T, K, C + 3)
        seq = feats.permute(0, 2, 1, 3).reshape(b * k, t, -1)  # (B*K, T, C')
        _, hidden = self.gru(seq)  # (layers, B*K, D)
        return hidden[-1].reshape(b, k, self.latent_dim)  # (B, K, D)

    def _transforms(self, motion: Tensor, times: Tensor, centers: Tensor) -> Tensor:
        b, k, d = motion.shape
        t = times.shape[1]
        x = torch.cat([motion[:, None].expand(b, t, k, d), times[:, :, None, None].expand(b, t, k, 1)],
                      dim=-1)  # (B, T, K, D + 1)
        raw = self.decoder(x)  # (B, T, K, 7)
        translation = centers[:, None] + raw[..., :3]
        quat = self.identity_quaternion.to(raw.dtype) + raw[..., 3:]
        quat = quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        return torch.cat([translation, quat], dim=-1)
