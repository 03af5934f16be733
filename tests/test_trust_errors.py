"""Every error a user's input can cause, in train.py and evaluate.py, is one stderr line naming the key or the file,
exit 2 (a setting) or 1 (a file or folder), before any folder or file is made; tracebacks are for bugs, and for
``HYDRA_FULL_ERROR=1``.

Kinds: bounds and settings of train.py; files and folders of train.py; settings of evaluate.py's commands; user
files of evaluate.py; the real entry points (Hydra's folder removed, run_name kept inside output_dir,
``HYDRA_FULL_ERROR``); the classification of errors (bugs keep their traceback).
"""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import REPO, TINY_SDF
from fourd.pipeline.cli import one_line, run_entry, user_error
from fourd.pipeline.commands import run_command
from fourd.pipeline.training import train


def _exit(capsys, function, *args):
    """(exit status, the one stderr line) of ``function(*args)`` through the entry points' error path."""
    with pytest.raises(SystemExit) as info:
        run_entry(function, *args)
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]  # progress bars (\r) end up as lines too
    errors = [line for line in lines if line.startswith(("error:", "configuration error:"))]
    assert len(errors) == 1 and lines[-1] == errors[0] and "Traceback" not in err, err
    return info.value.code, errors[0]


def _tree(root: Path):
    return sorted(str(p.relative_to(root)) for p in root.rglob("*")) if root.exists() else []


# ------------------------------------------------------------------------------------------------ train.py settings
TRAIN_SETTINGS = {
    "max_epochs_forever": ("trainer.max_epochs=-1", "trainer.max_epochs=-1"),
    "max_epochs_zero": ("trainer.max_epochs=0", "trainer.max_epochs=0"),
    "max_steps_zero": ("trainer.max_steps=0", "trainer.max_steps=0"),
    "val_every_zero": ("trainer.val_every_n_epochs=0", "trainer.val_every_n_epochs=0"),
    "log_every_zero": ("trainer.log_every_n_steps=0", "trainer.log_every_n_steps=0"),
    "threads_zero": ("hardware.threads=0", "hardware.threads=0"),
    "threads_negative": ("hardware.threads=-1", "hardware.threads=-1"),
    "latent_zero": ("model.net.latent_dim=0", "model.net.latent_dim=0"),
    "width_list_zero": ("model.net.ae_channels=[16,0]", "model.net.ae_channels"),
    "lr_text": ("model.optimizer.lr=abc", "model.optimizer.lr='abc'"),
    "step_size_text": ("model.scheduler.step_size=abc", "model.scheduler.step_size='abc'"),
    "optimizer_argument": ("+model.optimizer.no_such=1", "model.optimizer.no_such=1: is not an argument"),
    "width_text": ("model.net.decoder_hidden=abc", "model.net.decoder_hidden='abc'"),
    "does_not_build": ("model.net.activation=nonsense", "model='fourd.systems.sdf.SDFModule': does not build"),
    "run_name_escapes": ("run_name=../../escaped_run", "run_name='../../escaped_run'"),
    "run_name_absolute": ("run_name=/tmp/elsewhere", "run_name='/tmp/elsewhere'"),
    "limit_zero": ("limits.checkpoint_gib=0", "limits.checkpoint_gib=0"),
    "task_condition": ("task.condition=colour", "task.condition='colour'"),
    "logger_missing_package": ("logger=wandb", "logger.wandb"),
}


@pytest.mark.parametrize("case", sorted(TRAIN_SETTINGS))
def test_train_settings_are_one_line_exit_2_and_write_nothing(case, tiny_checkpoints, compose, tmp_path, capsys):
    override, named = TRAIN_SETTINGS[case]
    if case == "logger_missing_package":
        try:
            import wandb  # noqa: F401
            pytest.skip("wandb is installed")
        except ImportError:
            pass
    cfg = compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF + [override])
    code, line = _exit(capsys, train, cfg, tmp_path / "run")
    assert code == 2 and line.startswith("configuration error: ") and named in line, line
    assert not (tmp_path / "run").exists() and not Path("/tmp/elsewhere").exists()


def test_an_empty_validation_split_is_one_line_before_the_run_folder(tiny_checkpoints, compose, tmp_path, capsys):
    base = [o for o in tiny_checkpoints["base"] if not o.startswith("dataset.cache_dir")]
    cfg = compose("train", base + ["model=sdf"] + TINY_SDF + [f"dataset.cache_dir={tmp_path / 'cache'}",
                                                              "dataset.split.val=0", "dataset.split.train=0.85"])
    code, line = _exit(capsys, train, cfg, tmp_path / "run")
    assert code == 2 and "its 'val' split is empty" in line and not (tmp_path / "run").exists()


