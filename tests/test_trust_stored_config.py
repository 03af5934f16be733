"""A stored config is data too: every section a command reads (dataset, sampler, network sizes) is checked before
anything is built, read or written, and a checkpoint's size is checked before it is read.

Kinds: the environment-variable payload (leaks nothing anywhere), folders a stored dataset names (never read or
written), sizes that would exhaust memory or time (refused before allocation), configs that do not build (one
line naming the file), the unpacked-size cap.
"""

from __future__ import annotations

import io
import os
import uuid
import zipfile
from pathlib import Path

import pytest
import torch

from fourd.checkpoints import CheckpointError, read_checkpoint, set_checkpoint_limit
from fourd.pipeline.cli import run_entry
from fourd.pipeline.commands import run_command
from fourd.stage1 import Stage1
from fourd.systems.diffusion import LatentDiffusionModule
from fourd.systems.sdf import SDFModule


def _craft(src, dst: Path, edit) -> Path:
    ckpt = torch.load(src, weights_only=True)
    edit(ckpt)
    torch.save(ckpt, dst)
    return dst


def _data(tiny_checkpoints):
    return [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]


def _everything_under(root: Path):
    """(paths, text of every file) under ``root``."""
    paths, texts = [], []
    for p in root.rglob("*"):
        paths.append(str(p))
        if p.is_file():
            texts.append(p.read_bytes().decode("latin-1"))
    return paths, texts


def _one_line_exit(function, capsys):
    """Run ``function`` through the entry points' error path: (exit status, stderr)."""
    with pytest.raises(SystemExit) as exit_info:
        run_entry(function)
    err = capsys.readouterr().err
    return exit_info.value.code, err


# ------------------------------------------------------------------------------------------------ env-var payload
def test_env_var_payload_in_a_stored_dataset_leaks_nothing(tiny_checkpoints, compose, tmp_path, monkeypatch,
                                                          capsys, caplog):
    """``${oc.env:SECRET}`` in a stored dataset's cache_dir / data_dir / split lists, through every command that reads
    a stored dataset: refused before anything is resolved; the secret is in no folder or file name, no file, no log
    line and no output line."""
    secret = f"s3cr3t-{uuid.uuid4().hex}"
    monkeypatch.setenv("FOURD_TEST_SECRET", secret)
    payload = "${oc.env:FOURD_TEST_SECRET}"

    def poison(ckpt):
        ds = ckpt["fourd_config"]["dataset"]
        ds["cache_dir"] = f"{tmp_path}/{payload}"
        ds["data_dir"] = payload
        ds["split"]["lists"] = f"/{payload}"
        for section in (ckpt.get("stage1") or {}).values():
            section["dataset"] = dict(ds)

    work = tmp_path / "work"
    work.mkdir()
    diff = _craft(tiny_checkpoints["diffusion"], work / "diff.ckpt", poison)
    cond = _craft(tiny_checkpoints["diffusion_conditional"], work / "cond.ckpt", poison)
    dfm = _craft(tiny_checkpoints["deformation"], work / "dfm.ckpt", poison)
    data = _data(tiny_checkpoints)
    commands = {
        "generation_metrics": ["command=generation_metrics", f"command.checkpoint={diff}", "command.progress=false"],
        "sample": ["command=sample", f"command.checkpoint={cond}", "command.condition=test_split",
                   "command.dataset_source=checkpoint"],
        "retarget": ["command=retarget", f"command.deformation={dfm}", "command.shape=sphere00_move0",
                     "command.motion=box00_move1", "command.dataset_source=checkpoint"],
    }
    caplog.set_level("DEBUG")
    for name, overrides in commands.items():
        cfg = compose("evaluate", data + overrides + [f"output_dir={tmp_path / 'out'}"])
        code, err = _one_line_exit(lambda: run_command(cfg, tmp_path / "runs" / name), capsys)
        assert code == 1 and "interpolation" in err and err.count("\n") == 1, (name, err)
        assert not (tmp_path / "runs" / name).exists()
    paths, texts = _everything_under(tmp_path)
    assert not any(secret in p for p in paths) and not any(secret in t for t in texts)
    assert secret not in caplog.text and secret not in capsys.readouterr().out


