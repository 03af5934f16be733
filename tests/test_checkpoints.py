"""Checkpoints are data, never code (fourd.checkpoints): crafted checkpoints are refused by every loading path before
anything is built, stage-2 checkpoints carry their stage 1, and a bad ``ckpt_path`` is a one-line error that writes
nothing anywhere."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from conftest import CONF_DIR, TINY_DIFFUSION, TINY_SDF
from fourd.checkpoints import ALLOWED_TARGETS, CheckpointError, check_targets, checkpoint_file, read_checkpoint
from fourd.pipeline.commands import run_command
from fourd.stage1 import Stage1
from fourd.pipeline.training import train
from fourd.systems.diffusion import LatentDiffusionModule
from fourd.systems.sdf import SDFModule

ROOT = Path(__file__).resolve().parents[1]


def _targets(node):
    if isinstance(node, dict):
        if "_target_" in node:
            yield node["_target_"]
        for v in node.values():
            yield from _targets(v)
    elif isinstance(node, list):
        for v in node:
            yield from _targets(v)


def test_every_target_in_the_configs_is_allowed():
    """The allowlist covers what the project's own configs build, so refusing everything else costs nothing."""
    seen = set()
    for path in Path(CONF_DIR).rglob("*.yaml"):
        node = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
        if isinstance(node, dict):
            for key in ("hydra", "callbacks", "logger"):  # sweepers, callbacks, loggers: never in a checkpoint's model
                node.pop(key, None)
        seen |= set(_targets(node))
    seen = {t for t in seen if not t.startswith(("hydra", "lightning"))}  # launchers, loggers: never from files
    assert seen and seen <= ALLOWED_TARGETS, seen - ALLOWED_TARGETS


@pytest.mark.parametrize("config, where", [
    ({"_target_": "builtins.open"}, "<root>"),
    ({"net": {"_target_": "fourd.nn.shape.SDFNet", "x": [{"_target_": "os.system", "_args_": ["true"]}]}}, "net.x[0]"),
    ({"optimizer": {"_target_": "pathlib.Path.write_text", "_partial_": True}}, "optimizer"),
    ({"_target_": "fourd.nn.shape.SDFNet", "name": "${oc.env:HOME}"}, "name"),
    ({"_target_": ["torch.optim.Adam"]}, "<root>"),
])
def test_check_targets_refuses_anything_not_allowed(config, where):
    with pytest.raises(CheckpointError, match=rf"crafted\.ckpt: {__import__('re').escape(where)}"):
        check_targets(config, "crafted.ckpt")
    check_targets({"_target_": "fourd.nn.shape.SDFNet", "optimizer": {"_target_": "torch.optim.Adam",
                                                                      "_partial_": True}}, "fine.ckpt")


# ------------------------------------------------------------------------------------------------ crafted files
@pytest.fixture
def victim(tmp_path):
    """A file a crafted checkpoint tries to truncate, and a marker a crafted shell command would create."""
    target = tmp_path / "precious.txt"
    target.write_text("keep me")
    return {"target": target, "marker": tmp_path / "pwned"}


def _untouched(victim):
    assert victim["target"].read_text() == "keep me" and not victim["marker"].exists()


def _payloads(victim):
    """(name, function editing a model config in place) for each attack."""
    t, m = str(victim["target"]), str(victim["marker"])
    return [
        ("open", lambda model: model.update({"_target_": "builtins.open", "_args_": [t, "w"]})),
        ("system", lambda model: (model.get("net") or model["prior"]).update({"_target_": "os.system", "_args_": [f"touch {m}"]})),
        ("write_text", lambda model: model.update({"optimizer": {"_target_": "pathlib.Path.write_text",
                                                                 "_partial_": True, "self": t, "data": "x"}})),
        ("savetxt", lambda model: (model.get("net") or model["prior"]).update({"_target_": "numpy.savetxt", "fname": t, "X": [[1.0]]})),
    ]


def _craft(src, dst, edit, section="model"):
    ckpt = torch.load(src, weights_only=True)
    if section == "model":
        edit(ckpt["fourd_config"]["model"])
    else:  # the embedded stage-1 SDF network config of a stage-2 checkpoint
        net = ckpt["stage1"]["sdf"]["config"]
        holder = {"net": net}
        edit(holder)
        ckpt["stage1"]["sdf"]["config"] = {**net, **{k: v for k, v in holder.items() if k != "net"}}
    torch.save(ckpt, dst)
    return dst


