"""conf/quickstart.yaml: every stage's override list composes into a valid train config (a misspelled key there would
otherwise surface only minutes into the quickstart), and the stage-1 settings build the networks they name."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from fourd.pipeline.quickstart import STAGES, _item_index, stage_overrides

QUICKSTART = Path(__file__).resolve().parents[1] / "conf" / "quickstart.yaml"
STAGE1 = ["model.stage1.sdf=a.ckpt", "model.stage1.deformation=b.ckpt"]


@pytest.mark.parametrize("stage", STAGES)
def test_quickstart_stages_compose(compose, stage):
    cfg = OmegaConf.load(QUICKSTART)
    stage1 = STAGE1 if stage.startswith("diffusion") else []
    train_cfg = compose("train", stage_overrides(cfg, stage) + stage1)
    if stage == "diffusion_conditional":
        assert train_cfg.model.condition == "pointcloud" and train_cfg.run_name == "diffusion_conditional"
    if stage in ("sdf", "deformation"):
        net = hydra.utils.instantiate(train_cfg.model.net)
        if stage == "deformation":  # the keyframe code, its width derived from its keyframes
            from fourd.nn.motion import KeyframeMotion

            assert isinstance(net.motion, KeyframeMotion) and net.latent_dim == 6 * net.motion.keyframes == 96
            assert net.motion.code_sweeps == 2 and list(net.motion.parameters()) == []


def test_quickstart_retarget_names_are_checked():
    class Split:
        names = ["biped000_walk", "bird001_flap"]

    assert _item_index(Split(), "bird001_flap", "retarget.motion") == 1
    with pytest.raises(ValueError, match=r"retarget.motion: no item 'fish9_swim'.*biped000_walk, bird001_flap"):
        _item_index(Split(), "fish9_swim", "retarget.motion")


@pytest.mark.parametrize("experiment,target", [
    ("quickstart_sdf", "fourd.systems.sdf.SDFModule"),
    ("quickstart_deformation", "fourd.systems.deformation.DeformationModule"),
    ("quickstart_diffusion", "fourd.systems.diffusion.LatentDiffusionModule"),
    ("quickstart_conditional", "fourd.systems.diffusion.LatentDiffusionModule"),
])
def test_quickstart_experiments_pick_their_model(compose, experiment, target):
    """`python train.py experiment=quickstart_<stage>` alone is the quickstart's stage (no model= needed)."""
    cfg = compose("train", [f"experiment={experiment}"] + (STAGE1 if "diffusion" in target else []))
    assert cfg.model._target_ == target
    if target.endswith(("SDFModule", "DeformationModule")):  # the shared CPU sizes, stated once
        assert cfg.model.net.plane_resolution == 32 and cfg.model.net.encoder_hidden == 32
    if target.endswith("SDFModule"):
        assert cfg.model.net.decoder_hidden == 128
    if experiment == "quickstart_conditional":  # the unconditional stage's settings, then its own
        assert cfg.model.condition == "pointcloud" and cfg.model.prior.layout == "single"
        assert cfg.model.prior.width == 128 and cfg.run_name == "diffusion_conditional"


def test_stage_overrides_names_the_stages():
    cfg = OmegaConf.load(QUICKSTART)
    assert stage_overrides(cfg, "sdf")[-1] == "experiment=quickstart_sdf"
    with pytest.raises(ValueError, match="quickstart stage must be one of"):
        stage_overrides(cfg, "sfd")


def test_stage_progress_prints_epochs_metric_and_time_left():
    from types import SimpleNamespace

    import torch

    from fourd.pipeline.quickstart import StageProgress

    lines = []
    progress = StageProgress("sdf", lines=4, write=lines.append)
    trainer = SimpleNamespace(max_epochs=8, current_epoch=0, global_step=0, callback_metrics={})
    module = SimpleNamespace(monitor="val/sdf_l1")
    progress.on_train_start(trainer, module)
    for epoch in range(8):
        trainer.current_epoch, trainer.global_step = epoch, 20 * (epoch + 1)
        trainer.callback_metrics = {"train/loss_epoch": torch.tensor(0.1 / (epoch + 1))}
        if epoch >= 3:
            trainer.callback_metrics["val/sdf_l1"] = torch.tensor(0.02)
        progress.on_train_epoch_end(trainer, module)
    assert len(lines) == 4 and lines[0].startswith("[sdf] epoch 2/8  step 40  train/loss 0.05")
    assert "val/sdf_l1" not in lines[0] and "val/sdf_l1 0.02" in lines[-1]
    assert lines[-1].startswith("[sdf] epoch 8/8") and lines[-1].endswith("~0:00 left")


def test_use_checkpoint_reads_each_stage_choice_and_refuses_bad_ones():
    from omegaconf import OmegaConf

    from fourd.pipeline.quickstart import use_checkpoints

    cfg = OmegaConf.load(QUICKSTART)
    assert use_checkpoints(cfg) == {"sdf": "last", "deformation": "best", "diffusion": "last",
                                    "diffusion_conditional": "last"}
    assert use_checkpoints(OmegaConf.create({})) == {stage: "best" for stage in STAGES}
    with pytest.raises(ValueError, match="unknown stage"):
        use_checkpoints(OmegaConf.create({"use_checkpoint": {"sdff": "last"}}))
    with pytest.raises(ValueError, match="'best' or 'last'"):
        use_checkpoints(OmegaConf.create({"use_checkpoint": {"sdf": "newest"}}))
