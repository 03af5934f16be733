"""Checkpoints written in fourd's earlier layout, read in today's.

Earlier stage-1 checkpoints store a `DeformationNet` whose motion code was a ``motion_code`` switch among its own
settings, with its modules at the top of the state dict (``skin_encoder.``, ``classifier.``, ``motion_encoder.``,
``gru.``, ``transform_decoder.``), and options that fourd no longer has. `upgrade_checkpoint` rewrites such a
checkpoint, in memory, into today's layout: the motion code as its own config node (``motion``, conf/motion/) and
the weights under ``skinning_predictor.`` and ``motion.``. A removed option is dropped where it changes nothing a
loaded network computes (its value was the default, or it only shaped the initial weights, or it scheduled
training); at any other value the checkpoint is refused with a `CheckpointError` naming the file and the option.
A checkpoint already in today's layout is returned as it is.
"""

from __future__ import annotations

import copy
from typing import Any, Dict, Optional

from fourd.config import CheckpointError

__all__ = ["upgrade_checkpoint", "upgrade_net"]

DEFORMATION_NET = "fourd.nn.deformation.DeformationNet"
SDF_NET = "fourd.nn.shape.SDFNet"
LEARNED_MOTION = "fourd.nn.motion.learned.LearnedMotion"
KEYFRAME_MOTION = "fourd.nn.motion.keyframes.KeyframeMotion"

#: earlier DeformationNet settings that stay DeformationNet's
_DEFORMATION_KEEP = ("_target_", "num_parts", "plane_channels", "plane_resolution", "encoder_hidden", "encoder_blocks",
                     "encoder_unet", "unet_depth", "unet_base_channels", "encoder_reduce", "classifier_hidden",
                     "classifier_activation", "skinning", "skinning_temperature", "bounds", "padding")
#: earlier DeformationNet settings of the learned code -> LearnedMotion's names
_LEARNED_KEYS = {"latent_dim": "latent_dim", "gru_layers": "gru_layers", "motion_center_input": "center_input",
                 "decoder_layers": "decoder_layers", "decoder_hidden": "decoder_hidden",
                 "decoder_activation": "decoder_activation", "init_scale": "init_scale"}
#: any value of a removed option is dropped: it never changed what a trained network computes (an initialisation, a
#: schedule now configured elsewhere), or it mattered only beside another removed option refused at its own value
ANY = object()
#: removed options and the value at which they changed nothing
_DEFORMATION_REMOVED = {"skinning_prior": "none", "motion_encoder": "gru", "motion_pooling": "centers",
                        "motion_planes": True, "time_frequencies": 0, "part_features": ANY, "motion_frames": ANY,
                        "motion_hidden": ANY, "kmeans_iters": ANY, "decoder_init": ANY}
_SDF_REMOVED = {"ae_init": ANY, "decoder_init": ANY}
_SYSTEM_REMOVED = {
    "fourd.systems.sdf.SDFModule": {"clamp": None, "eikonal_weight": 0.0, "augment_mirror": 0.0, "augment_yaw": 0.0,
                                    "shape_frames": "first", "bypass_share": ANY, "bypass_epochs": ANY},
    "fourd.systems.deformation.DeformationModule": {"part_rigid_weight": 0.0, "item_scale": "none",
                                                    "item_scale_floor": ANY, "augment_yaw": 0.0},
}
#: earlier state-dict prefixes of DeformationNet's modules -> today's
_DEFORMATION_WEIGHTS = {"skin_encoder.": "skinning_predictor.encoder.", "classifier.": "skinning_predictor.classifier.",
                        "motion_encoder.": "motion.encoder.", "gru.": "motion.gru.", "transform_decoder.": "motion.decoder."}


def _drop_removed(config: Dict[str, Any], removed: Dict[str, Any], source: str, where: str) -> None:
    """Delete the removed options from ``config`` in place; a CheckpointError for one set to a value that mattered."""
    for key, harmless in removed.items():
        if key not in config:
            continue
        value = config.pop(key)
        if harmless is ANY or value == harmless:
            continue
        raise CheckpointError(f"{source}: its {where}{key}={value!r} is an option fourd no longer has; "
                              "retrain without it")