def test_lightning_refusing_the_hardware_is_one_line(tiny_checkpoints, compose, tmp_path, capsys):
    if torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    cfg = compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF + ["hardware.accelerator=gpu"])
    code, line = _exit(capsys, train, cfg, tmp_path / "run")
    assert code == 2 and line.startswith("configuration error: hardware='gpu/1/auto': refused by Lightning"), line
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ train.py files
def test_special_files_as_a_checkpoint_are_named_for_what_they_are(tiny_checkpoints, compose, tmp_path, capsys):
    fifo = tmp_path / "pipe.ckpt"
    os.mkfifo(fifo)
    link = tmp_path / "zero.ckpt"
    link.symlink_to("/dev/zero")
    for path, kind in ((fifo, "a FIFO"), (link, "a character device"), (tmp_path / "gone.ckpt", "does not exist")):
        cfg = compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF + [f"ckpt_path={path}"])
        code, line = _exit(capsys, train, cfg, tmp_path / "run")
        assert code == 1 and str(path) in line and kind in line, line
    assert not (tmp_path / "run").exists()


def test_an_output_folder_that_cannot_be_written_is_one_line(tiny_checkpoints, compose, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    cfg = compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF)
    code, line = _exit(capsys, train, cfg, blocker / "run")
    assert code == 1 and str(blocker) in line and "Not a directory" in line, line


def test_a_state_dict_mismatch_names_the_weights(tiny_checkpoints, compose, tmp_path, capsys):
    cfg = compose("train", tiny_checkpoints["base"] + ["model=sdf"] + TINY_SDF
                  + ["model.net.decoder_hidden=48", "trainer.max_epochs=2", f"ckpt_path={tiny_checkpoints['sdf']}"])
    code, line = _exit(capsys, train, cfg, tmp_path / "run")
    assert code == 1 and "'net." in line and "(48," in line and "of other shapes" in line, line


def test_thousands_of_best_checkpoints_give_a_short_line(tiny_checkpoints, compose, tmp_path, capsys):
    ck = tmp_path / "crowded" / "checkpoints"
    ck.mkdir(parents=True)
    for i in range(3000):
        (ck / f"best-{i:04d}.ckpt").touch()
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={ck.parent}",
                                  "command.prefer=best"])
    code, line = _exit(capsys, run_command, cfg, tmp_path / "run")
    assert code == 1 and "3000 best checkpoints" in line and "and 2997 more" in line and len(line) < 400, line


# ------------------------------------------------------------------------------------------------ evaluate.py settings
EVALUATE_SETTINGS = {
    "sampler_name": (["command=sample", "command.sampler.name=foo"], "command.sampler.name='foo'"),
    "sampler_steps": (["command=sample", "command.sampler.steps=0"], "command.sampler.steps=0"),
    "sampler_forever": (["command=sample", "command.sampler.steps=1000000000"], "limits.sampler_steps"),
    "formats": (["command=sample", "command.formats=[exe]"], "command.formats"),
    "num_frames": (["command=sample", "command.num_frames=100000"], "limits.frames"),
    "resolution": (["command=sample", "command.resolution=4096"], "limits.resolution"),
    "resolution_small": (["command=sample", "command.resolution=-4"], "command.resolution=-4"),
    "batch_size": (["command=sample", "command.batch_size=0"], "command.batch_size=0"),
    "accelerator": (["command=sample", "hardware.accelerator=tpu"], "hardware.accelerator='tpu'"),
    "retarget_frames": (["command=retarget", "command.shape=a", "command.motion=b", "command.num_frames=100000"],
                        "limits.frames"),
    "retarget_rigged": (["command=retarget", "command.shape=a", "command.motion=b", "command.formats=[rigged_glb]"],
                        "command.formats"),
    "encode_splits": (["command=encode", "command.sdf=x", "command.deformation=y", "command.splits=[test]"],
                      "command.splits"),
    "metrics_split": (["command=generation_metrics", "command.memorisation_split=test"],
                      "command.memorisation_split='test'"),
    "metrics_points": (["command=generation_metrics", "command.num_points=0"], "command.num_points=0"),
    "completion_centers": (["command=completion", "command.sdf=x", "command.deformation=y",
                            "command.motion_centers=nowhere"], "command.motion_centers='nowhere'"),
    "run_name": (["command=sample", "run_name=../up"], "run_name='../up'"),
}


