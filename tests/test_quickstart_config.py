"""conf/quickstart.yaml: every stage's override list composes into a valid train config (a misspelled key there would
otherwise surface only minutes into the quickstart), and the stage-1 settings build the networks they name."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from fourd.pipeline.quickstart import _item_index

QUICKSTART = Path(__file__).resolve().parents[1] / "conf" / "quickstart.yaml"


def _stage_overrides(cfg, stage: str) -> list:
    common = [f"dataset={cfg.dataset}", *cfg.common]
    if stage == "diffusion_conditional":
        return common + list(cfg.diffusion) + list(cfg.conditional.overrides)
    return common + list(cfg[stage])


@pytest.mark.parametrize("stage", ["sdf", "deformation", "diffusion", "diffusion_conditional"])
def test_quickstart_stages_compose(compose, stage):
    cfg = OmegaConf.load(QUICKSTART)
    stage1 = ["model.stage1.sdf=a.ckpt", "model.stage1.deformation=b.ckpt"] if stage.startswith("diffusion") else []
    train_cfg = compose("train", _stage_overrides(cfg, stage) + stage1)
    if stage == "diffusion_conditional":
        assert train_cfg.model.condition == "pointcloud" and train_cfg.run_name == "diffusion_conditional"
    if stage in ("sdf", "deformation"):
        net = hydra.utils.instantiate(train_cfg.model.net)
        if stage == "deformation":
            assert net.motion_pooling == "parts" and net.motion_encoder is None and net.time_frequencies == 4


def test_quickstart_retarget_names_are_checked():
    class Split:
        names = ["biped000_walk", "bird001_flap"]

    assert _item_index(Split(), "bird001_flap", "retarget.motion") == 1
    with pytest.raises(ValueError, match=r"retarget.motion: no item 'fish9_swim'.*biped000_walk, bird001_flap"):
        _item_index(Split(), "fish9_swim", "retarget.motion")