def test_crafted_checkpoints_are_refused_by_every_loading_path(tiny_checkpoints, victim, tmp_path, compose):
    data = [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]
    for name, edit in _payloads(victim):
        sdf = _craft(tiny_checkpoints["sdf"], tmp_path / f"sdf_{name}.ckpt", edit)
        dfm = _craft(tiny_checkpoints["deformation"], tmp_path / f"dfm_{name}.ckpt", edit)
        diff = _craft(tiny_checkpoints["diffusion"], tmp_path / f"diff_{name}.ckpt", edit)
        diff_s1 = _craft(tiny_checkpoints["diffusion"], tmp_path / f"diffs1_{name}.ckpt", edit, section="stage1")
        attempts = [
            lambda: SDFModule.load_from_checkpoint(sdf),
            lambda: Stage1.from_checkpoints(sdf, tiny_checkpoints["deformation"]),
            lambda: Stage1.from_checkpoints(tiny_checkpoints["sdf"], dfm),
            lambda: LatentDiffusionModule.load_from_checkpoint(diff),
            lambda: LatentDiffusionModule.load_from_checkpoint(diff_s1),
            lambda: run_command(compose("evaluate", ["command=sample", f"command.checkpoint={diff}"]), tmp_path / "s"),
            lambda: run_command(compose("evaluate", ["command=sample", f"command.checkpoint={diff_s1}"]), tmp_path / "s"),
            lambda: run_command(compose("evaluate", data + ["command=encode", f"command.sdf={sdf}",
                                                            f"command.deformation={tiny_checkpoints['deformation']}"]),
                                tmp_path / "e"),
            lambda: run_command(compose("evaluate", data + ["command=retarget", f"command.deformation={dfm}",
                                                            "command.shape=x", "command.motion=y"]), tmp_path / "r"),
            lambda: run_command(compose("evaluate", data + ["command=completion", f"command.sdf={sdf}",
                                                            f"command.deformation={dfm}"]), tmp_path / "c"),
            lambda: train(compose("train", tiny_checkpoints["base"] + ["model=diffusion"] + TINY_DIFFUSION + [
                f"model.stage1.sdf={sdf}", f"model.stage1.deformation={tiny_checkpoints['deformation']}"]),
                tmp_path / "d"),
            lambda: train(compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF + [f"ckpt_path={sdf}"]),
                          tmp_path / "resume"),
        ]
        for i, attempt in enumerate(attempts):
            with pytest.raises(CheckpointError, match="allowlist") as err:
                attempt()
            assert "\n" not in str(err.value) and ".ckpt" in str(err.value), (name, i, str(err.value))
            _untouched(victim)
    assert not (tmp_path / "d").exists() and not (tmp_path / "resume").exists()  # nothing written before the check


# ------------------------------------------------------------------------------------------------ bad ckpt_path
def _bad_files(tiny_checkpoints, tmp_path):
    good = Path(tiny_checkpoints["sdf"])
    weightless = torch.load(good, weights_only=True)
    weightless["state_dict"] = {}
    torch.save(weightless, tmp_path / "weightless.ckpt")
    inference_only = torch.load(good, weights_only=True)
    del inference_only["optimizer_states"]
    torch.save(inference_only, tmp_path / "no_optimizer.ckpt")
    (tmp_path / "empty.ckpt").write_bytes(b"")
    (tmp_path / "garbage.ckpt").write_bytes(os.urandom(2048))
    (tmp_path / "truncated.ckpt").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    return {
        "empty.ckpt": "empty file", "garbage.ckpt": "not a readable checkpoint",
        "truncated.ckpt": "not a readable checkpoint", "weightless.ckpt": "holds no weights",
        "no_optimizer.ckpt": "not a training state", str(tiny_checkpoints["deformation"]): "expected a SDFModule",
    }


def _tree(root: Path):
    return sorted((str(p.relative_to(root)), p.stat().st_size) for p in root.rglob("*") if p.is_file())


def test_bad_ckpt_path_is_one_line_naming_the_file_and_writes_nothing(tiny_checkpoints, tmp_path, compose):
    base = tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF
    other_run = Path(tiny_checkpoints["deformation"]).parents[1]
    before = _tree(other_run)
    for name, problem in _bad_files(tiny_checkpoints, tmp_path).items():
        path = name if os.sep in name else str(tmp_path / name)
        with pytest.raises(CheckpointError) as err:
            train(compose("train", base + [f"ckpt_path={path}"]), tmp_path / f"run_{Path(name).stem}")
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(path) and problem in msg, msg
        assert not (tmp_path / f"run_{Path(name).stem}").exists()
    assert _tree(other_run) == before  # a resume from another model's checkpoint wrote nothing into its run folder
    # weights of another network size: named, before any file is written
    with pytest.raises(CheckpointError, match="do not fit the network"):
        train(compose("train", base + ["model.net.decoder_hidden=48", f"ckpt_path={tiny_checkpoints['sdf']}"]),
              tmp_path / "run_size")
    assert not (tmp_path / "run_size").exists()