@pytest.mark.parametrize("case", sorted(EVALUATE_SETTINGS))
def test_evaluate_settings_are_one_line_exit_2_before_any_checkpoint_is_read(case, compose, tmp_path, capsys,
                                                                             monkeypatch):
    import fourd.checkpoints

    overrides, named = EVALUATE_SETTINGS[case]
    if case == "accelerator" and torch.cuda.is_available():
        pytest.skip("CUDA is available here")
    monkeypatch.setattr(fourd.checkpoints.torch, "load", lambda *a, **k: pytest.fail("a checkpoint was read"))
    if "command=sample" in overrides or "command=generation_metrics" in overrides:
        overrides = overrides + ["command.checkpoint=none.ckpt"]
    if "command=retarget" in overrides:
        overrides = overrides + ["command.deformation=none.ckpt"]
    cfg = compose("evaluate", overrides)
    code, line = _exit(capsys, run_command, cfg, tmp_path / "run")
    assert code == 2 and line.startswith("configuration error: ") and named in line, line
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ evaluate.py files
def _npy_header_only(path: Path, shape) -> Path:
    """A .npy whose header declares ``shape`` float32 (and holds no data)."""
    with open(path, "wb") as fh:
        np.lib.format.write_array_header_2_0(fh, {"descr": "<f4", "fortran_order": False, "shape": tuple(shape)})
    return path


def test_user_files_are_checked_before_they_are_read(tiny_checkpoints, compose, tmp_path, capsys):
    huge = _npy_header_only(tmp_path / "huge.npy", (10**11, 3))
    utf16 = tmp_path / "utf16.obj"
    utf16.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", encoding="utf-16")
    zero = tmp_path / "zero.ply"
    zero.symlink_to("/dev/zero")
    bomb = tmp_path / "seq.npz"
    with __import__("zipfile").ZipFile(bomb, "w") as zf:
        with zf.open("vertices.npy", "w") as fh:
            np.lib.format.write_array_header_2_0(fh, {"descr": "<f8", "fortran_order": False,
                                                      "shape": (10**6, 10**5, 3)})
    cases = [
        (["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion_conditional']}",
          f"command.condition={huge}"], f"command.condition='{huge}': its arrays declare"),
        (["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion_conditional']}",
          "command.condition=/dev/zero"], "is a character device"),
        (["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion_conditional']}",
          f"command.condition={zero}"], "is a character device"),
        (["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion_conditional']}",
          f"command.condition={tmp_path / 'missing.ply'}"], "no such file"),
        (["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion_conditional']}",
          f"command.condition={utf16}"], "is UTF-16"),
        (["command=retarget", f"command.deformation={tiny_checkpoints['deformation']}", f"command.shape={bomb}",
          "command.motion=sphere00_move0"], "its arrays declare 2235.17 GiB"),
    ]
    for overrides, named in cases:
        cfg = compose("evaluate", overrides + [o for o in tiny_checkpoints["base"] if o.startswith("dataset")])
        code, line = _exit(capsys, run_command, cfg, tmp_path / "run")
        assert code == 1 and named in line, (overrides, line)
        assert not (tmp_path / "run").exists()


def test_a_motion_latent_far_beyond_any_the_network_makes_is_refused(tiny_checkpoints, compose, tmp_path, capsys):
    """``sample:<i>`` with a stored motion latent of 1e30 (which wrote vertices at 2.8e26): refused, naming the file
    and limits.latent_abs, before anything is written."""
    from fourd.data.formats import MeshSequence, write_npz_sequence
    from fourd.stage1 import Stage1

    stage1 = Stage1.from_checkpoints(None, tiny_checkpoints["deformation"])
    samples = tmp_path / "samples_run" / "samples"
    samples.mkdir(parents=True)
    v = np.random.default_rng(0).uniform(-0.3, 0.3, (3, 20, 3)).astype(np.float32)
    write_npz_sequence(samples / "sample_000.npz", MeshSequence(v, np.array([[0, 1, 2], [1, 2, 3]])))
    np.savez(samples / "sample_000_latent.npz",
             motion=np.full((stage1.deformation.num_parts, stage1.deformation.latent_dim), 1e30, np.float32))
    cfg = compose("evaluate", ["command=retarget", f"command.deformation={tiny_checkpoints['deformation']}",
                               "command.shape=sphere00_move0", "command.motion=sample:0",
                               f"command.samples_dir={samples.parent}"]
                  + [o for o in tiny_checkpoints["base"] if o.startswith("dataset")])
    code, line = _exit(capsys, run_command, cfg, tmp_path / "run")
    assert code == 1 and "sample_000_latent.npz" in line and "limits.latent_abs" in line, line
    assert not (tmp_path / "run").exists()


