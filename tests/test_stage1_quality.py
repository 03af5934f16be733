"""``evaluate.py command=stage1_quality`` (`fourd.eval.stage1_quality`): the items it picks, the in-memory identity
split, its figures against a direct computation through `Stage1`, and the budgeted-training benchmark's clock."""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from conftest import load_script
from fourd.eval.stage1_quality import format_table, pick_items, split_datamodule

BUDGET = Path(__file__).resolve().parents[1] / "benchmarks" / "stage1_budget.py"


def test_pick_items():
    split = list(range(29))
    assert pick_items(split, 4, "first") == [0, 1, 2, 3]
    assert pick_items(split, 4, "spread") == [0, 9, 19, 28]
    assert pick_items(split[:2], 5, "spread") == [0, 1]
    with pytest.raises(ValueError, match="pick"):
        pick_items(split, 4, "random")


def test_identity_split_keeps_identities_apart(tmp_path):
    from omegaconf import OmegaConf

    from conftest import dataset_config, moving_shape
    from fourd.data.formats import write_anime

    for i, kind in enumerate(["sphere", "box", "ring", "sphere"]):  # 4 identities, 2 motions each
        for m in range(2):
            name = f"{kind}{i}_move{m}"
            write_anime(tmp_path / "raw" / "animals" / name / f"{name}.anime", moving_shape(kind, 16, 2 * i + m))
    split = {"train": 0.5, "val": 0.25, "test": 0.25, "seed": 0, "group_by": "sequence"}
    data = OmegaConf.create(dict(dataset_config("t", "anime", tmp_path / "raw", tmp_path / "cache"), split=split))
    dm = split_datamodule(data, "identity", 0)
    assert (tmp_path / "cache" / "split.json").read_text().count('"group_by": "sequence"') == 1  # the file stays
    seen = {}
    for part in ("train", "val", "test"):
        for name in dm.dataset(part).names:
            seen.setdefault(name.split("_")[0], set()).add(part)
    assert len(seen) == 4 and all(len(parts) == 1 for parts in seen.values()), seen
    assert sum(len(dm.dataset(p)) for p in ("train", "val", "test")) == 8
    with pytest.raises(ValueError, match="split"):
        split_datamodule(data, "motion", 0)


def test_command_measures_a_checkpoint_pair(compose, tiny_checkpoints, tmp_path):
    """The command's figures on the test items equal a direct computation through Stage1 (encode the sampled tracks,
    animate the full frame-0 mesh rigged from itself, correspondence error against the ground truth), and both files
    are written."""
    from fourd.eval.reconstruction import correspondence_error
    from fourd.pipeline.commands import run_command
    from fourd.stage1 import Stage1

    over = ["command=stage1_quality", f"command.sdf={tiny_checkpoints['sdf']}",
            f"command.deformation={tiny_checkpoints['deformation']}", "command.count=2", "command.resolution=16",
            "command.chamfer_points=500", "command.pick=spread"] + [
                o for o in tiny_checkpoints["base"] if o.startswith("dataset")]
    out = run_command(compose("evaluate", over), tmp_path / "run")
    row = json.loads((tmp_path / "run" / "stage1_quality.json").read_text())
    table = (tmp_path / "run" / "stage1_quality.md").read_text()
    assert "correspondence error" in table and "split by sequence" in table
    assert out["items"] == len(row["deformation_items"]) >= 1 and "deformation_items" not in out
    assert 0.0 <= row["iou"] <= 1.0 and 0.0 <= row["sign_iou"] <= 1.0 and row["chamfer_l1"] > 0
    stage1 = Stage1.from_checkpoints(tiny_checkpoints["sdf"], tiny_checkpoints["deformation"])
    test = split_datamodule(stage1.sources["deformation"]["dataset"], "sequence", 0).dataset("test")
    items = pick_items(test, 2, "spread")
    errs, still = [], []
    for i in items:
        a = test.get_arrays(i)
        _, motion = stage1.encode(torch.as_tensor(a["mesh_vertices"][:, a["vertex_indices"]])[None])
        pred = stage1.animate(torch.as_tensor(a["mesh_vertices"][0]), motion[0], torch.as_tensor(a["times"]))
        gt = a["mesh_vertices"].astype(np.float64)
        errs.append(correspondence_error(pred.numpy(), gt, a["faces"]).mean())
        still.append(correspondence_error(np.repeat(gt[:1], len(gt), 0), gt, a["faces"]).mean())
    assert [r["name"] for r in row["deformation_items"]] == [test.names[i] for i in items]
    assert row["correspondence"] == pytest.approx(float(np.mean(errs)), rel=1e-5)
    assert row["hold_still"] == pytest.approx(float(np.mean(still)), rel=1e-9) and row["hold_still"] > 0


def test_table_shows_mean_and_spread_of_several_rows():
    rows = [{"iou": 0.5, "correspondence": 0.01, "parts_used_min_per_plan": {"quadruped": 4}},
            {"iou": 0.7, "correspondence": 0.03, "parts_used_min_per_plan": {"quadruped": 6}}]
    table = format_table({"sequence": rows, "identity": rows[:1]}, "2 seeds")
    assert "| frame-0 IoU ↑ | 0.600 ± 0.141 | 0.500 |" in table
    assert "quadruped 5.0" in table and "| 2 seeds | split by sequence | split by identity |" in table
    assert "chamfer" not in table.lower()  # rows without figures are left out


def test_budget_stops_on_cpu_time_per_thread():
    bench = load_script(BUDGET)
    budget = bench.Budget(0.05, "cpu")
    trainer = SimpleNamespace(should_stop=False)
    budget.on_train_start(trainer, None)
    time.sleep(0.2)  # wall time passes, CPU time does not
    budget.on_train_batch_end(trainer, None, None, None, 0)
    assert not trainer.should_stop
    t0 = time.process_time()
    while time.process_time() - t0 < 0.06 * torch.get_num_threads():
        pass
    budget.on_train_batch_end(trainer, None, None, None, 1)
    assert trainer.should_stop
    with pytest.raises(ValueError, match="clock"):
        bench.Budget(1, "gpu")
