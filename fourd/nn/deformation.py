"""Neural deformation representation (paper Sec. 3.1, "Neural deformation representation").

Three modules:

* skinning predictor ``g_skin``: tri-plane PointNet on V^0, planes sampled at the vertices, a dense
  per-point classifier, softmax over K parts -> weights W (B, N, K); part centres C (Eq. 2).
* motion encoder ``g_m``: a tri-plane PointNet per frame, a GRU over the T frames; its last hidden state is the
  motion feature m (B, K, D). ``motion_pooling`` says what the GRU reads per part and frame:
  ``centers`` (the paper): the frame-t planes sampled at the rest-pose centres c_k;
  ``parts``: the frame-t planes sampled at every tracked point's frame-t position, averaged over the part with
  the skinning weights, plus the part's weighted centroid and normalised cross-covariance in that frame
  (`fourd.ops.parts`). The paper's sampling reads the frame-t planes where the part *was* at rest, which after
  a large motion is empty space unless the encoder's U-Net spreads features far; ``parts`` follows each part
  through the point correspondences the training data have.
* transformation decoder ``g_trans``: MLP on concat(m_k, gamma(t)) -> 7-vector per part and time, with
  gamma(t) = t (the paper) or t with ``time_frequencies`` F pairs sin/cos((i + 1) pi t).

``motion_code: rigid_keyframes`` replaces the learned g_m and g_trans by their closed forms: m_k is part k's best
rigid motion (weighted Kabsch, `fourd.ops.parts.part_rigid_motion`) at ``keyframes`` evenly spaced times,
written as the centroid's displacement and the rotation vector (6 numbers per keyframe), and the transform at t
interpolates the keyframes linearly (`keyframe_weights`). Only the skinning predictor learns; the code then
carries every part's motion as exactly as the rig allows, on any body and any motion, where the learned code
carries what its training motions taught it. With ``code_sweeps`` > 0 the parts' own fits are refitted to their
blend (`fourd.ops.parts.refine_part_motion`): where soft weights overlap, each part's own Kabsch fit is not the
motion whose linear blend best reproduces the tracks.

Vertices then move by skinning (Eq. 3): ``V^t_n = sum_k W_{n,k} (R(q_k^t)(V^0_n - c_k) + t_k^t)``.
The decoder predicts the translation as ``c_k + delta`` and the quaternion as ``(1, 0, 0, 0) + dq``, both
with near-zero initial residuals, so an untrained network starts at the identity motion.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor, nn

from fourd.nn.shape import SDFDecoder
from fourd.nn.triplane import TriplanePointNetEncoder, make_activation
from fourd.ops.lbs import skin
from fourd.ops.parts import part_motion_statistics, part_rigid_motion, refine_part_motion, weighted_part_mean
from fourd.ops.rotations import axis_angle_to_quaternion, matrix_to_quaternion, quaternion_to_axis_angle
from fourd.ops.triplane import sample_planes

__all__ = ["DeformationNet", "Rig", "part_centers", "correspondence_loss", "correspondence_distances", "kmeans_centers",
           "keyframe_weights"]


class Rig(NamedTuple):
    """The skinning rig of rest vertices: weights (B, N, K) (softmax over K) and part centres (B, K, 3)."""

    weights: Tensor
    centers: Tensor


def kmeans_centers(points: Tensor, k: int, *, iters: int = 10) -> Tensor:
    """Deterministic k-means of each point set: farthest-point initialisation, then ``iters`` Lloyd steps.

    The first centre is the point farthest from the set's mean, each next one the point farthest from the centres
    so far; a cluster that loses all its points keeps its centre.

    Args:
        points: (B, N, 3) float, N >= k.
        k: number of centres.
        iters: Lloyd iterations (0: the farthest-point centres).
    Returns:
        (B, k, 3) float centres (no gradient).
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must have shape (B, N, 3), got {tuple(points.shape)}")
    if points.shape[1] < k:
        raise ValueError(f"points must hold at least k = {k} points per set, got N = {points.shape[1]}")
    with torch.no_grad():
        x = points.detach()
        b = x.shape[0]
        batch = torch.arange(b, device=x.device)
        d = (x - x.mean(1, keepdim=True)).pow(2).sum(-1)  # (B, N)
        chosen = []
        for _ in range(k):
            i = d.argmax(1)  # (B,)
            chosen.append(x[batch, i])  # (B, 3)
            # the first distance is to the mean; from then on, to the nearest chosen centre
            d = (x - chosen[-1][:, None]).pow(2).sum(-1) if len(chosen) == 1 else torch.minimum(
                d, (x - chosen[-1][:, None]).pow(2).sum(-1))
        centers = torch.stack(chosen, 1)  # (B, k, 3)
        for _ in range(iters):
            onehot = torch.nn.functional.one_hot(torch.cdist(x, centers).argmin(-1), k).to(x.dtype)  # (B, N, k)
            count = onehot.sum(1)  # (B, k)
            mean = onehot.transpose(1, 2) @ x / count.clamp_min(1)[..., None]
            centers = torch.where(count[..., None] > 0, mean, centers)
    return centers


