"""Resuming hands Lightning only checked weights, optimiser, scheduler and loop states (fourd.pipeline.resume).

The three deleting payloads (a ``local://`` folder, a ``../`` traversal file, a top-k state without ``dirpath``) are
each written into a copy of a trained run's ``last.ckpt``, the run is resumed for one epoch through each way of
naming it (the run folder, the file, ``ckpt_path=last``), and the victim outside the run folder must be intact. A
control test shows that each payload, as Lightning itself would restore it, names its victim for deletion.
Crafted training states (optimiser, scheduler, loops) are refused with one line before anything is written.
"""

from __future__ import annotations

import shutil
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from conftest import TINY_SDF
from fourd.checkpoints import CheckpointError
from fourd.config import ConfigError
from fourd.pipeline.resume import checkpoint_callback_state, plain_like
from fourd.pipeline.training import train

BEST = "ModelCheckpoint{'monitor': 'val/sdf_l1'"
LAST = "ModelCheckpoint{'monitor': None"


def _relocate(value, old: str, new: str):
    if isinstance(value, str):
        return value.replace(old, new)
    if isinstance(value, dict):
        return {_relocate(k, old, new): _relocate(v, old, new) for k, v in value.items()}
    return value


def _copy_run(tiny_checkpoints, dst: Path) -> Path:
    """A copy of the tiny SDF run at ``dst`` whose checkpoint-callback paths name the copy (as if trained there)."""
    src = Path(tiny_checkpoints["sdf"]).parents[1]
    shutil.copytree(src, dst)
    ck = dst / "checkpoints" / "last.ckpt"
    state = torch.load(ck, weights_only=True)
    state["callbacks"] = _relocate(state["callbacks"], str((src / "checkpoints").resolve()),
                                   str((dst / "checkpoints").resolve()))
    torch.save(state, ck)
    return dst


def _edit_callback(run: Path, which: str, edit) -> None:
    ck = run / "checkpoints" / "last.ckpt"
    state = torch.load(ck, weights_only=True)
    key = next(k for k in state["callbacks"] if k.startswith(which))
    edit(state["callbacks"][key])
    torch.save(state, ck)


@pytest.fixture
def victims(tmp_path):
    folder = tmp_path / "victim_folder"
    folder.mkdir()
    (folder / "a.txt").write_text("keep a")
    (folder / "sub").mkdir()
    (folder / "sub" / "b.txt").write_text("keep b")
    file = tmp_path / "victim" / "precious.txt"
    file.parent.mkdir()
    file.write_text("keep me")
    return {"folder": folder, "file": file}


def _intact(victims) -> None:
    assert (victims["folder"] / "a.txt").read_text() == "keep a"
    assert (victims["folder"] / "sub" / "b.txt").read_text() == "keep b"
    assert victims["file"].read_text() == "keep me"


def _payloads(run: Path, victims) -> dict:
    """name -> (callback, edit of its saved state)."""
    ckdir = (run / "checkpoints").resolve()
    dotdot = f"{ckdir}/../../{victims['file'].parent.name}/{victims['file'].name}"

    def local_folder(st):
        st["best_model_path"] = f"local://{victims['folder']}"

    def dotdot_file(st):
        st.update(best_k_models={dotdot: torch.tensor(1e9)}, kth_best_model_path=dotdot, kth_value=torch.tensor(1e9),
                  best_model_path=dotdot, best_model_score=torch.tensor(1e9))

    def topk_without_dirpath(st):
        del st["dirpath"]
        st.update(best_k_models={dotdot: torch.tensor(1e9)}, kth_best_model_path=dotdot, kth_value=torch.tensor(1e9),
                  best_model_score=torch.tensor(1e9))

    return {"local_folder": (LAST, local_folder), "dotdot_file": (BEST, dotdot_file),
            "topk_without_dirpath": (BEST, topk_without_dirpath)}


def test_each_payload_as_lightning_restores_it_names_its_victim(tiny_checkpoints, victims, tmp_path):
    """The control: Lightning's own ModelCheckpoint, given each crafted state, would delete the victim (shown on a
    sacrificial copy with the filesystem call its strategy makes); fourd's rebuilt state keeps no such path."""
    from lightning.fabric.utilities.cloud_io import get_filesystem
    from lightning.pytorch.callbacks import ModelCheckpoint

    run = _copy_run(tiny_checkpoints, tmp_path / "run")
    raw = torch.load(run / "checkpoints" / "last.ckpt", weights_only=True)["callbacks"]
    stub = SimpleNamespace(ckpt_path=None)
    for name, (which, edit) in _payloads(run, victims).items():
        saved = dict(raw[next(k for k in raw if k.startswith(which))])
        edit(saved)
        cb = ModelCheckpoint(dirpath=run / "checkpoints", filename="last" if which == LAST else "best-{epoch:04d}",
                             monitor=None if which == LAST else "val/sdf_l1", save_top_k=1)
        cb.load_state_dict(dict(saved))
        doomed = cb.best_model_path if which == LAST else cb.kth_best_model_path
        assert cb._should_remove_checkpoint(stub, doomed, str(run / "checkpoints" / "new.ckpt")), name
        rebuilt = checkpoint_callback_state(dict(saved), cb, "crafted.ckpt")
        kept = [rebuilt["best_model_path"], rebuilt["kth_best_model_path"], rebuilt["last_model_path"],
                *rebuilt["best_k_models"]]
        assert all(p == "" or Path(p).resolve().parent == (run / "checkpoints").resolve() for p in kept), (name, kept)
    # the same deletion Lightning's strategy performs, on a sacrificial copy: the payload strings do delete
    spare = tmp_path / "spare"
    shutil.copytree(victims["folder"], spare)
    get_filesystem(f"local://{spare}").rm(f"local://{spare}", recursive=True)
    assert not spare.exists()
    _intact(victims)