def test_env_var_payload_through_evaluate_py_leaves_no_folder(tiny_checkpoints, tmp_path):
    """The same payload through the real entry point: one line, exit 1, and the run folder Hydra made is gone."""
    import subprocess
    import sys

    from conftest import REPO

    secret = f"s3cr3t-{uuid.uuid4().hex}"
    diff = _craft(tiny_checkpoints["diffusion"], tmp_path / "diff.ckpt",
                  lambda c: c["fourd_config"]["dataset"].update(cache_dir="${oc.env:FOURD_TEST_SECRET}"))
    res = subprocess.run([sys.executable, "evaluate.py", "command=generation_metrics", f"command.checkpoint={diff}",
                          f"output_dir={tmp_path / 'out'}", *_data(tiny_checkpoints)], cwd=REPO, capture_output=True,
                         text=True, timeout=600, env={**os.environ, "FOURD_TEST_SECRET": secret,
                                                      "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"})
    lines = [line for line in res.stderr.splitlines() if "error" in line.lower()]
    assert res.returncode == 1 and len(lines) == 1 and str(diff) in lines[0], res.stderr[-2000:]
    assert secret not in res.stderr + res.stdout
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").rglob("*"))
    paths, texts = _everything_under(tmp_path)
    assert not any(secret in p for p in paths) and not any(secret in t for t in texts)


# ------------------------------------------------------------------------------------------------ stored folders
def test_a_stored_dataset_names_no_folder_to_read_or_write(tiny_checkpoints, compose, tmp_path):
    """A stored dataset's data_dir, cache_dir and generate settings are not used: the checkpoint's items come from
    this run's cache (the command works), and nothing appears where the file pointed."""
    elsewhere = tmp_path / "elsewhere"

    def redirect(ckpt):
        ds = ckpt["fourd_config"]["dataset"]
        ds.update(cache_dir=str(elsewhere / "cache"), data_dir=str(elsewhere / "data"),
                  generate={"preset": "quickstart", "seed": 0, "animals": True, "humans": False, "overrides": {}})

    diff = _craft(tiny_checkpoints["diffusion"], tmp_path / "diff.ckpt", redirect)
    cfg = compose("evaluate", _data(tiny_checkpoints) + [
        "command=generation_metrics", f"command.checkpoint={diff}", "command.num_points=32", "command.resolution=16",
        "command.multiple=0.5", "command.sampler.steps=2", "command.memorisation_split=null", "command.progress=false"])
    result = run_command(cfg, tmp_path / "run")
    assert result["num_refs"] >= 1 and not elsewhere.exists()


def test_a_stored_dataset_whose_cache_is_missing_is_not_preprocessed(tiny_checkpoints, compose, tmp_path):
    cache = Path([o for o in tiny_checkpoints["base"] if o.startswith("dataset.cache_dir=")][0].split("=", 1)[1])
    before = sorted(p.name for p in cache.iterdir())
    diff = _craft(tiny_checkpoints["diffusion"], tmp_path / "diff.ckpt",
                  lambda c: c["fourd_config"]["dataset"]["preprocess"].update(num_uniform=10**9))
    cfg = compose("evaluate", _data(tiny_checkpoints) + ["command=generation_metrics", f"command.checkpoint={diff}"])
    with pytest.raises(CheckpointError, match="has no cache .* never has data preprocessed") as err:
        run_command(cfg, tmp_path / "run")
    assert "\n" not in str(err.value) and not (tmp_path / "run").exists()
    assert sorted(p.name for p in cache.iterdir()) == before