def kmeans_logits(v0: Tensor, k: int, *, iters: int = 10) -> Tensor:
    """Skinning prior of each vertex towards the k-means centres of its own shape: v0 (B, N, 3) -> (B, N, k).

    ``-|v - c_j|^2 / (2 s^2)``, with s^2 the shape's mean squared distance of a vertex to its nearest centre, so the
    prior is the same for a shape at any scale: each vertex leans to its nearest cluster, softly at the borders.
    """
    centers = kmeans_centers(v0, k, iters=iters)
    d2 = torch.cdist(v0.detach(), centers).pow(2)  # (B, N, k)
    scale = d2.min(-1).values.mean(-1).clamp_min(1e-12)  # (B,)
    return -d2 / (2 * scale[:, None, None])


def _mlp(in_dim: int, hidden, out_dim: int, activation: str) -> nn.Sequential:
    """Linear layers of widths ``hidden`` with ``activation`` after each, then a linear layer to ``out_dim``."""
    layers: list[nn.Module] = []
    c = in_dim
    for w in hidden:
        layers += [nn.Linear(c, int(w)), make_activation(activation)]
        c = int(w)
    layers.append(nn.Linear(c, out_dim))
    return nn.Sequential(*layers)


def resample_frames(seq: Tensor, frames: int) -> Tensor:
    """Linear interpolation of evenly spaced frames onto ``frames`` evenly spaced frames over the same span.

    Args:
        seq: (B, T, C) float, frame 0 first and frame T-1 last.
        frames: F.
    Returns:
        (B, F, C) float; ``seq`` itself when T == F; frame 0 repeated when T == 1.
    """
    if seq.ndim != 3:
        raise ValueError(f"seq must have shape (B, T, C), got {tuple(seq.shape)}")
    t = seq.shape[1]
    if t == frames:
        return seq
    pos = torch.linspace(0, t - 1, frames, device=seq.device, dtype=seq.dtype)  # (F,)
    lo = pos.floor().long().clamp(max=t - 1)
    hi = (lo + 1).clamp(max=t - 1)
    frac = (pos - lo.to(seq.dtype))[None, :, None]
    return seq[:, lo] * (1 - frac) + seq[:, hi] * frac


def keyframe_weights(times: Tensor, keyframes: int) -> Tensor:
    """Linear-interpolation weights of ``keyframes`` evenly spaced keyframes on [0, 1] at the given times.

    Keyframe j sits at j / (F - 1); a time between keyframes j and j + 1 weighs them by its distance to each, a time
    outside [0, 1] takes the nearest end keyframe, and F = 1 gives every time that keyframe.

    Args:
        times: (...,) float.
        keyframes: F >= 1.
    Returns:
        (..., F) float; each row sums to 1 and holds at most two non-zeros.
    """
    if keyframes < 1:
        raise ValueError(f"keyframes must be >= 1, got {keyframes}")
    if keyframes == 1:
        return torch.ones(*times.shape, 1, device=times.device, dtype=times.dtype)
    pos = times.clamp(0, 1)[..., None] * (keyframes - 1)  # (..., 1)
    knots = torch.arange(keyframes, device=times.device, dtype=times.dtype)
    return (1 - (pos - knots).abs()).clamp_min(0)