def test_train_py_bad_ckpt_path_exits_with_one_line(tmp_path):
    (tmp_path / "junk.ckpt").write_bytes(b"junk")
    proc = subprocess.run([sys.executable, "train.py", "model=sdf", f"ckpt_path={tmp_path / 'junk.ckpt'}",
                           f"output_dir={tmp_path / 'out'}", "hydra.run.dir=" + str(tmp_path / "hydra")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 1
    errors = [line for line in proc.stderr.splitlines() + proc.stdout.splitlines() if "junk.ckpt" in line]
    assert len(errors) == 1 and "not a readable checkpoint" in errors[0], proc.stderr[-2000:]
    assert "Traceback" not in proc.stderr


def test_a_folder_with_several_best_checkpoints_is_ambiguous(tiny_checkpoints, tmp_path):
    ck = tmp_path / "run" / "checkpoints"
    ck.mkdir(parents=True)
    for name in ("best-0001.ckpt", "best-0002.ckpt", "last.ckpt"):
        shutil.copy(tiny_checkpoints["sdf"], ck / name)
    with pytest.raises(CheckpointError, match="2 best checkpoints"):
        checkpoint_file(tmp_path / "run")
    assert checkpoint_file(tmp_path / "run", prefer="last") == ck / "last.ckpt"
    (ck / "best-0002.ckpt").unlink()
    assert checkpoint_file(tmp_path / "run") == ck / "best-0001.ckpt"


# ------------------------------------------------------------------------------------------------ self-contained
def test_stage2_decodes_the_same_after_its_stage1_run_is_resumed(tiny_checkpoints, tmp_path, compose):
    """The stage-2 checkpoint embeds the stage-1 weights: resuming (changing) the SDF run afterwards changes nothing."""
    sdf_run = tmp_path / "sdf"
    (sdf_run / "checkpoints").mkdir(parents=True)
    sdf_file = sdf_run / "checkpoints" / "last.ckpt"
    shutil.copy(tiny_checkpoints["sdf"], sdf_file)
    stage1 = [f"model.stage1.sdf={sdf_file}", f"model.stage1.deformation={tiny_checkpoints['deformation']}"]
    diffusion = train(compose("train", tiny_checkpoints["base"] + ["model=diffusion"] + TINY_DIFFUSION + stage1),
                      tmp_path / "diffusion")["last"]
    ckpt = read_checkpoint(diffusion)
    assert ckpt["stage1"]["sdf"]["path"] == str(sdf_file) and len(ckpt["stage1"]["sdf"]["sha256"]) == 64
    assert any(k.startswith("stage1.sdf.") for k in ckpt["state_dict"])

    def decoded():
        module = LatentDiffusionModule.load_from_checkpoint(diffusion)
        z = module.sample(2, seed=5)
        shape, _ = module.split_latent(z)
        grid = torch.rand(1, 500, 3, generator=torch.Generator().manual_seed(0)) - 0.5
        return z, module.stage1.sdf.sdf_from_latent(shape[:1], grid)

    z0, field0 = decoded()
    # resume the SDF run for another epoch: its last.ckpt now holds other weights
    train(compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF
                  + ["trainer.max_epochs=2", f"ckpt_path={sdf_file}"]), sdf_run)
    changed = SDFModule.load_from_checkpoint(sdf_file).net.state_dict()
    embedded = LatentDiffusionModule.load_from_checkpoint(diffusion).stage1.sdf.state_dict()
    assert any(not torch.equal(changed[k], embedded[k]) for k in changed)
    z1, field1 = decoded()
    assert torch.equal(z0, z1) and torch.equal(field0, field1)
    # and it needs no stage-1 file at all
    shutil.rmtree(sdf_run)
    z2, field2 = decoded()
    assert torch.equal(z0, z2) and torch.equal(field0, field2)


def test_lightning_load_from_checkpoint_restores_each_system(tiny_checkpoints):
    from fourd.systems.deformation import DeformationModule

    for cls, key in ((SDFModule, "sdf"), (DeformationModule, "deformation"), (LatentDiffusionModule, "diffusion")):
        module = cls.load_from_checkpoint(tiny_checkpoints[key])
        saved = torch.load(tiny_checkpoints[key], weights_only=True)
        assert type(module) is cls and module.hparams["_target_"] == saved["hyper_parameters"]["_target_"]
        state = module.state_dict()
        assert all(torch.equal(state[k], v) for k, v in saved["state_dict"].items())
    module = LatentDiffusionModule.load_from_checkpoint(tiny_checkpoints["diffusion"])
    assert module.latent_dim == module.prior.latent_dim == 16 + 4 * 8  # the layout read from the stage-1 networks


def test_systems_and_data_import_neither_io_nor_eval():
    """Pictures and mesh metrics are callbacks (fourd.callbacks): the LightningModules and
    the datamodule only wire networks, losses and data."""
    code = ("import sys, fourd.systems.sdf, fourd.systems.deformation, fourd.systems.diffusion, fourd.data.datamodule;"
            "print(sorted(m for m in sys.modules if m.startswith(('fourd.io', 'fourd.eval'))))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_callbacks_draw_only_when_due():
    from types import SimpleNamespace

    from fourd.callbacks.drawing import drawing_epoch

    def trainer(epoch, sanity=False, fast=False):
        return SimpleNamespace(current_epoch=epoch, sanity_checking=sanity, fast_dev_run=fast)

    assert drawing_epoch(trainer(50), 25) and not drawing_epoch(trainer(51), 25)
    assert not drawing_epoch(trainer(50), 0) and not drawing_epoch(trainer(0, sanity=True), 1)
    assert drawing_epoch(trainer(3, fast=True), 25)


# ------------------------------------------------------------------------------- Lightning's loading arguments
@pytest.mark.parametrize("where", ["cpu", "torch.device", "dict", "callable", "none"])
def test_load_from_checkpoint_takes_every_map_location(tiny_checkpoints, where):
    location = {"cpu": "cpu", "torch.device": torch.device("cpu"), "dict": {"cuda:0": "cpu"},
                "callable": lambda storage, loc: storage, "none": None}[where]
    module = SDFModule.load_from_checkpoint(tiny_checkpoints["sdf"], map_location=location)
    assert all(p.device.type == "cpu" for p in module.parameters()) and not module.training


def test_load_from_checkpoint_overrides_are_applied_and_checked(tiny_checkpoints, tmp_path):
    sdf = tiny_checkpoints["sdf"]
    module = SDFModule.load_from_checkpoint(sdf, sign_weight=0.25, optimizer={"lr": 1.0})
    assert module.sign_weight == 0.25 and module.hparams["optimizer"]["lr"] == 1.0
    assert SDFModule.load_from_checkpoint(sdf).sign_weight == 0.0  # the stored config is untouched
    with pytest.raises(ValueError, match="lr: not a key of the stored model config"):
        SDFModule.load_from_checkpoint(sdf, lr=1.0)
    with pytest.raises(ValueError, match="net.decoder_hiden: not a key"):
        SDFModule.load_from_checkpoint(sdf, net={"decoder_hiden": 64})
    with pytest.raises(ValueError, match="net.decoder_hidden"):
        SDFModule.load_from_checkpoint(sdf, net={"decoder_hidden": -1})
    with pytest.raises(CheckpointError, match="_target_"):
        SDFModule.load_from_checkpoint(sdf, net={"_target_": "os.system"})
    with pytest.raises(ValueError, match="sign_weight: a object is not a config value"):
        SDFModule.load_from_checkpoint(sdf, sign_weight=object())
    # a network of other sizes does not fit the stored weights: refused, naming the file
    with pytest.raises(CheckpointError, match="weights do not match"):
        SDFModule.load_from_checkpoint(sdf, net={"decoder_hidden": 48})


def test_load_from_checkpoint_strict_and_hparams_file(tiny_checkpoints, tmp_path):
    sdf = tiny_checkpoints["sdf"]
    saved = torch.load(sdf, weights_only=True)
    saved["state_dict"]["extra.weight"] = torch.zeros(1)
    extra = tmp_path / "extra.ckpt"
    torch.save(saved, extra)
    with pytest.raises(CheckpointError, match="weights do not match"):
        SDFModule.load_from_checkpoint(extra)
    assert isinstance(SDFModule.load_from_checkpoint(extra, strict=False), SDFModule)
    overrides = tmp_path / "overrides.yaml"
    overrides.write_text("sign_weight: 0.5\n")
    assert SDFModule.load_from_checkpoint(sdf, hparams_file=overrides).sign_weight == 0.5
    assert SDFModule.load_from_checkpoint(sdf, hparams_file=overrides, sign_weight=0.1).sign_weight == 0.1
    flat = tmp_path / "hparams.yaml"
    flat.write_text("model.sign_weight: 0.5\n")
    with pytest.raises(ValueError, match="hparams_file=.*flattened keys"):
        SDFModule.load_from_checkpoint(sdf, hparams_file=flat)
    with pytest.raises(ValueError, match="hparams_file=.*no such file"):
        SDFModule.load_from_checkpoint(sdf, hparams_file=tmp_path / "missing.yaml")
    with pytest.raises(ValueError, match="weights_only=False"):
        SDFModule.load_from_checkpoint(sdf, weights_only=False)
