"""The pieces of benchmarks/stage1_quality.py that decide what a number means: the budget's clock, the items, the
in-memory identity split."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from conftest import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "stage1_quality.py"


@pytest.fixture(scope="module")
def bench():
    return load_script(SCRIPT)


def test_budget_stops_on_cpu_time_per_thread(bench):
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


def test_pick_items(bench):
    split = list(range(29))
    assert bench.pick_items(split, 4, "first") == [0, 1, 2, 3]
    assert bench.pick_items(split, 4, "spread") == [0, 9, 19, 28]
    assert bench.pick_items(split[:2], 5, "spread") == [0, 1]


def test_identity_split_keeps_identities_apart(bench, tmp_path):
    from omegaconf import OmegaConf

    from conftest import dataset_config, moving_shape
    from fourd.data.formats import write_anime

    for i, kind in enumerate(["sphere", "box", "ring", "sphere"]):  # 4 identities, 2 motions each
        for m in range(2):
            name = f"{kind}{i}_move{m}"
            write_anime(tmp_path / "raw" / "animals" / name / f"{name}.anime", moving_shape(kind, 6, 2 * i + m))
    split = {"train": 0.5, "val": 0.25, "test": 0.25, "seed": 0, "group_by": "sequence"}
    data = dataset_config("t", "anime", tmp_path / "raw", tmp_path / "cache")
    cfg = OmegaConf.create({"dataset": dict(data, split=split)})
    dm = bench.datamodule(cfg, "identity", 0)
    assert (tmp_path / "cache" / "split.json").read_text().count('"group_by": "sequence"') == 1  # the file stays
    seen = {}
    for part in ("train", "val", "test"):
        for name in dm.dataset(part).names:
            seen.setdefault(name.split("_")[0], set()).add(part)
    assert len(seen) == 4 and all(len(parts) == 1 for parts in seen.values()), seen
    assert sum(len(dm.dataset(p)) for p in ("train", "val", "test")) == 8