def _is_earlier_deformation(net: Dict[str, Any]) -> bool:
    return net.get("_target_") == DEFORMATION_NET and "motion" not in net


def upgrade_net(net: Dict[str, Any], source: str, where: str = "model.net.") -> Dict[str, Any]:
    """A stored network config (SDFNet or DeformationNet) in today's layout (a copy; others returned as they are)."""
    if net.get("_target_") == SDF_NET:
        net = copy.deepcopy(net)
        _drop_removed(net, _SDF_REMOVED, source, where)
        return net
    if not _is_earlier_deformation(net):
        return net
    old = copy.deepcopy(net)
    _drop_removed(old, _DEFORMATION_REMOVED, source, where)
    code = old.pop("motion_code", "learned")
    keyframes, sweeps = int(old.pop("keyframes", 16)), int(old.pop("code_sweeps", 0))
    new = {k: old.pop(k) for k in _DEFORMATION_KEEP if k in old}
    learned = {name: old.pop(key) for key, name in _LEARNED_KEYS.items() if key in old}
    if code == "learned":
        new["motion"] = {"_target_": LEARNED_MOTION, "_partial_": True, **learned}
    elif code == "rigid_keyframes":
        width = learned.get("latent_dim", 6 * keyframes)
        if width != 6 * keyframes:
            raise CheckpointError(f"{source}: its {where}latent_dim={width} is not 6 * keyframes = {6 * keyframes}")
        new["motion"] = {"_target_": KEYFRAME_MOTION, "keyframes": keyframes, "code_sweeps": sweeps}
    else:
        raise CheckpointError(f"{source}: its {where}motion_code={code!r} is not a motion code fourd knows")
    if old:
        raise CheckpointError(f"{source}: its {where}{sorted(old)[0]} is a setting fourd does not know")
    return new


def _upgrade_weights(state: Dict[str, Any], prefix: str) -> Dict[str, Any]:
    """``state`` with an earlier DeformationNet's weights under ``prefix`` renamed to today's modules."""
    out = {}
    for key, value in state.items():
        if key.startswith(prefix):
            rest = key[len(prefix):]
            for old, new in _DEFORMATION_WEIGHTS.items():
                if rest.startswith(old):
                    key = prefix + new + rest[len(old):]
                    break
        out[key] = value
    return out


def upgrade_checkpoint(ckpt: Dict[str, Any], source: str) -> Dict[str, Any]:
    """A read fourd checkpoint (`fourd.checkpoints.read_checkpoint`) in today's layout: a stage-1 system's model and
    network config and weights, or a stage-2 checkpoint's embedded stage-1 configs and weights. A shallow copy when
    anything changed; ``ckpt`` itself (unmodified) when it is in today's layout already."""
    config = ckpt["fourd_config"]
    model = config["model"]
    state = ckpt["state_dict"]
    new_model: Optional[Dict[str, Any]] = None
    stage1 = ckpt.get("stage1")
    if model.get("_target_") in _SYSTEM_REMOVED:
        new_model = copy.deepcopy(model)
        _drop_removed(new_model, _SYSTEM_REMOVED[model["_target_"]], source, "model.")
        net = new_model.get("net")
        if isinstance(net, dict):
            if _is_earlier_deformation(net):
                state = _upgrade_weights(state, "net.")
            new_model["net"] = upgrade_net(net, source)
    elif isinstance(stage1, dict):
        stage1 = copy.deepcopy(stage1)
        for key, entry in stage1.items():
            if isinstance(entry, dict) and isinstance(entry.get("config"), dict):
                if _is_earlier_deformation(entry["config"]):
                    state = _upgrade_weights(state, f"stage1.{key}.")
                entry["config"] = upgrade_net(entry["config"], source, f"stage1.{key}.config.")
    if new_model == model:
        new_model = None
    if stage1 == ckpt.get("stage1"):
        stage1 = ckpt.get("stage1")
    if new_model is None and stage1 is ckpt.get("stage1") and state is ckpt["state_dict"]:
        return ckpt  # today's layout
    out = dict(ckpt)
    out["state_dict"] = state
    if new_model is not None:
        out["fourd_config"] = {**config, "model": new_model}
    if stage1 is not None:
        out["stage1"] = stage1
    return out
