"""Generation metrics of the paper's Table 1 (PointFlow / HyperDiffusion protocol), and their Chamfer distances.

Each sequence is a point cloud per frame, ``(T, P, 3)``, with P = 2,048 points sampled independently on each frame's
surface (:func:`sample_sequence_points`). The Chamfer distance of two clouds is PointFlow's: squared
nearest-neighbour distances, the mean of each direction, the two means summed (:func:`chamfer_distance`). The 4D
distance of two sequences is the mean over the T frames of the per-frame Chamfer distance, frames matched by index
(:func:`pairwise_chamfer`). From the sample-to-ref, sample-to-sample and ref-to-ref 4D distance matrices,
:func:`metrics_from_distances` computes

* MMD  = mean over references of the minimum distance to any sample (lower is better);
* COV  = fraction of references that are the nearest reference of at least one sample (higher is better);
* 1-NNA = leave-one-out 1-nearest-neighbour classification accuracy over references ∪ samples, a fraction; 0.5 is
  ideal (the two sets are indistinguishable).

Before the distances are taken both sets are normalised by :func:`normalize_sequences`, by default the paper's
per-sample standardisation ("each sample is standardized with its mean and standard deviation").

Distances have two exact backends (``backend=``): ``kdtree`` (the CPU default) prepares
every frame's cloud once, as kd-ordered groups and leaves with boxes, and computes each frame pair with pruned dense
blocks (`fourd.ops.chamfer`, compiled with numba, pairs on ``torch.get_num_threads()`` threads, the run's
``hardware.threads``); ``matmul`` (the CUDA default, and the reference)
forms the distances as an augmented matrix product (``|x|^2 + |y|^2 - 2 x.y`` as one batched matmul, after moving
each frame pair to a common origin so that float32 keeps its precision) in tiles bounded by ``max_elements``.

Given the training sequences too, :func:`generation_metrics` adds the memorisation check
(`fourd.eval.memorisation`). The completion metrics of Table 2 are `fourd.eval.reconstruction`; the tables,
`fourd.eval.tables`.
"""

from __future__ import annotations

import math
from typing import Optional, Sequence

import numpy as np
import torch

from fourd.eval.memorisation import memorisation_report
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface

__all__ = [
    "chamfer_distance",
    "pairwise_chamfer",
    "self_pairwise_chamfer",
    "normalize_sequences",
    "NORMALIZATIONS",
    "BACKENDS",
    "metrics_from_distances",
    "generation_metrics",
    "sample_sequence_points",
]

NORMALIZATIONS = ("paper", "hyperdiffusion", "none")
BACKENDS = ("auto", "kdtree", "matmul")


# ----------------------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------------------


def _as_float_tensor(name: str, value, ndim: int, last: int = 3) -> torch.Tensor:
    t = torch.as_tensor(value)
    if not torch.is_floating_point(t):
        t = t.float()
    if t.ndim != ndim or t.shape[-1] != last:
        letters = {3: "(B, P, 3)", 4: "(S, T, P, 3)"}.get(ndim, f"{ndim}-d (..., {last})")
        raise ValueError(f"{name} must be {letters} float, got shape {tuple(t.shape)}")
    return t


def _default_device(device) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def _default_max_elements(device: torch.device) -> int:
    # CPU: tiles that stay near cache size are fastest (about 2**17 float32 = 512 KiB, measured 1.3-1.5x faster than 2**21); GPU: 2**28 = 1 GiB.
    return 2**28 if device.type == "cuda" else 2**17