def test_stored_split_lists_are_not_read(tiny_checkpoints, compose, tmp_path, caplog):
    """``split.lists=/etc`` with ``list_files: [passwd, ...]``: refused before any list is opened."""
    def lists(ckpt):
        ckpt["fourd_config"]["dataset"]["split"].update(
            lists="/etc", list_files={"train": "passwd", "val": "group", "test": "hostname"})

    cond = _craft(tiny_checkpoints["diffusion_conditional"], tmp_path / "cond.ckpt", lists)
    cfg = compose("evaluate", _data(tiny_checkpoints) + [
        "command=sample", f"command.checkpoint={cond}", "command.condition=test_split",
        "command.dataset_source=checkpoint"])
    caplog.set_level("DEBUG")
    with pytest.raises(CheckpointError, match="split by list files") as err:
        run_command(cfg, tmp_path / "run")
    assert "root:" not in caplog.text + str(err.value) and not (tmp_path / "run").exists()


def test_a_stored_dataset_section_that_is_not_the_schema_is_one_line(tiny_checkpoints, compose, tmp_path):
    for name, edit, problem in [
        ("unknown", lambda ds: ds.update(no_such_key=1), "no_such_key"),
        ("list", lambda ds: ds.update(preprocess=[1, 2]), "dataset schema"),
        ("missing", lambda ds: ds["preprocess"].update(num_frames="???"), "holds a missing value"),
    ]:
        cond = _craft(tiny_checkpoints["diffusion_conditional"], tmp_path / f"{name}.ckpt",
                      lambda c: edit(c["fourd_config"]["dataset"]))
        cfg = compose("evaluate", _data(tiny_checkpoints) + [
            "command=sample", f"command.checkpoint={cond}", "command.condition=test_split",
            "command.dataset_source=checkpoint"])
        with pytest.raises(CheckpointError) as err:
            run_command(cfg, tmp_path / "run")
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(str(cond)) and problem in msg, (name, msg)
        assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ sizes
def test_a_stored_width_is_checked_against_its_weights_before_allocation(tiny_checkpoints, tmp_path, monkeypatch):
    """``decoder_hidden=60000`` (14 GB at build): refused by the meta-device build, which names the weight; no layer of
    that width is ever built on a real device."""
    big = _craft(tiny_checkpoints["sdf"], tmp_path / "big.ckpt",
                 lambda c: c["fourd_config"]["model"]["net"].update(decoder_hidden=60000))
    built = []
    real_init = torch.nn.Linear.__init__

    def spy(self, in_features, out_features, *args, device=None, **kwargs):
        place = torch.device(device) if device is not None else torch.get_default_device()
        built.append((max(in_features, out_features), place.type))
        real_init(self, in_features, out_features, *args, device=device, **kwargs)

    monkeypatch.setattr(torch.nn.Linear, "__init__", spy)
    for load in (lambda: SDFModule.load_from_checkpoint(big),
                 lambda: Stage1.from_checkpoints(big, tiny_checkpoints["deformation"])):
        with pytest.raises(CheckpointError, match=r"big.ckpt: its weights do not match the network its config"):
            load()
    wide = [b for b in built if b[0] >= 60000]
    assert wide and all(kind == "meta" for _, kind in wide)


@pytest.mark.parametrize("key, value", [("latent_dim", 0), ("decoder_hidden", -5), ("ae_channels", [16, 0])])
def test_a_stored_network_size_that_is_not_positive_is_refused(tiny_checkpoints, tmp_path, key, value):
    bad = _craft(tiny_checkpoints["sdf"], tmp_path / "bad.ckpt",
                 lambda c: c["fourd_config"]["model"]["net"].update({key: value}))
    with pytest.raises(CheckpointError, match=rf"model.net.{key}=.*must be a positive integer"):
        read_checkpoint(bad)