def part_centers(vertices: Tensor, weights: Tensor, *, eps: float = 1e-8) -> Tensor:
    """Skinning-weighted part centres, the paper's Eq. 2: ``C_k = sum_n W_{n,k} V_n / sum_n W_{n,k}``.

    Args:
        vertices: (B, N, 3) float V^0.
        weights: (B, N, K) float.
        eps: lower bound on each part's total weight (an empty part gets centre ~0).
    Returns:
        (B, K, 3) float.
    """
    if vertices.ndim != 3 or vertices.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (B, N, 3), got {tuple(vertices.shape)}")
    if weights.ndim != 3 or weights.shape[:2] != vertices.shape[:2]:
        raise ValueError(
            f"weights must have shape (B, N, K) with (B, N) = {tuple(vertices.shape[:2])}, got {tuple(weights.shape)}"
        )
    return weighted_part_mean(vertices[:, None], weights, eps=eps)[:, 0]


def correspondence_distances(pred: Tensor, target: Tensor, *, order: float = 2) -> Tensor:
    """``||pred - target||_order`` per batch item, frame and vertex: (B, T, N, 3) twice -> (B, T, N)."""
    if pred.ndim != 4 or pred.shape[-1] != 3:
        raise ValueError(f"pred must have shape (B, T, N, 3), got {tuple(pred.shape)}")
    if target.shape != pred.shape:
        raise ValueError(f"target must have the shape of pred {tuple(pred.shape)}, got {tuple(target.shape)}")
    return torch.linalg.vector_norm(pred - target, ord=order, dim=-1)


def correspondence_loss(pred: Tensor, target: Tensor, *, order: float = 2) -> Tensor:
    """Paper Eq. 4: mean over batch, frames and vertices of ``||pred - target||_order``.

    Args:
        pred: (B, T, N, 3) float.
        target: (B, T, N, 3) float.
        order: norm order l (1 or 2; the l2 norm is not squared).
    Returns:
        scalar.
    """
    return correspondence_distances(pred, target, order=order).mean()


