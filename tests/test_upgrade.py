"""Checkpoints in fourd's earlier layout (`fourd.upgrade`): the stage-1 and stage-2 checkpoints of the tiny stages,
rewritten as the earlier code stored them (the motion code as a ``motion_code`` switch among DeformationNet's
settings, its modules at the top of the state dict, the options since removed at their defaults), load into the same
networks and give the same outputs; a removed option that changed what the network computes is refused."""

from __future__ import annotations

import copy

import pytest
import torch

from fourd.checkpoints import CheckpointError
from fourd.stage1 import Stage1
from fourd.systems.base import BaseModule
from fourd.upgrade import upgrade_checkpoint

#: today's weight prefixes of DeformationNet's modules -> the earlier ones
EARLIER_WEIGHTS = {"skinning_predictor.encoder.": "skin_encoder.", "skinning_predictor.classifier.": "classifier.",
                   "motion.encoder.": "motion_encoder.", "motion.gru.": "gru.", "motion.decoder.": "transform_decoder."}


def earlier_net(net: dict) -> dict:
    """A DeformationNet or SDFNet config as the earlier code stored it (every setting written out)."""
    if net["_target_"] == "fourd.nn.shape.SDFNet":
        return {**net, "ae_init": "default", "decoder_init": "default"}
    net = dict(net)
    motion = net.pop("motion")
    old = {**net, "keyframes": 16, "code_sweeps": 0, "gru_layers": 1, "motion_encoder": "gru", "motion_frames": 16,
           "motion_hidden": [256, 256], "decoder_layers": 9, "decoder_hidden": 512, "decoder_init": "default",
           "skinning_prior": "none", "kmeans_iters": 10, "motion_pooling": "centers", "part_features": "moments",
           "motion_planes": True, "time_frequencies": 0}
    if motion["_target_"].endswith("KeyframeMotion"):
        old.update(motion_code="rigid_keyframes", keyframes=motion["keyframes"], code_sweeps=motion["code_sweeps"],
                   latent_dim=6 * motion["keyframes"])
    else:
        old.update(motion_code="learned", latent_dim=motion["latent_dim"], gru_layers=motion["gru_layers"],
                   decoder_layers=motion["decoder_layers"], decoder_hidden=motion["decoder_hidden"])
        if not motion.get("center_input", True):
            old["motion_center_input"] = False
    return old


def earlier_weights(state: dict, prefix: str) -> dict:
    out = {}
    for key, value in state.items():
        for new, old in EARLIER_WEIGHTS.items():
            if key.startswith(prefix + new):
                key = prefix + old + key[len(prefix + new):]
                break
        out[key] = value
    return out


