"""The paper's experiments as configs: data and optimisation settings as the paper states them."""

import re
from pathlib import Path

import pytest

from conftest import CONF_DIR

PAPER_STAGES = {  # paper Sec. 4.1 "Implementation details"
    "sdf": dict(batch=4, lr=1e-4, epochs=2000, step=125, gamma=0.5),
    "deformation": dict(batch=4, lr=1e-4, epochs=2000, step=125, gamma=0.5),
    "diffusion": dict(batch=16, lr=1e-5, epochs=4000),
}


@pytest.mark.parametrize("experiment,task", [("dt4d_unconditional", "unconditional"),
                                             ("dt4d_pointcloud_conditional", "pointcloud_conditional"),
                                             ("dfaust_completion", "completion")])
@pytest.mark.parametrize("model", list(PAPER_STAGES))
def test_paper_experiment_settings(compose, experiment, task, model):
    cfg = compose("train", [f"experiment={experiment}", f"model={model}"])
    paper = PAPER_STAGES[model]
    assert cfg.task.name == task
    assert cfg.dataset.batch_size == paper["batch"]
    assert cfg.model.optimizer._target_ == "torch.optim.Adam" and cfg.model.optimizer.lr == paper["lr"]
    assert cfg.trainer.max_epochs == paper["epochs"]
    if "step" in paper:
        assert (cfg.model.scheduler.step_size, cfg.model.scheduler.gamma) == (paper["step"], paper["gamma"])
    if model == "deformation":
        assert cfg.model.net.num_parts == 40
    pre = cfg.dataset.preprocess
    if experiment.startswith("dt4d"):
        assert cfg.dataset.name == "deformingthings4d" and list(cfg.dataset.subsets) == ["animals"]
        assert (pre.num_frames, pre.frame_sampling, pre.num_vertices) == (16, "even", 4096)
        assert (pre.num_uniform, pre.num_surface, list(pre.surface_noise_std)) == (200000, 100000, [0.01, 0.001])
        assert pre.num_condition_points == 2048
        assert (cfg.dataset.split.train, cfg.dataset.split.val, cfg.dataset.split.test) == (0.8, 0.05, 0.15)
    else:
        assert cfg.dataset.name == "dfaust"
        assert (pre.num_frames, pre.frame_sampling, pre.num_input_points, pre.input_noise_std) == (17, "window", 300, 0.001)
        assert pre.num_occupancy_points == 100000


def test_every_referenced_experiment_exists():
    conf = Path(CONF_DIR)
    names = {p.stem for p in (conf / "experiment").glob("*.yaml")}
    pages = [conf.parent / "README.md", *sorted((conf.parent / "docs").glob("*.md"))]
    for path in list(conf.rglob("*.yaml")) + pages:
        for ref in re.findall(r"experiment=([A-Za-z0-9_]+)", path.read_text()):
            assert ref in names, f"{path} refers to experiment={ref}, which does not exist"