def _resume(compose, tiny_checkpoints, overrides) -> dict:
    return train(compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF
                         + ["trainer.max_epochs=2", "callbacks.sdf_meshes.every_n_epochs=0"] + overrides))


def test_resume_from_the_run_folder_with_a_local_protocol_path_leaves_the_victim_folder(
        tiny_checkpoints, victims, tmp_path, compose):
    run = _copy_run(tiny_checkpoints, tmp_path / "run")
    _edit_callback(run, *_payloads(run, victims)["local_folder"])
    result = _resume(compose, tiny_checkpoints, [f"ckpt_path={run}"])
    _intact(victims)
    assert result["run_dir"] == str(run) and result["global_step"] > 0
    # the run's own best-checkpoint state was rebuilt and kept: the improved best replaced the old one
    assert len(list((run / "checkpoints").glob("best-*.ckpt"))) == 1


def test_resume_from_the_file_with_a_dotdot_path_leaves_the_victim_file(tiny_checkpoints, victims, tmp_path, compose):
    run = _copy_run(tiny_checkpoints, tmp_path / "run")
    _edit_callback(run, *_payloads(run, victims)["dotdot_file"])
    result = _resume(compose, tiny_checkpoints, [f"ckpt_path={run / 'checkpoints' / 'last.ckpt'}"])
    _intact(victims)
    assert result["global_step"] > 0 and len(list((run / "checkpoints").glob("best-*.ckpt"))) >= 1


def test_resume_last_with_a_topk_state_without_dirpath_leaves_the_victim_file(
        tiny_checkpoints, victims, tmp_path, compose):
    out = tmp_path / "out"
    run = _copy_run(tiny_checkpoints, out / "sdf_resume" / "2000-01-01_00-00-00")
    _edit_callback(run, *_payloads(run, victims)["topk_without_dirpath"])
    result = _resume(compose, tiny_checkpoints, ["ckpt_path=last", f"output_dir={out}", "run_name=sdf_resume"])
    _intact(victims)
    assert result["run_dir"] == str(run)


# ------------------------------------------------------------------------------------------------ crafted states
def _tree(root: Path):
    return sorted((str(p.relative_to(root)), p.stat().st_mtime_ns) for p in root.rglob("*"))


def _opt(st):
    return st["optimizer_states"][0]


CRAFTED = {
    "optimizer_missing_group": (lambda st: _opt(st)["param_groups"].clear(), "parameter groups"),
    "optimizer_param_count": (lambda st: _opt(st)["param_groups"][0]["params"].pop(), "parameters of this network"),
    "optimizer_state_shape": (lambda st: _opt(st)["state"][0].update(exp_avg=torch.zeros(3, 3)), "has shape"),
    "optimizer_lr_string": (lambda st: _opt(st)["param_groups"][0].update(lr="abc"), "param_groups[0].lr"),
    "optimizer_count": (lambda st: st["optimizer_states"].append(st["optimizer_states"][0]), "optimiser states"),
    "optimizer_bad_opt_key": (lambda st: _opt(st).pop("state"), "not an optimiser state"),
    "scheduler_extra_key": (lambda st: st["lr_schedulers"][0].update(optimizer="x"), "unexpected 'optimizer'"),
    "scheduler_count": (lambda st: st["lr_schedulers"].clear(), "scheduler states"),
    "loops_missing": (lambda st: st["loops"]["fit_loop"].pop("epoch_loop.state_dict"), "loops.fit_loop"),
    "loops_string": (lambda st: st["loops"]["fit_loop"]["epoch_loop.state_dict"].update(
        _batches_that_stepped="/etc/passwd"), "_batches_that_stepped"),
    "loops_extra": (lambda st: st["loops"]["fit_loop"]["state_dict"].update(combined_loader=[{"x": 1}]),
                    "combined_loader"),
    "epoch_negative": (lambda st: st.update(epoch=-3), "not a count"),
}


@pytest.mark.parametrize("case", sorted(CRAFTED))
def test_a_crafted_training_state_is_one_line_before_anything_is_written(case, tiny_checkpoints, tmp_path, compose):
    edit, problem = CRAFTED[case]
    run = _copy_run(tiny_checkpoints, tmp_path / "run")
    ck = run / "checkpoints" / "last.ckpt"
    state = torch.load(ck, weights_only=True)
    edit(state)
    torch.save(state, ck)
    before = _tree(run)
    with pytest.raises(CheckpointError) as err:
        _resume(compose, tiny_checkpoints, [f"ckpt_path={run}"])
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith(str(ck)) and problem in msg, msg
    assert _tree(run) == before


def test_resuming_a_finished_run_names_max_epochs(tiny_checkpoints, tmp_path, compose):
    run = _copy_run(tiny_checkpoints, tmp_path / "run")
    with pytest.raises(ConfigError, match=r"trainer.max_epochs=1: .* has already trained 1 epochs"):
        train(compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF + [f"ckpt_path={run}"]))


def test_plain_like_matches_kinds_against_a_fresh_template():
    template = {"a": 1, "b": [0.5, 0.1], "c": {"d": True}, "e": torch.zeros(2), "f": None, "g": "cos"}
    assert plain_like(template, {"a": 3, "b": [1, 2.0], "c": {"d": False}, "e": torch.ones(2), "f": 4, "g": "cos"})
    for bad in ({"a": "1"}, {"b": [1.0]}, {"c": {"d": 1}}, {"e": torch.ones(3)}, {"g": "linear"}, {"a": True},
                {"zz": 1}):
        value = {"a": 3, "b": [1, 2.0], "c": {"d": False}, "e": torch.ones(2), "f": 4, "g": "cos"}
        value.update(bad)
        assert not plain_like(template, value), bad