def test_a_stored_sampler_that_would_never_end_is_refused_before_sampling(tiny_checkpoints, compose, tmp_path,
                                                                         monkeypatch):
    import fourd.pipeline.commands.sample as sample_cmd

    def forever(ckpt):
        ckpt["fourd_config"]["model"]["diffusion"]["num_train_timesteps"] = 0
        ckpt["fourd_config"]["model"]["sampler"]["steps"] = 10**9

    slow = _craft(tiny_checkpoints["diffusion"], tmp_path / "slow.ckpt", forever)
    monkeypatch.setattr(sample_cmd, "generate", lambda *a, **k: pytest.fail("sampling started"))
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={slow}"])
    with pytest.raises(Exception, match=r"model.sampler.steps=1000000000: must be <= 100000 \(limits.sampler_steps"):
        run_command(cfg, tmp_path / "run")
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion']}",
                               "command.sampler.steps=5000"])
    with pytest.raises(Exception, match=r"command.sampler.steps=5000: must be <= 1000 \(the schedule's"):
        run_command(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


def _deflated_bomb(src: Path, dst: Path, megabytes: int) -> Path:
    """``src`` with one more zip member of ``megabytes`` MB of zeros, deflated (a few KB on disk)."""
    buf = io.BytesIO(src.read_bytes())
    with zipfile.ZipFile(buf, "a", compression=zipfile.ZIP_DEFLATED) as zf:
        prefix = zf.namelist()[0].split("/")[0]
        zf.writestr(f"{prefix}/data/bomb", b"\0" * (megabytes << 20))
    dst.write_bytes(buf.getvalue())
    return dst


def test_a_checkpoint_that_unpacks_beyond_the_cap_is_not_read(tiny_checkpoints, compose, tmp_path, monkeypatch):
    bomb = _deflated_bomb(Path(tiny_checkpoints["sdf"]), tmp_path / "bomb.ckpt", 64)
    assert bomb.stat().st_size < Path(tiny_checkpoints["sdf"]).stat().st_size + (1 << 20)
    monkeypatch.setattr(torch, "load", lambda *a, **k: pytest.fail("torch.load reached"))
    try:
        set_checkpoint_limit(0.05)  # 51 MiB: the bomb unpacks to more
        with pytest.raises(CheckpointError, match=r"bomb.ckpt: unpacks to 0.06 GiB, more than limits.checkpoint_gib"):
            read_checkpoint(bomb)
    finally:
        set_checkpoint_limit(4.0)
    cfg = compose("evaluate", _data(tiny_checkpoints) + [
        "command=encode", f"command.sdf={bomb}", f"command.deformation={tiny_checkpoints['deformation']}",
        "limits.checkpoint_gib=0.05"])
    with pytest.raises(CheckpointError, match="limits.checkpoint_gib=0.05"):
        run_command(cfg, tmp_path / "run")
    set_checkpoint_limit(4.0)
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ do not build
@pytest.mark.parametrize("case", ["unknown_keyword", "missing_value", "list_for_dict", "state_dict_key"])
def test_a_stored_config_that_does_not_build_is_one_line(tiny_checkpoints, tmp_path, case):
    edits = {
        "unknown_keyword": (lambda c: c["fourd_config"]["model"]["net"].update(no_such_argument=3),
                            "does not build (TypeError"),
        "missing_value": (lambda c: c["fourd_config"]["model"]["net"].update(decoder_init="???"),
                          "holds a missing value"),
        "list_for_dict": (lambda c: c["fourd_config"]["model"].update(net=[c["fourd_config"]["model"]["net"]]),
                          "its weights do not match"),
        "state_dict_key": (lambda c: c["state_dict"].pop(next(iter(c["state_dict"]))), "missing 'net."),
    }
    edit, problem = edits[case]
    bad = _craft(tiny_checkpoints["sdf"], tmp_path / f"{case}.ckpt", edit)
    for load in (lambda: SDFModule.load_from_checkpoint(bad),
                 lambda: Stage1.from_checkpoints(bad, tiny_checkpoints["deformation"])):
        with pytest.raises(CheckpointError) as err:
            load()
        msg = str(err.value)
        assert "\n" not in msg and msg.startswith(str(bad)) and problem in msg, msg


def test_a_stage2_checkpoint_with_a_crafted_stage1_section_is_one_line(tiny_checkpoints, tmp_path):
    bad = _craft(tiny_checkpoints["diffusion"], tmp_path / "s1.ckpt",
                 lambda c: c["stage1"]["sdf"]["config"].update(latent_dim=10**6))
    with pytest.raises(CheckpointError, match=r"s1.ckpt: its weights do not match") as err:
        LatentDiffusionModule.load_from_checkpoint(bad)
    assert "\n" not in str(err.value)