def _frame_pair_chamfer(x: torch.Tensor, y: torch.Tensor, max_elements: int) -> torch.Tensor:
    """PointFlow Chamfer distance of M frame pairs: x (M, P, 3), y (M, Q, 3), same dtype/device -> (M,).

    Row tiles of at most ``max_elements`` distance entries are formed at a time.
    """
    M, P, _ = x.shape
    Q = y.shape[1]
    # A common origin per pair (the mean of y) keeps |x|^2 + |y|^2 - 2 x.y well conditioned in float32.
    origin = y.mean(dim=1, keepdim=True)  # (M, 1, 3)
    x = x - origin
    y = y - origin
    ones_x = torch.ones(M, P, 1, dtype=x.dtype, device=x.device)
    ones_y = torch.ones(M, Q, 1, dtype=y.dtype, device=y.device)
    # Padding the inner dimension to 8 makes the batched matmul markedly faster on CPU BLAS.
    pad_x = torch.zeros(M, P, 3, dtype=x.dtype, device=x.device)
    pad_y = torch.zeros(M, Q, 3, dtype=y.dtype, device=y.device)
    xa = torch.cat([x, (x * x).sum(-1, keepdim=True), ones_x, pad_x], dim=-1)  # (M, P, 8)
    ya_t = torch.cat([-2.0 * y, ones_y, (y * y).sum(-1, keepdim=True), pad_y], dim=-1)
    ya_t = ya_t.transpose(1, 2).contiguous()  # (M, 8, Q)

    rows = max(1, min(P, max_elements // max(Q, 1)))
    pairs = max(1, min(M, max_elements // max(rows * Q, 1)))
    out = torch.empty(M, dtype=x.dtype, device=x.device)
    for m0 in range(0, M, pairs):
        m1 = min(M, m0 + pairs)
        row_sum = torch.zeros(m1 - m0, dtype=x.dtype, device=x.device)
        col_min = None
        for p0 in range(0, P, rows):
            d = torch.bmm(xa[m0:m1, p0 : p0 + rows], ya_t[m0:m1])  # (m, rows, Q) squared distances
            # clamp after the min: clamping is monotone, so min(clamp(d)) == clamp(min(d))
            row_sum += d.amin(dim=2).clamp_min_(0).sum(dim=1)
            c = d.amin(dim=1)  # (m, Q)
            col_min = c if col_min is None else torch.minimum(col_min, c)
        out[m0:m1] = row_sum / P + col_min.clamp_min_(0).mean(dim=1)
    return out


# ----------------------------------------------------------------------------------------------------------
# generation metrics
# ----------------------------------------------------------------------------------------------------------


def _resolve_backend(backend: str, device: torch.device) -> str:
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "matmul" if device.type == "cuda" else "kdtree"
    if backend == "kdtree" and device.type != "cpu":
        raise ValueError(f"backend 'kdtree' runs on the CPU, got device {str(device)!r}; use 'matmul' or 'auto'")
    return backend


def _numpy_clouds(t: torch.Tensor) -> np.ndarray:
    """(..., P, 3) tensor -> (C, P, 3) float32 / float64 numpy array on the CPU."""
    if t.dtype not in (torch.float32, torch.float64):
        t = t.float()
    return t.detach().cpu().reshape(-1, t.shape[-2], 3).numpy()


def _kd_pairs(x, y, ii, jj) -> np.ndarray:
    """`fourd.ops.chamfer.chamfer_pairs` on as many threads as torch uses (``hardware.threads``)."""
    from fourd.ops.chamfer import chamfer_pairs

    return chamfer_pairs(x, y, ii, jj, threads=torch.get_num_threads())


def chamfer_distance(x, y, *, max_elements: Optional[int] = None, backend: str = "auto") -> torch.Tensor:
    """PointFlow Chamfer distance of B cloud pairs.

    ``CD(x, y) = mean_i min_j |x_i - y_j|^2 + mean_j min_i |x_i - y_j|^2`` (squared distances, the two
    directional means summed).

    Args:
        x: (B, P, 3) float tensor (or array).
        y: (B, Q, 3) float tensor (or array), same B, same device as ``x``.
        max_elements: most distance entries held at once by the ``matmul`` backend (memory bound); default
            2**17 on CPU, 2**28 on GPU.
        backend: ``"auto"`` (``kdtree`` on the CPU, ``matmul`` on CUDA), ``"kdtree"`` (exact pruned search,
            `fourd.ops.chamfer`) or ``"matmul"`` (tiled brute force, any torch device).

    Returns:
        (B,) tensor in the dtype (float32 or float64) and on the device of the inputs.
    """
    x = _as_float_tensor("x", x, 3)
    y = _as_float_tensor("y", y, 3)
    if x.shape[0] != y.shape[0]:
        raise ValueError(f"x (B, P, 3) and y (B, Q, 3) need the same B, got {tuple(x.shape)} and {tuple(y.shape)}")
    if x.shape[1] == 0 or y.shape[1] == 0:
        raise ValueError(f"x and y need at least one point, got {tuple(x.shape)} and {tuple(y.shape)}")
    dtype = torch.promote_types(x.dtype, y.dtype)
    y = y.to(device=x.device, dtype=dtype)
    x = x.to(dtype)
    if x.shape[0] == 0:
        return torch.zeros(0, dtype=dtype, device=x.device)
    if _resolve_backend(backend, x.device) == "kdtree":
        from fourd.ops.chamfer import prepare_clouds

        idx = np.arange(x.shape[0])
        cd = _kd_pairs(prepare_clouds(_numpy_clouds(x)), prepare_clouds(_numpy_clouds(y)), idx, idx)
        return torch.from_numpy(cd).to(dtype)
    return _frame_pair_chamfer(x, y, max_elements or _default_max_elements(x.device))


class _SequenceDistances:
    """4D distances of sequence pairs, ``mean_t CD(a[i, t], b[j, t])``, with one backend; each set is prepared
    once (`prepare`) and then paired with any other (`cross`, `within`)."""

    def __init__(self, *, backend: str, chunk_size: Optional[int], max_elements: Optional[int], device,
                 progress: bool):
        self.device = _default_device(device)
        self.backend = _resolve_backend(backend, self.device)
        if chunk_size is None:
            chunk_size = 256 if self.backend == "kdtree" else (64 if self.device.type == "cuda" else 4)
        if chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        self.chunk_size = chunk_size
        self.max_elements = max_elements or _default_max_elements(self.device)
        self.progress = progress

    def prepare(self, a: torch.Tensor):
        """a (S, T, P, 3) -> what `cross` / `within` take."""
        if self.backend == "kdtree":
            from fourd.ops.chamfer import prepare_clouds

            return a.shape[:2], prepare_clouds(_numpy_clouds(a))
        return a.shape[:2], a

    def _pairs(self, pa, pb, ii: torch.Tensor, jj: torch.Tensor, desc: str) -> torch.Tensor:
        """(K,) float64 4D distances of the pairs (a[ii[k]], b[jj[k]])."""
        (_, T), a = pa
        _, b = pb
        out = torch.empty(len(ii), dtype=torch.float64)
        bar = None
        if self.progress:
            from tqdm.auto import tqdm

            bar = tqdm(total=len(ii), desc=desc, unit="pair", leave=False)
        try:
            for k0 in range(0, len(ii), self.chunk_size):
                i, j = ii[k0 : k0 + self.chunk_size], jj[k0 : k0 + self.chunk_size]
                if self.backend == "kdtree":
                    t = np.arange(T)
                    fi = (i.numpy()[:, None] * T + t).reshape(-1)  # frame pairs matched by index
                    fj = (j.numpy()[:, None] * T + t).reshape(-1)
                    cd = torch.from_numpy(_kd_pairs(a, b, fi, fj)).reshape(len(i), T)
                else:
                    x = a[i].to(self.device, non_blocking=True).reshape(len(i) * T, a.shape[2], 3)  # (n*T, P, 3)
                    y = b[j].to(self.device, non_blocking=True).reshape(len(j) * T, b.shape[2], 3)  # (n*T, Q, 3)
                    cd = _frame_pair_chamfer(x, y, self.max_elements).reshape(len(i), T)  # (n, T)
                out[k0 : k0 + len(i)] = cd.mean(dim=1).double().cpu()
                if bar is not None:
                    bar.update(len(i))
        finally:
            if bar is not None:
                bar.close()
        return out

    def cross(self, pa, pb, desc: str = "chamfer pairs") -> torch.Tensor:
        """(S, R) float64: every sequence of ``pa`` against every sequence of ``pb``."""
        S, R = pa[0][0], pb[0][0]
        ii, jj = torch.meshgrid(torch.arange(S), torch.arange(R), indexing="ij")
        return self._pairs(pa, pb, ii.reshape(-1), jj.reshape(-1), desc).reshape(S, R)

    def within(self, pa, desc: str = "chamfer self pairs") -> torch.Tensor:
        """(S, S) float64 symmetric matrix; only the pairs above the diagonal are computed, the diagonal is 0."""
        S = pa[0][0]
        ii, jj = torch.triu_indices(S, S, offset=1)
        d = self._pairs(pa, pa, ii, jj, desc)
        out = torch.zeros(S, S, dtype=torch.float64)
        out[ii, jj] = d
        out[jj, ii] = d
        return out


def _check_sets(a, b, a_name: str, b_name: str):
    a = _as_float_tensor(a_name, a, 4)
    b = _as_float_tensor(b_name, b, 4)
    if a.shape[1] != b.shape[1]:
        raise ValueError(
            f"{a_name} {tuple(a.shape)} and {b_name} {tuple(b.shape)} need the same number of frames T"
        )
    if a.shape[2] == 0 or b.shape[2] == 0:
        raise ValueError(f"{a_name} and {b_name} need at least one point, got {tuple(a.shape)}, {tuple(b.shape)}")
    dtype = torch.promote_types(a.dtype, b.dtype)
    return a.to(dtype), b.to(dtype)


def pairwise_chamfer(
    a,
    b,
    *,
    chunk_size: Optional[int] = None,
    max_elements: Optional[int] = None,
    device=None,
    progress: bool = True,
    backend: str = "auto",
) -> torch.Tensor:
    """4D Chamfer distance between every sequence of ``a`` and every sequence of ``b``.

    ``D[s, r] = mean_t CD(a[s, t], b[r, t])`` with :func:`chamfer_distance`'s CD, frames matched by index.

    Args:
        a: (S, T, P, 3) float tensor (or array), kept where it is; chunks are moved to ``device``.
        b: (R, T, Q, 3) float tensor (or array), same T.
        chunk_size: sequence pairs per batch (default 256 for ``kdtree``; ``matmul``: 4 on CPU, 64 on GPU).
        max_elements: most distance entries held at once per ``matmul`` batch (default 2**17 on CPU, 2**28 on GPU).
        device: where the distances are computed; default CUDA when available, else CPU.
        progress: show a tqdm progress bar.
        backend: as in :func:`chamfer_distance` (``auto``: ``kdtree`` on the CPU, ``matmul`` on CUDA).

    Returns:
        (S, R) float64 tensor on the CPU.
    """
    a, b = _check_sets(a, b, "a", "b")
    dist = _SequenceDistances(backend=backend, chunk_size=chunk_size, max_elements=max_elements, device=device,
                              progress=progress)
    return dist.cross(dist.prepare(a), dist.prepare(b))


def self_pairwise_chamfer(
    a,
    *,
    chunk_size: Optional[int] = None,
    max_elements: Optional[int] = None,
    device=None,
    progress: bool = True,
    backend: str = "auto",
) -> torch.Tensor:
    """Symmetric 4D Chamfer distance matrix of one set: a (S, T, P, 3) -> (S, S) float64 on the CPU.

    Only the S(S-1)/2 pairs above the diagonal are computed; the matrix is mirrored and its diagonal is 0.
    Options as in :func:`pairwise_chamfer`.
    """
    a, _ = _check_sets(a, a, "a", "a")
    dist = _SequenceDistances(backend=backend, chunk_size=chunk_size, max_elements=max_elements, device=device,
                              progress=progress)
    return dist.within(dist.prepare(a))


def normalize_sequences(points, mode: str = "paper", *, eps: float = 1e-12) -> torch.Tensor:
    """Normalise each point-cloud sequence before the generation metrics.

    Modes:
        ``"paper"`` (default): each sample is standardised by its own mean and standard deviation, one
            mean (a 3-vector over all T frames and P points) and one scalar standard deviation (of all its
            centred coordinates, over frames, points and axes): ``x <- (x - mean) / std``. Invariant to a
            translation and a uniform positive scaling of the whole sequence; global motion between
            frames survives. (PointFlow's per-shape variant takes the std of the flattened raw
            coordinates, which is not translation invariant; centring first is the deliberate difference.)
        ``"hyperdiffusion"``: HyperDiffusion's 4D evaluation: each frame is centred on its own mean point,
            then the whole sequence is scaled by ``0.95 / max |coordinate|`` (max over all frames, points
            and axes), so it fits ``[-0.95, 0.95]^3``. Invariant to per-frame translations and a uniform
            positive scaling of the sequence; global motion is removed.
        ``"none"``: unchanged (a copy).

    Args:
        points: (S, T, P, 3) float tensor (or array).
        mode: one of :data:`NORMALIZATIONS`.
        eps: floor of the scale divisor, for degenerate (single-point) clouds.

    Returns:
        (S, T, P, 3) tensor, same dtype and device.
    """
    x = _as_float_tensor("points", points, 4)
    if mode == "paper":
        mean = x.mean(dim=(1, 2), keepdim=True)  # (S, 1, 1, 3)
        centred = x - mean
        std = centred.flatten(1).std(dim=1, correction=0).clamp_min(eps)  # (S,)
        return centred / std[:, None, None, None]
    if mode == "hyperdiffusion":
        centred = x - x.mean(dim=2, keepdim=True)  # (S, T, P, 3), each frame centred
        extent = centred.flatten(1).abs().amax(dim=1).clamp_min(eps)  # (S,)
        return centred * (0.95 / extent)[:, None, None, None]
    if mode == "none":
        return x.clone()
    raise ValueError(f"mode must be one of {NORMALIZATIONS}, got {mode!r}")


def metrics_from_distances(d_sr, d_ss, d_rr) -> dict:
    """MMD, COV and 1-NNA from precomputed 4D distance matrices.

    Args:
        d_sr: (S, R) distances from each sample to each reference.
        d_ss: (S, S) sample-to-sample distances (diagonal ignored).
        d_rr: (R, R) reference-to-reference distances (diagonal ignored).

    Returns:
        dict with float values
        ``mmd`` = mean over references r of ``min_s d_sr[s, r]``;
        ``cov`` = fraction of references that are ``argmin_r d_sr[s, r]`` of at least one sample s;
        ``1nna`` = leave-one-out 1-NN accuracy over references ∪ samples (each point is classified by the
        set of its nearest other point; ties go to the lowest index, samples first), a fraction; 0.5 ideal.
    """
    d_sr = torch.as_tensor(d_sr, dtype=torch.float64).cpu()
    d_ss = torch.as_tensor(d_ss, dtype=torch.float64).cpu()
    d_rr = torch.as_tensor(d_rr, dtype=torch.float64).cpu()
    if d_sr.ndim != 2 or d_sr.shape[0] == 0 or d_sr.shape[1] == 0:
        raise ValueError(f"d_sr must be (S, R) with S, R > 0, got {tuple(d_sr.shape)}")
    S, R = d_sr.shape
    if tuple(d_ss.shape) != (S, S):
        raise ValueError(f"d_ss must be (S, S) = {(S, S)}, got {tuple(d_ss.shape)}")
    if tuple(d_rr.shape) != (R, R):
        raise ValueError(f"d_rr must be (R, R) = {(R, R)}, got {tuple(d_rr.shape)}")

    mmd = d_sr.min(dim=0).values.mean().item()
    cov = torch.unique(d_sr.argmin(dim=1)).numel() / R

    # Joint matrix over samples (first S) and references (last R); self-matches excluded.
    full = torch.cat([torch.cat([d_ss, d_sr], dim=1), torch.cat([d_sr.T, d_rr], dim=1)], dim=0)
    full.fill_diagonal_(math.inf)
    label = torch.cat([torch.ones(S, dtype=torch.bool), torch.zeros(R, dtype=torch.bool)])
    nearest = full.argmin(dim=1)
    one_nna = (label[nearest] == label).double().mean().item()
    return {"mmd": float(mmd), "cov": float(cov), "1nna": float(one_nna)}


def generation_metrics(
    samples,
    refs,
    *,
    normalization: str = "paper",
    chunk_size: Optional[int] = None,
    max_elements: Optional[int] = None,
    device=None,
    progress: bool = True,
    backend: str = "auto",
    train=None,
    train_names: Optional[Sequence[str]] = None,
) -> dict:
    """MMD / COV / 1-NNA of generated sequences against reference sequences (paper Table 1), and optionally the
    memorisation check against the training sequences.

    Args:
        samples: (S, T, P, 3) float point clouds of the generated sequences (2,048 points per frame in the
            paper; see :func:`sample_sequence_points`).
        refs: (R, T, Q, 3) float point clouds of the reference sequences, same T.
        normalization: ``"paper"`` (default), ``"hyperdiffusion"`` or ``"none"``; see
            :func:`normalize_sequences`. Applied to the training sequences too.
        chunk_size, max_elements, device, progress, backend: as in :func:`pairwise_chamfer`.
        train: optional (N, T, Q', 3) float point clouds of the training sequences: adds ``memorisation``.
        train_names: N names of the training sequences (for the report).

    Returns:
        dict: ``mmd`` (raw 4D Chamfer units, not scaled), ``cov`` and ``1nna`` (fractions), floats; with
        ``train``, also ``memorisation`` (:func:`memorisation_report`).
    """
    samples, refs = _check_sets(samples, refs, "samples", "refs")
    samples = normalize_sequences(samples, normalization)
    refs = normalize_sequences(refs, normalization)
    dist = _SequenceDistances(backend=backend, chunk_size=chunk_size, max_elements=max_elements, device=device,
                              progress=progress)
    ps, pr = dist.prepare(samples), dist.prepare(refs)
    out = metrics_from_distances(dist.cross(ps, pr), dist.within(ps, "chamfer sample pairs"),
                                 dist.within(pr, "chamfer reference pairs"))
    if train is not None:
        train, _ = _check_sets(train, refs, "train", "refs")
        pt = dist.prepare(normalize_sequences(train.to(refs.dtype), normalization))
        out["memorisation"] = memorisation_report(dist.cross(ps, pt, "chamfer sample-train pairs"),
                                                  dist.cross(pr, pt, "chamfer reference-train pairs"), train_names)
    return out


def sample_sequence_points(
    vertices: np.ndarray, faces: np.ndarray, count: int = 2048, *, rng: np.random.Generator
) -> np.ndarray:
    """Area-uniform surface points of every frame, sampled independently per frame (generation metrics).

    Args:
        vertices: (T, N, 3) float vertex positions of a fixed-topology sequence.
        faces: (F, 3) int triangle indices.
        count: points per frame.
        rng: numpy random generator.

    Returns:
        (T, count, 3) float32 array.
    """
    v = np.asarray(vertices)
    if v.ndim != 3 or v.shape[-1] != 3:
        raise ValueError(f"vertices must be (T, N, 3), got {v.shape}")
    f = np.asarray(faces, dtype=np.int64)
    out = np.empty((v.shape[0], count, 3), dtype=np.float32)
    for t in range(v.shape[0]):
        face_index, bary = sample_surface(v[t], f, count, rng)
        out[t] = interpolate_surface(v[t].astype(np.float64), f, face_index, bary)
    return out
