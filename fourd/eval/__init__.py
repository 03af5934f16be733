"""Evaluation: the paper's generation metrics (MMD / COV / 1-NNA, `fourd.eval.metrics`; the memorisation check,
`fourd.eval.memorisation`), the reconstruction metrics of completion (IoU / Chamfer-L1 / correspondence,
`fourd.eval.reconstruction`), their tables (`fourd.eval.tables`), the generation evaluation loop
(`fourd.eval.generation`) and the stage-1 quality measurement (`fourd.eval.stage1_quality`)."""

from fourd.eval.memorisation import memorisation_report
from fourd.eval.metrics import (
    BACKENDS,
    NORMALIZATIONS,
    chamfer_distance,
    generation_metrics,
    metrics_from_distances,
    normalize_sequences,
    pairwise_chamfer,
    sample_sequence_points,
    self_pairwise_chamfer,
)
from fourd.eval.reconstruction import (
    box_iou,
    box_iou_from_meshes,
    chamfer_l1,
    completion_metrics,
    correspondence_error,
    iou_from_mesh,
)
from fourd.eval.tables import format_table1, format_table2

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
