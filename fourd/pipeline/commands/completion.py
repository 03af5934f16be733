"""``command=completion``: 4D completion of a split's noisy point tracks, with the paper's Table 2 metrics."""

from __future__ import annotations

import logging
from pathlib import Path

from fourd.data.datamodule import FourDDataModule
from fourd.pipeline.commands import command_device
from fourd.pipeline.complete import evaluate_completion
from fourd.stage1 import Stage1

log = logging.getLogger(__name__)


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    stage1 = Stage1.from_checkpoints(c.sdf, c.deformation, device=command_device(cfg))
    input_keys = {k: v["input_key"] for k, v in stage1.sources.items()}
    for what, key in input_keys.items():
        if key != "input_points":
            log.warning("command.%s=%s was trained with input_key=%r, not 'input_points' (task=completion)",
                        what, stage1.sources[what]["path"], key)
    dataset = FourDDataModule(cfg.dataset, seed=cfg.seed).dataset(c.split)
    result = evaluate_completion(
        stage1, dataset, resolution=c.resolution, num_surface_points=c.num_surface_points, max_items=c.max_items,
        out_dir=Path(c.out) if c.out else run_dir, save_previews=c.previews, preview_frames=c.preview_frames,
        motion_centers=c.motion_centers,
        method=c.method, batch_points=c.batch_points, precision=c.precision, empty_surface=c.empty_surface,
        seed=cfg.seed, method_name=c.method_name, resume=bool(c.resume))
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
