"""Evaluation: the paper's generation (MMD / COV / 1-NNA) and completion (IoU / Chamfer-L1 / correspondence)
metrics, and their tables."""

from fourd.eval.metrics import (
    BACKENDS,
    NORMALIZATIONS,
    chamfer_distance,
    chamfer_l1,
    completion_metrics,
    correspondence_error,
    format_table1,
    format_table2,
    generation_metrics,
    iou_from_mesh,
    box_iou,
    box_iou_from_meshes,
    memorisation_report,
    metrics_from_distances,
    normalize_sequences,
    pairwise_chamfer,
    sample_sequence_points,
    self_pairwise_chamfer,
)

__all__ = [
    "BACKENDS",
    "NORMALIZATIONS",
    "chamfer_distance",
    "chamfer_l1",
    "completion_metrics",
    "correspondence_error",
    "format_table1",
    "format_table2",
    "generation_metrics",
    "iou_from_mesh",
    "box_iou",
    "box_iou_from_meshes",
    "memorisation_report",
    "metrics_from_distances",
    "normalize_sequences",
    "pairwise_chamfer",
    "sample_sequence_points",
    "self_pairwise_chamfer",
]
