"""``command=stage1_quality``: the stage-1 quality figures of a trained pair of checkpoints on held-out items
(`fourd.eval.stage1_quality`)."""

from __future__ import annotations

import json
from pathlib import Path

from fourd.data.formats import atomic_path
from fourd.eval.stage1_quality import format_table, measure_stage1, pick_items, split_datamodule
from fourd.pipeline.commands import command_device
from fourd.pipeline.commands.sample import command_dataset
from fourd.stage1 import Stage1


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    stage1 = Stage1.from_checkpoints(c.sdf, c.deformation, device=command_device(cfg), prefer=c.prefer)
    trained_on = stage1.sources["deformation"].get("dataset")
    dataset = command_dataset(cfg, {"dataset": trained_on} if trained_on else None)
    test = split_datamodule(dataset, c.split, int(cfg.seed)).dataset("test")
    if not len(test):
        raise ValueError(f"command.split={c.split!r}: the test split of {dataset['name']!r} holds no items")
    items = pick_items(test, int(c.count), c.pick)
    row = {"sdf": stage1.sources["sdf"]["path"], "deformation": stage1.sources["deformation"]["path"],
           "split": c.split, "pick": c.pick}
    row.update(measure_stage1(stage1, test, items, resolution=int(c.resolution), chamfer_points=int(c.chamfer_points),
                              in_place=float(c.in_place)))
    table = format_table({c.split: [row]}, f"{len(items)} test items ({c.pick})")
    run_dir = Path(run_dir)
    for name, text in (("stage1_quality.json", json.dumps(row, indent=1)), ("stage1_quality.md", table + "\n")):
        with atomic_path(run_dir / name) as tmp:
            Path(tmp).write_text(text)
    print(table)
    return {k: v for k, v in row.items() if not k.endswith("_items")}