# ------------------------------------------------------------------------------------------------ the entry points
def _script(args, tmp_path, **env):
    return subprocess.run([sys.executable, *map(str, args)], cwd=REPO, capture_output=True, text=True, timeout=600,
                          env={**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", **env})


def test_train_py_setting_error_is_one_line_and_leaves_no_folder(tmp_path):
    out = tmp_path / "out"
    res = _script(["train.py", "model=sdf", "trainer.val_every_n_epochs=0", f"output_dir={out}"], tmp_path)
    assert res.returncode == 2, res.stderr[-3000:]
    assert res.stderr.strip() == "configuration error: trainer.val_every_n_epochs=0: must be >= 1", res.stderr
    assert "Traceback" not in res.stderr and _tree(out) == []
    full = _script(["train.py", "model=sdf", "trainer.val_every_n_epochs=0", f"output_dir={out}"], tmp_path,
                   HYDRA_FULL_ERROR="1")
    assert full.returncode != 0 and "Traceback" in full.stderr and "ConfigError" in full.stderr


def test_train_py_run_name_outside_output_dir_is_one_line(tmp_path):
    out = tmp_path / "nest" / "out"
    res = _script(["train.py", "model=sdf", "run_name=../../escaped_run", f"output_dir={out}"], tmp_path)
    assert res.returncode == 2 and res.stderr.strip().startswith("configuration error: run_name='../../escaped_run'")
    assert not (tmp_path / "escaped_run").exists() and _tree(tmp_path) == []


def test_evaluate_py_file_error_is_one_line_and_leaves_no_folder(tmp_path):
    out = tmp_path / "out"
    fifo = tmp_path / "model.ckpt"
    os.mkfifo(fifo)
    res = _script(["evaluate.py", "command=sample", f"command.checkpoint={fifo}", f"output_dir={out}"], tmp_path)
    assert res.returncode == 1, res.stderr[-3000:]
    assert res.stderr.strip() == f"error: checkpoint {str(fifo)!r}: {fifo} is a FIFO, not a checkpoint file"
    assert _tree(out) == []


# ------------------------------------------------------------------------------------------------ classification
def test_bugs_keep_their_traceback_and_input_errors_become_one_line():
    from fourd.checkpoints import CheckpointError
    from fourd.config import ConfigError
    from fourd.data.formats import FormatError

    assert user_error(ConfigError("a.b", 1, "bad")) == (2, "configuration error")
    assert user_error(CheckpointError("x.ckpt: bad")) == (1, "error")
    assert user_error(FormatError("x.obj", "bad")) == (1, "error")
    assert user_error(OSError(errno.ENOSPC, "No space left on device", "/full/disk/file")) == (1, "error")
    assert user_error(OSError(errno.EROFS, "Read-only file system", "/ro/file")) == (1, "error")
    for bug in (ValueError("a bug"), KeyError("k"), TypeError("t"), ZeroDivisionError(), RuntimeError("r"),
                OSError(errno.EBADF, "Bad file descriptor")):
        assert user_error(bug) is None, bug
    line = one_line(OSError(errno.ENOSPC, "No space left on device", "/full/disk/file"), "error")
    assert line == "error: [Errno 28] No space left on device: '/full/disk/file'"
    long = one_line(ValueError("x" * 5000 + "\nsecond line"), "error")
    assert "\n" not in long and len(long) < 2100 and long.endswith("more characters)")


def test_a_bug_is_not_hidden(tmp_path, capsys):
    def buggy():
        raise KeyError("an internal mistake")

    with pytest.raises(KeyError):
        run_entry(buggy)


def test_train_py_missing_logger_package_is_one_line_before_any_data_is_made(tmp_path):
    import importlib.util

    if importlib.util.find_spec("wandb") is not None:
        pytest.skip("wandb is installed")
    out, data = tmp_path / "out", tmp_path / "data"
    res = _script(["train.py", "experiment=smoke", "logger=wandb", f"paths.output_dir={out}",
                   f"paths.data_dir={data}"], tmp_path)
    assert res.returncode == 2, res.stderr[-3000:]
    assert res.stderr.strip().startswith("configuration error: logger.wandb=") and "\n" not in res.stderr.strip()
    assert _tree(out) == [] and not data.exists()  # refused before the data is generated or preprocessed


def test_evaluate_py_without_a_command_names_the_commands(tmp_path):
    out = tmp_path / "out"
    res = _script(["evaluate.py", f"output_dir={out}"], tmp_path)
    assert res.returncode == 2, res.stderr[-3000:]
    line = res.stderr.strip()
    assert line.startswith("configuration error: command=None: required: pick what to run with command=<name>")
    assert all(name in line for name in ("sample", "encode", "retarget", "gallery")) and "\n" not in line
    assert _tree(out) == []