class DeformationNet(nn.Module):
    """Skinning predictor + motion encoder + transformation decoder. Defaults are the paper's sizes.

    Args:
        num_parts: K (paper 40).
        latent_dim: D, motion feature width per part (paper 64); the stage-2 motion latent is K * D.
        motion_code: "learned" (the paper: the motion encoder g_m and the transformation decoder g_trans) or
            "rigid_keyframes": their closed forms (module docstring), D = 6 * ``keyframes``; the motion encoder and
            decoder settings are then unused and no such modules are built.
        keyframes: ``rigid_keyframes`` only: F, the keyframe count. The tracks given to `encode` are taken as evenly
            spaced over [0, 1] and resampled linearly to F frames (the data's frame count makes every frame a
            keyframe).
        code_sweeps: ``rigid_keyframes`` only: passes of `fourd.ops.parts.refine_part_motion` over the parts, which
            turn each part's own Kabsch fit into the motions whose linear blend best fits the tracks (0: each part's
            own fit).
        plane_channels, plane_resolution: tri-plane width C (128) and resolution R (64), both encoders.
        encoder_hidden, encoder_blocks, encoder_unet, unet_depth, unet_base_channels, encoder_reduce:
            ``TriplanePointNetEncoder`` settings, shared by the skinning and motion encoders.
        classifier_hidden: widths of the dense per-point skinning classifier's hidden layers.
        classifier_activation: its activation.
        gru_layers: stacked GRU layers in the motion encoder.
        motion_encoder: what turns a part's per-frame features into m_k: "gru" (the paper: the GRU's last hidden
            state) or "mlp": the features of ``motion_frames`` evenly spaced frames (linearly resampled from the T
            given frames, which are evenly spaced in the sequence), flattened and read by an MLP with hidden widths
            ``motion_hidden``; every frame then reaches m_k through one short path instead of T recurrent steps.
        motion_frames, motion_hidden: the "mlp" encoder's frame count and hidden widths.
        motion_center_input: also feed the centre coordinates c_k to the GRU (besides the plane features).
        motion_pooling: "centers" (the paper) or "parts" (see the module docstring).
        part_features: with ``motion_pooling: parts``, what the encoder reads of each part per frame: "moments" (its
            centroid and normalised cross-covariance, `part_motion_statistics`) or "rigid" (its best rigid motion
            from frame 0: centroid displacement and Kabsch rotation, `part_rigid_motion`; no position or shape).
        motion_planes: with ``motion_pooling: parts``, False drops the per-frame tri-plane encoder: the GRU then
            reads only the part statistics (and centres), a far cheaper encoder.
        time_frequencies: F; the decoder reads t and sin/cos((i + 1) pi t) for i < F (0: t alone, the paper).
        decoder_layers, decoder_hidden: transformation MLP (9 layers of 512), skip at the middle.
        decoder_activation: its activation.
        decoder_init: its initialisation, "default" (PyTorch's) or "kaiming" (`fourd.nn.init`); the output layer
            keeps ``init_scale`` either way.
        init_scale: std of the decoder's output layer weights (near-identity start).
        skinning: "lbs" (the paper) or "dqs".
        skinning_temperature: the skinning softmax reads logits / temperature (1: the paper's plain softmax; below 1
            sharper parts).
        skinning_prior: "none" (the paper) or "kmeans": the classifier's logits are added to `kmeans_logits` of the
            rest vertices, so every one of the K parts starts as a spatial cluster of the shape and the network
            learns where the parts' borders move. The clusters are those of whichever point set is given, so the
            rig of a vertex subsample and the rig of its full mesh can number their parts differently: a motion code
            encoded on one then moves the wrong parts of the other (measured on the quickstart with the closed-form
            code: centres of one part index up to 0.65 apart, correspondence error 0.024 encoding a 512-vertex
            subsample against 0.0056 encoding the full mesh). Use it only where a rig is encoded and animated on the
            same points.
        kmeans_iters: Lloyd iterations of that prior.
        bounds, padding: coordinate normalisation of the planes.
    """

    def __init__(
        self,
        num_parts: int = 40,
        latent_dim: int = 64,
        motion_code: str = "learned",
        keyframes: int = 16,
        code_sweeps: int = 0,
        plane_channels: int = 128,
        plane_resolution: int = 64,
        encoder_hidden: int = 128,
        encoder_blocks: int = 5,
        encoder_unet: bool = True,
        unet_depth: int = 4,
        unet_base_channels: int = 32,
        encoder_reduce: str = "max",
        classifier_hidden: list[int] | tuple[int, ...] = (256, 128),
        classifier_activation: str = "relu",
        gru_layers: int = 1,
        motion_encoder: str = "gru",
        motion_frames: int = 16,
        motion_hidden: list[int] | tuple[int, ...] = (256, 256),
        motion_center_input: bool = True,
        motion_pooling: str = "centers",
        motion_planes: bool = True,
        part_features: str = "moments",
        time_frequencies: int = 0,
        decoder_layers: int = 9,
        decoder_hidden: int = 512,
        decoder_activation: str = "relu",
        decoder_init: str = "default",
        init_scale: float = 1e-3,
        skinning: str = "lbs",
        skinning_temperature: float = 1.0,
        skinning_prior: str = "none",
        kmeans_iters: int = 10,
        bounds: tuple[float, float] | list[float] = (-0.5, 0.5),
        padding: float = 0.1,
    ):
        super().__init__()
        if motion_code not in ("learned", "rigid_keyframes"):
            raise ValueError(f"motion_code must be 'learned' or 'rigid_keyframes', got {motion_code!r}")
        if keyframes < 1:
            raise ValueError(f"keyframes must be >= 1, got {keyframes}")
        if motion_code == "rigid_keyframes" and latent_dim != 6 * keyframes:
            raise ValueError(f"motion_code 'rigid_keyframes' needs latent_dim = 6 * keyframes = {6 * keyframes} "
                             f"(displacement and rotation vector per keyframe), got latent_dim = {latent_dim}")
        self.motion_code = motion_code
        self.keyframes = int(keyframes)
        if code_sweeps < 0 or (code_sweeps and motion_code != "rigid_keyframes"):
            raise ValueError(f"code_sweeps must be >= 0, and 0 unless motion_code is 'rigid_keyframes'; got "
                             f"code_sweeps = {code_sweeps} with motion_code = {motion_code!r}")
        self.code_sweeps = int(code_sweeps)
        if skinning not in ("lbs", "dqs"):
            raise ValueError(f"skinning must be 'lbs' or 'dqs', got {skinning!r}")
        if not skinning_temperature > 0:
            raise ValueError(f"skinning_temperature must be > 0, got {skinning_temperature}")
        if skinning_prior not in ("none", "kmeans"):
            raise ValueError(f"skinning_prior must be 'none' or 'kmeans', got {skinning_prior!r}")
        if kmeans_iters < 0:
            raise ValueError(f"kmeans_iters must be >= 0, got {kmeans_iters}")
        self.skinning_temperature = float(skinning_temperature)
        self.skinning_prior = skinning_prior
        self.kmeans_iters = int(kmeans_iters)
        if motion_pooling not in ("centers", "parts"):
            raise ValueError(f"motion_pooling must be 'centers' or 'parts', got {motion_pooling!r}")
        if part_features not in ("moments", "rigid"):
            raise ValueError(f"part_features must be 'moments' or 'rigid', got {part_features!r}")
        self.part_features = part_features
        if time_frequencies < 0:
            raise ValueError(f"time_frequencies must be >= 0, got {time_frequencies}")
        if not motion_planes and motion_pooling != "parts":
            raise ValueError("motion_planes=False needs motion_pooling='parts' (the centres pooling reads the planes)")
        if motion_encoder not in ("gru", "mlp"):
            raise ValueError(f"motion_encoder must be 'gru' or 'mlp', got {motion_encoder!r}")
        if motion_frames < 1:
            raise ValueError(f"motion_frames must be >= 1, got {motion_frames}")
        self.motion_pooling = motion_pooling
        self.motion_encoder_kind = motion_encoder
        self.motion_frames = int(motion_frames)
        self.motion_planes = bool(motion_planes)
        self.time_frequencies = int(time_frequencies)
        self.num_parts = num_parts
        self.latent_dim = latent_dim
        self.skinning = skinning
        self.motion_center_input = motion_center_input
        self.bounds = (float(bounds[0]), float(bounds[1]))
        self.padding = float(padding)
        enc_kwargs = dict(
            in_dim=3,
            hidden_dim=encoder_hidden,
            out_dim=plane_channels,
            plane_resolution=plane_resolution,
            num_blocks=encoder_blocks,
            unet=encoder_unet,
            unet_depth=unet_depth,
            unet_base_channels=unet_base_channels,
            reduce=encoder_reduce,
            bounds=self.bounds,
            padding=self.padding,
        )
        # skinning predictor g_skin
        self.skin_encoder = TriplanePointNetEncoder(**enc_kwargs)
        self.classifier = _mlp(3 + plane_channels, classifier_hidden, num_parts, classifier_activation)
        if motion_code == "rigid_keyframes":  # g_m and g_trans in closed form: nothing more to build
            self.motion_encoder = None
            return
        # motion encoder g_m
        self.motion_encoder = TriplanePointNetEncoder(**enc_kwargs) if motion_planes else None
        gru_in = ((plane_channels if motion_planes else 0) + (3 if motion_center_input else 0)
                  + (12 if motion_pooling == "parts" else 0))
        if motion_encoder == "gru":
            self.gru = nn.GRU(gru_in, latent_dim, num_layers=gru_layers, batch_first=True)
        else:
            self.motion_mlp = _mlp(gru_in * self.motion_frames, motion_hidden, latent_dim, classifier_activation)
        # transformation decoder g_trans
        self.transform_decoder = SDFDecoder(
            latent_dim + 1 + 2 * self.time_frequencies,
            hidden_dim=decoder_hidden,
            num_layers=decoder_layers,
            out_dim=7,
            activation=decoder_activation,
            init=decoder_init,
        )
        nn.init.normal_(self.transform_decoder.out.weight, std=init_scale)
        nn.init.zeros_(self.transform_decoder.out.bias)
        self.register_buffer("identity_quaternion", torch.tensor([1.0, 0.0, 0.0, 0.0]), persistent=False)

    # ----------------------------------------------------------------------------------- skinning
    def skinning_weights(self, v0: Tensor) -> Tensor:
        """v0: (B, N, 3) float rest vertices -> weights (B, N, K), softmax over K (of logits / temperature, plus the
        k-means prior with ``skinning_prior: kmeans``)."""
        if v0.ndim != 3 or v0.shape[-1] != 3:
            raise ValueError(f"v0 must have shape (B, N, 3), got {tuple(v0.shape)}")
        planes = self.skin_encoder(v0)
        feats = sample_planes(planes, v0, bounds=self.bounds, padding=self.padding)  # (B, N, C)
        logits = self.classifier(torch.cat([v0, feats], dim=-1))  # (B, N, K)
        if self.skinning_prior == "kmeans":
            logits = logits + kmeans_logits(v0, self.num_parts, iters=self.kmeans_iters)
        return (logits / self.skinning_temperature).softmax(dim=-1)

    def part_centers(self, v0: Tensor, weights: Tensor) -> Tensor:
        """v0 (B, N, 3), weights (B, N, K) -> centres (B, K, 3) (Eq. 2)."""
        return part_centers(v0, weights)

    # ----------------------------------------------------------------------------------- motion
    def encode_motion(self, points: Tensor, centers: Tensor, *, weights: Tensor | None = None) -> Tensor:
        """Motion feature of a point sequence.

        Args:
            points: (B, T, N, 3) float point tracks (vertices, or completion inputs), frame 0 first.
            centers: (B, K, 3) float part centres.
            weights: (B, N, K) float skinning weights of ``points[:, 0]`` (``motion_pooling: parts`` only; None:
                predicted here from ``points[:, 0]``).
        Returns:
            (B, K, D) float m.
        """
        if points.ndim != 4 or points.shape[-1] != 3:
            raise ValueError(f"points must have shape (B, T, N, 3), got {tuple(points.shape)}")
        b, t, n, _ = points.shape
        if centers.ndim != 3 or centers.shape != (b, self.num_parts, 3):
            raise ValueError(f"centers must have shape ({b}, {self.num_parts}, 3), got {tuple(centers.shape)}")
        k = self.num_parts
        if self.motion_code == "rigid_keyframes":
            return self._rigid_keyframes(points, self._tracked_weights(points, weights))
        planes = self.motion_encoder(points.reshape(b * t, n, 3)) if self.motion_planes else None  # (B*T, C, R, R)
        if self.motion_pooling == "centers":
            query = centers[:, None].expand(b, t, k, 3).reshape(b * t, k, 3)
            feats = sample_planes(planes, query, bounds=self.bounds, padding=self.padding)  # (B*T, K, C)
            feats = feats.reshape(b, t, k, -1)
        else:
            weights = self._tracked_weights(points, weights)
            stats = part_rigid_motion if self.part_features == "rigid" else part_motion_statistics
            feats = stats(points, weights)  # (B, T, K, 12)
            if planes is not None:
                point_feats = sample_planes(planes, points.reshape(b * t, n, 3), bounds=self.bounds,
                                            padding=self.padding).reshape(b, t, n, -1)  # (B, T, N, C)
                feats = torch.cat([weighted_part_mean(point_feats, weights), feats], dim=-1)  # (B, T, K, C + 12)
        if self.motion_center_input:
            feats = torch.cat([feats, centers[:, None].expand(b, t, k, 3)], dim=-1)
        seq = feats.permute(0, 2, 1, 3).reshape(b * k, t, -1)  # (B*K, T, C')
        if self.motion_encoder_kind == "mlp":
            seq = resample_frames(seq, self.motion_frames)  # (B*K, F, C')
            return self.motion_mlp(seq.flatten(1)).reshape(b, k, self.latent_dim)
        _, hidden = self.gru(seq)  # (layers, B*K, D)
        return hidden[-1].reshape(b, k, self.latent_dim)  # (B, K, D)

    def _tracked_weights(self, points: Tensor, weights: Tensor | None) -> Tensor:
        """The skinning weights (B, N, K) that pool the tracks (B, T, N, 3) into parts: ``weights`` checked, or
        predicted from ``points[:, 0]`` when None."""
        b, _, n, _ = points.shape
        if weights is None:
            return self.skinning_weights(points[:, 0])
        if weights.shape != (b, n, self.num_parts):
            raise ValueError(f"weights must have shape ({b}, {n}, {self.num_parts}), got {tuple(weights.shape)}")
        return weights

    def _rigid_keyframes(self, points: Tensor, weights: Tensor) -> Tensor:
        """The closed-form motion code of tracks (B, T, N, 3) with skinning weights (B, N, K): (B, K, F * 6), per
        keyframe the weighted Kabsch displacement and rotation vector of each part."""
        b, t, n, _ = points.shape
        k = self.num_parts
        tracks = resample_frames(points.reshape(b, t, n * 3), self.keyframes).reshape(b, self.keyframes, n, 3)
        motion = part_rigid_motion(tracks, weights)  # (B, F, K, 12), no gradient
        motion = refine_part_motion(tracks, weights, motion, sweeps=self.code_sweeps)
        rotvec = quaternion_to_axis_angle(matrix_to_quaternion(motion[..., 3:].reshape(*motion.shape[:3], 3, 3)))
        code = torch.cat([motion[..., :3], rotvec], dim=-1)  # (B, F, K, 6)
        return code.permute(0, 2, 1, 3).reshape(b, k, self.latent_dim)

    def time_features(self, times: Tensor) -> Tensor:
        """times (B, T) -> (B, T, 1 + 2F): t, then sin and cos of (i + 1) pi t for i < F."""
        feats = [times[..., None]]
        if self.time_frequencies:
            freqs = math.pi * torch.arange(1, self.time_frequencies + 1, device=times.device, dtype=times.dtype)
            angles = times[..., None] * freqs  # (B, T, F)
            feats += [angles.sin(), angles.cos()]
        return torch.cat(feats, dim=-1)

    def decode_transforms(self, motion: Tensor, times: Tensor, *, centers: Tensor) -> Tensor:
        """Part transforms at the given times.

        Args:
            motion: (B, K, D) float motion feature m.
            times: (B, T) float in [0, 1].
            centers: (B, K, 3) float part centres (the translation is predicted as c_k + delta).
        Returns:
            (B, T, K, 7) float ``[t, q]`` with unit quaternions.
        """
        if motion.ndim != 3 or motion.shape[1:] != (self.num_parts, self.latent_dim):
            raise ValueError(
                f"motion must have shape (B, {self.num_parts}, {self.latent_dim}), got {tuple(motion.shape)}"
            )
        b, k, d = motion.shape
        if times.ndim != 2 or times.shape[0] != b:
            raise ValueError(f"times must have shape ({b}, T), got {tuple(times.shape)}")
        if centers.shape != (b, k, 3):
            raise ValueError(f"centers must have shape ({b}, {k}, 3), got {tuple(centers.shape)}")
        t = times.shape[1]
        if self.motion_code == "rigid_keyframes":
            keys = motion.reshape(b, k, self.keyframes, 6)
            at = torch.einsum("btf,bkfc->btkc", keyframe_weights(times.to(motion.dtype), self.keyframes), keys)
            return torch.cat([centers[:, None] + at[..., :3], axis_angle_to_quaternion(at[..., 3:])], dim=-1)
        gamma = self.time_features(times.to(motion.dtype))  # (B, T, 1 + 2F)
        x = torch.cat(
            [motion[:, None].expand(b, t, k, d), gamma[:, :, None].expand(b, t, k, gamma.shape[-1])],
            dim=-1,
        )  # (B, T, K, D + 1 + 2F)
        raw = self.transform_decoder(x)  # (B, T, K, 7)
        translation = centers[:, None] + raw[..., :3]
        quat = self.identity_quaternion.to(raw.dtype) + raw[..., 3:]
        quat = quat / quat.norm(dim=-1, keepdim=True).clamp_min(1e-8)
        return torch.cat([translation, quat], dim=-1)

    # ----------------------------------------------------------------------------------- full pass
    def deform(self, v0: Tensor, weights: Tensor, centers: Tensor, transforms: Tensor) -> Tensor:
        """Skin v0 (B, N, 3) with weights (B, N, K), centers (B, K, 3), transforms (B, T, K, 7) -> (B, T, N, 3)."""
        return skin(v0, weights, centers, transforms, method=self.skinning)

    def forward(self, vertices: Tensor, times: Tensor, *, query_times: Tensor | None = None,
                motion_points: Tensor | None = None) -> dict[str, Tensor]:
        """Encode a vertex sequence and reconstruct it.

        Args:
            vertices: (B, T, N, 3) float; frame 0 is the rest pose V^0.
            times: (B, T) float in [0, 1], the time of each input frame.
            query_times: optional (B, T') float; decode at these times instead of ``times``.
            motion_points: optional (B, T, I, 3) float tracks the motion is encoded from instead of ``vertices``
                (completion inputs); the rig still comes from ``vertices[:, 0]``.
        Returns:
            dict with weights (B, N, K), centers (B, K, 3), motion (B, K, D), transforms (B, T', K, 7),
            vertices (B, T', N, 3) predicted.
        """
        if vertices.ndim != 4 or vertices.shape[-1] != 3:
            raise ValueError(f"vertices must have shape (B, T, N, 3), got {tuple(vertices.shape)}")
        if times.shape != vertices.shape[:2]:
            raise ValueError(f"times must have shape {tuple(vertices.shape[:2])} (B, T), got {tuple(times.shape)}")
        v0 = vertices[:, 0]
        rig = self.rig(v0)
        if motion_points is None:
            motion = self.encode(vertices, rig)
        else:
            motion = self.encode(motion_points, rig, same_points=False)
        transforms = self.decode_transforms(motion, times if query_times is None else query_times, centers=rig.centers)
        pred = self.deform(v0, rig.weights, rig.centers, transforms)
        return {
            "weights": rig.weights,
            "centers": rig.centers,
            "motion": motion,
            "transforms": transforms,
            "vertices": pred,
        }

    # ----------------------------------------------------------------------------------- inference
    # The one chain of stage-1 inference: rig(V0) -> encode(tracks, rig) -> animate(V0, m, times, rig).
    def rig(self, v0: Tensor) -> Rig:
        """The rig of rest vertices v0 (B, N, 3): skinning weights (B, N, K) and part centres (B, K, 3) (Eq. 2)."""
        weights = self.skinning_weights(v0)
        return Rig(weights, part_centers(v0, weights))

    def encode(self, points: Tensor, rig: Rig, *, same_points: bool = True) -> Tensor:
        """Motion feature m (B, K, D) of point tracks (B, T, N, 3).

        ``rig`` gives the part centres the encoder reads. ``same_points=True``: ``rig`` is the rig of
        ``points[:, 0]``, and its weights pool the parts (``motion_pooling: parts``). ``False``: the tracks are
        other points than the rig's (completion: noisy input tracks, rig of the frame-0 mesh), and the parts
        pooling predicts the weights of ``points[:, 0]`` itself.
        """
        return self.encode_motion(points, rig.centers, weights=rig.weights if same_points else None)

    def animate(self, v0: Tensor, motion: Tensor, times: Tensor, rig: Rig | None = None) -> Tensor:
        """Skin rest vertices v0 (B, N, 3) with motion m (B, K, D) at times (B, T) -> (B, T, N, 3).
        ``rig``: the rig of v0 (computed here when None)."""
        rig = self.rig(v0) if rig is None else rig
        transforms = self.decode_transforms(motion, times, centers=rig.centers)
        return self.deform(v0, rig.weights, rig.centers, transforms)
