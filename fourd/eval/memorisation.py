"""Whether generated samples are new shapes or copies of training sequences: each sample's nearest training sequence
(4D distance) beside the test split's own nearest-training distances, the reference distribution of a model that
generalises as well as held-out data (`fourd.eval.metrics.generation_metrics` with ``train``)."""

from __future__ import annotations

from typing import Optional, Sequence

import torch

__all__ = ["MEMORISATION_QUANTILES", "memorisation_report"]

MEMORISATION_QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)


def memorisation_report(d_st, d_rt, train_names: Optional[Sequence[str]] = None) -> dict:
    """Whether samples are new shapes or copies: each sample's nearest training sequence against the
    test split's own nearest-training distances.

    Args:
        d_st: (S, N) 4D distances from each sample to each training sequence.
        d_rt: (R, N) 4D distances from each test (reference) sequence to each training sequence.
        train_names: N names of the training sequences (default their indices as strings).

    Returns:
        dict: ``nearest_train_index`` / ``nearest_train_name`` / ``nearest_train_distance`` (S lists, ties to
        the lowest index), ``reference_nearest_train_name`` / ``reference_nearest_train_distance`` (R lists),
        ``sample_quantiles`` and ``reference_quantiles`` (the distances at :data:`MEMORISATION_QUANTILES`,
        keyed ``"q0.05"`` ...), and ``fraction_below_reference_min``: the fraction of samples nearer to a
        training sequence than any test sequence is (copies show up here; held-out data scores 0).
    """
    d_st = torch.as_tensor(d_st, dtype=torch.float64).cpu()
    d_rt = torch.as_tensor(d_rt, dtype=torch.float64).cpu()
    if d_st.ndim != 2 or d_rt.ndim != 2 or d_st.shape[1] != d_rt.shape[1] or d_st.shape[1] == 0:
        raise ValueError(f"d_st (S, N) and d_rt (R, N) need the same N > 0, got {tuple(d_st.shape)} and "
                         f"{tuple(d_rt.shape)}")
    if d_st.shape[0] == 0 or d_rt.shape[0] == 0:
        raise ValueError(f"need at least one sample and one reference, got {tuple(d_st.shape)}, {tuple(d_rt.shape)}")
    N = d_st.shape[1]
    names = [str(n) for n in train_names] if train_names is not None else [str(i) for i in range(N)]
    if len(names) != N:
        raise ValueError(f"train_names must have N = {N} entries, got {len(names)}")
    s_dist, s_idx = d_st.min(dim=1)
    r_dist, r_idx = d_rt.min(dim=1)
    q = torch.tensor(MEMORISATION_QUANTILES, dtype=torch.float64)

    def quantiles(d):
        return {f"q{float(k):g}": float(v) for k, v in zip(q, torch.quantile(d, q))}

    return {
        "nearest_train_index": s_idx.tolist(),
        "nearest_train_name": [names[i] for i in s_idx.tolist()],
        "nearest_train_distance": s_dist.tolist(),
        "reference_nearest_train_name": [names[i] for i in r_idx.tolist()],
        "reference_nearest_train_distance": r_dist.tolist(),
        "sample_quantiles": quantiles(s_dist),
        "reference_quantiles": quantiles(r_dist),
        "fraction_below_reference_min": float((s_dist < r_dist.min()).double().mean()),
    }