def earlier_checkpoint(path, out):
    """The checkpoint at ``path`` rewritten into the earlier layout, saved at ``out``."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    model = ckpt["fourd_config"]["model"]
    if model["_target_"].endswith("SDFModule"):
        model.update(clamp=None, eikonal_weight=0.0, augment_mirror=0.0, augment_yaw=0.0, shape_frames="first",
                     bypass_share=0.5, bypass_epochs=6)
    if model["_target_"].endswith("DeformationModule"):
        model.update(part_rigid_weight=0.0, item_scale="none", item_scale_floor=0.005, augment_yaw=0.0)
    if "net" in model:
        ckpt["state_dict"] = earlier_weights(ckpt["state_dict"], "net.")
        model["net"] = earlier_net(model["net"])
        ckpt["hyper_parameters"] = copy.deepcopy(model)
    for key, entry in (ckpt.get("stage1") or {}).items():
        ckpt["state_dict"] = earlier_weights(ckpt["state_dict"], f"stage1.{key}.")
        entry["config"] = earlier_net(entry["config"])
    torch.save(ckpt, out)
    return out


def test_earlier_stage1_checkpoints_load_into_the_same_networks(tiny_checkpoints, tmp_path):
    sdf = earlier_checkpoint(tiny_checkpoints["sdf"], tmp_path / "sdf.ckpt")
    dfm = earlier_checkpoint(tiny_checkpoints["deformation"], tmp_path / "deformation.ckpt")
    assert any(k.startswith("net.skin_encoder.") for k in torch.load(dfm, weights_only=True)["state_dict"])
    now = Stage1.from_checkpoints(tiny_checkpoints["sdf"], tiny_checkpoints["deformation"])
    then = Stage1.from_checkpoints(sdf, dfm)
    assert then.sources["deformation"]["config"]["motion"]["_target_"].endswith("LearnedMotion")
    for a, b in zip(now.state_dict().items(), then.state_dict().items()):
        assert a[0] == b[0] and torch.equal(a[1], b[1])
    v = torch.rand(1, 3, 40, 3, generator=torch.Generator().manual_seed(0)) - 0.5
    for x, y in zip(now.encode(v), then.encode(v)):
        assert torch.equal(x, y)
    module = BaseModule.load_from_checkpoint(dfm)  # the whole training system too
    assert "part_rigid_weight" not in module.hparams and module.net.latent_dim == now.deformation.latent_dim


def test_checkpoints_of_todays_layout_are_returned_as_they_are(tiny_checkpoints):
    from fourd.checkpoints import read_checkpoint

    for key in ("sdf", "deformation", "diffusion"):
        ckpt = read_checkpoint(tiny_checkpoints[key])
        assert upgrade_checkpoint(ckpt, "x") is ckpt


def test_earlier_stage2_checkpoint_samples_the_same(tiny_checkpoints, tmp_path):
    old = earlier_checkpoint(tiny_checkpoints["diffusion"], tmp_path / "diffusion.ckpt")
    stored = torch.load(old, weights_only=True)["stage1"]["deformation"]["config"]
    assert stored["motion_code"] == "learned" and "motion" not in stored
    now = BaseModule.load_from_checkpoint(tiny_checkpoints["diffusion"])
    then = BaseModule.load_from_checkpoint(old)
    assert torch.equal(now.sample(2, seed=3), then.sample(2, seed=3))
    assert then.stage1.stored()["deformation"]["config"]["motion"]["_target_"].endswith("LearnedMotion")


def test_keyframe_code_of_the_earlier_layout():
    net = {"_target_": "fourd.nn.deformation.DeformationNet", "num_parts": 4, "latent_dim": 24,
           "motion_code": "rigid_keyframes", "keyframes": 4, "code_sweeps": 2, "gru_layers": 1,
           "decoder_layers": 9, "skinning_temperature": 0.5}
    ckpt = {"fourd_config": {"model": {"_target_": "fourd.systems.deformation.DeformationModule", "net": net,
                                       "augment_mirror": 0.5}},
            "state_dict": {"net.classifier.0.weight": torch.zeros(1)}}
    out = upgrade_checkpoint(ckpt, "old.ckpt")
    new = out["fourd_config"]["model"]["net"]
    assert new["motion"] == {"_target_": "fourd.nn.motion.keyframes.KeyframeMotion", "keyframes": 4, "code_sweeps": 2}
    assert "latent_dim" not in new and "gru_layers" not in new and new["skinning_temperature"] == 0.5
    assert list(out["state_dict"]) == ["net.skinning_predictor.classifier.0.weight"]
    assert ckpt["fourd_config"]["model"]["net"] is net and "motion" not in net  # the read checkpoint is untouched
    assert out["fourd_config"]["model"]["augment_mirror"] == 0.5  # an option that stays
    assert upgrade_checkpoint(out, "new.ckpt") is out  # today's layout: returned as it is


@pytest.mark.parametrize("where,key,value", [
    ("net", "motion_pooling", "parts"), ("net", "skinning_prior", "kmeans"), ("net", "time_frequencies", 3),
    ("net", "motion_encoder", "mlp"), ("net", "motion_code", "fixed"), ("model", "item_scale", "articulation"),
    ("model", "part_rigid_weight", 0.1), ("model", "augment_yaw", 15.0), ("sdf", "clamp", 0.1),
    ("sdf", "shape_frames", "all"), ("sdf", "eikonal_weight", 0.1),
])
def test_a_removed_option_that_mattered_is_refused_by_name(where, key, value):
    net = {"_target_": "fourd.nn.deformation.DeformationNet", "num_parts": 4, "latent_dim": 8}
    model = {"_target_": "fourd.systems.deformation.DeformationModule", "net": net}
    if where == "sdf":
        model = {"_target_": "fourd.systems.sdf.SDFModule", "net": {"_target_": "fourd.nn.shape.SDFNet"}}
    (net if where == "net" else model)[key] = value
    ckpt = {"fourd_config": {"model": model}, "state_dict": {"net.x": torch.zeros(1)}}
    with pytest.raises(CheckpointError, match=rf"^runs/old\.ckpt: .*{key}={value!r}"):
        upgrade_checkpoint(ckpt, "runs/old.ckpt")


def test_options_that_never_changed_a_trained_network_are_dropped_at_any_value():
    net = {"_target_": "fourd.nn.shape.SDFNet", "ae_init": "kaiming", "decoder_init": "kaiming", "latent_dim": 8}
    model = {"_target_": "fourd.systems.sdf.SDFModule", "net": net, "bypass_share": 0.5, "bypass_epochs": 60}
    out = upgrade_checkpoint({"fourd_config": {"model": model}, "state_dict": {}}, "old.ckpt")["fourd_config"]
    assert out["model"] == {"_target_": "fourd.systems.sdf.SDFModule",
                            "net": {"_target_": "fourd.nn.shape.SDFNet", "latent_dim": 8}}
