"""``command=completion``: 4D completion of a split's noisy point tracks, with the paper's Table 2 metrics.

A rerun into the same ``command.out`` resumes only from the same inputs: ``completion_config.json`` records the
settings, the stage-1 checkpoints' sha256 and the dataset's preprocessing, split and items; a difference is
refused, naming it."""

from __future__ import annotations

import logging
from pathlib import Path

from fourd.config import check_size
from fourd.data.datamodule import SPLITS, FourDDataModule
from fourd.pipeline.commands import check_choice, check_count, check_resolution, command_device
from fourd.pipeline.complete import evaluate_completion
from fourd.pipeline.provenance import dataset_provenance
from fourd.stage1 import Stage1

log = logging.getLogger(__name__)


def check(cfg) -> None:
    """The settings of ``command=completion``, before any checkpoint or file is read."""
    c, limits = cfg.command, cfg.limits
    check_resolution(cfg)
    check_choice("command.split", c.split, SPLITS)
    check_choice("command.method", c.method, ("hierarchical", "dense"))
    check_choice("command.precision", c.precision, ("fp32", "bf16", "fp16"))
    check_choice("command.motion_centers", c.motion_centers, ("mesh", "input"))
    check_choice("command.empty_surface", c.empty_surface, ("record", "raise"))
    check_size("command.num_surface_points", c.num_surface_points, int(limits.points), "limits.points")
    check_size("command.batch_points", c.batch_points, int(limits.points), "limits.points")
    check_count("command.max_items", c.max_items, optional=True)
    check_count("command.previews", c.previews, low=0)
    check_count("command.preview_frames", c.preview_frames)


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    stage1 = Stage1.from_checkpoints(c.sdf, c.deformation, device=command_device(cfg))
    input_keys = {k: v["input_key"] for k, v in stage1.sources.items()}
    for what, key in input_keys.items():
        if key != "input_points":
            log.warning("command.%s=%s was trained with input_key=%r, not 'input_points' (task=completion)",
                        what, stage1.sources[what]["path"], key)
    data = FourDDataModule(cfg.dataset, seed=cfg.seed)
    dataset = data.dataset(c.split)
    result = evaluate_completion(
        stage1, dataset, resolution=c.resolution, num_surface_points=c.num_surface_points, max_items=c.max_items,
        out_dir=Path(c.out) if c.out else run_dir, save_previews=c.previews, preview_frames=c.preview_frames,
        motion_centers=c.motion_centers,
        method=c.method, batch_points=c.batch_points, precision=c.precision, empty_surface=c.empty_surface,
        seed=cfg.seed, method_name=c.method_name, resume=bool(c.resume),
        inputs={"dataset": dataset_provenance(data.cfg), "split": c.split, "items": list(map(str, dataset.names))})
    _log_tensorboard(Path(result["metrics_file"]).parent / "tensorboard", result)
    m = result["metrics"]
    return {"split": c.split, "iou": m["iou"], "chamfer_l1": m["chamfer_l1"], "correspondence": m["correspondence"],
            "num_items": m["num_items"], "num_empty": m["num_empty"], "metrics_file": result["metrics_file"],
            "items": result["items"], "table": result["table"], "previews": result["previews"],
            "input_keys": input_keys}


def _log_tensorboard(log_dir: Path, result: dict) -> None:
    """Scalars test/iou, test/chamfer_l1, test/correspondence (step 0) and their per-frame means (step = frame)."""
    from torch.utils.tensorboard import SummaryWriter

    m = result["metrics"]
    writer = SummaryWriter(log_dir=str(log_dir))
    try:
        for key in ("iou", "chamfer_l1", "correspondence"):
            if m.get(key) is not None:
                writer.add_scalar(f"test/{key}", m[key], 0)
            for t, v in enumerate(m.get(f"{key}_per_frame", [])):
                writer.add_scalar(f"test/{key}_per_frame", v, t)
        writer.add_text("test/table2", result["table_markdown"], 0)
    finally:
        writer.close()
