"""The Lightning + Hydra conventions users expect: Trainer arguments pass through (typos stay errors), loggers and
callbacks are config groups, hyperparameters reach the loggers, train.py returns its metric to sweepers (Optuna),
multiruns go through submitit, and -m with DDP runs each job once."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from conftest import TINY_SDF, tiny_train_overrides
from fourd.config import ConfigError
from fourd.pipeline.training import build_callbacks, build_loggers, build_trainer, ddp_child_argv, train

REPO = Path(__file__).resolve().parents[1]


def _has(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def _tiny(anime_dir, tmp_path) -> list:
    return tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + ["model=sdf"] + TINY_SDF


# -------------------------------------------------------------------------------------------------- Trainer
def test_trainer_arguments_pass_through(compose, tmp_path):
    from lightning.pytorch.profilers import SimpleProfiler

    cfg = compose("train", ["trainer.num_sanity_val_steps=0", "trainer.val_check_interval=0.5",
                            "trainer.profiler=simple", "trainer.max_epochs=3", "trainer.val_every_n_epochs=2"])
    trainer = build_trainer(cfg, tmp_path, "val/sdf_l1")
    assert trainer.num_sanity_val_steps == 0 and trainer.val_check_interval == 0.5
    assert isinstance(trainer.profiler, SimpleProfiler)
    assert trainer.max_epochs == 3 and trainer.check_val_every_n_epoch == 2
    # '+' on a Trainer argument the config leaves unset (null) is applied, not dropped
    plus = build_trainer(compose("train", ["+trainer.profiler=simple"]), tmp_path, "val/sdf_l1")
    assert isinstance(plus.profiler, SimpleProfiler)
    default = build_trainer(compose("train"), tmp_path, "val/sdf_l1")
    assert default.num_sanity_val_steps == 2  # Lightning's own default where the config says nothing


def test_trainer_schema_covers_the_trainer_signature():
    """TrainerConfig lists every lightning.Trainer argument not set elsewhere (by hand, so fourd.config stays cheap to
    import): a Lightning upgrade that adds one fails here instead of making it unreachable."""
    import inspect
    from dataclasses import fields

    import lightning

    from fourd.config import FOURD_TRAINER_KEYS, TRAINER_ARGS_SET_ELSEWHERE, TrainerConfig

    trainer_args = set(inspect.signature(lightning.Trainer.__init__).parameters) - TRAINER_ARGS_SET_ELSEWHERE
    mine = {f.name for f in fields(TrainerConfig)} - {"val_every_n_epochs", "last_every_n_epochs", "progress_bar"}
    assert trainer_args == mine, (trainer_args - mine, mine - trainer_args)
    assert all(f.default is None for f in fields(TrainerConfig) if f.name not in FOURD_TRAINER_KEYS)


@pytest.mark.parametrize("override,match", [("trainer.num_sanity_val_step=0", "num_sanity_val_step"),
                                            ("+trainer.max_epochs=3", "max_epochs"),
                                            ("trainer.check_val_every_n_epoch=2", "check_val_every_n_epoch")])
def test_trainer_typos_and_duplicates_are_errors(compose, override, match):
    # a misspelling, '+' on a key that is already set (rejected, never dropped), and Lightning's name for a key
    # fourd spells differently (trainer.val_every_n_epochs) are all composition errors naming the key
    with pytest.raises(Exception, match=match):
        compose("train", [override])


def test_new_trainer_key_added_with_plus_is_rejected_at_start(compose, tmp_path):
    cfg = compose("train", ["+trainer.profilr=simple"])  # Hydra lets '+' add a key past the schema...
    with pytest.raises(ValueError, match="trainer.profilr='simple': is not a lightning.Trainer argument"):
        build_trainer(cfg, tmp_path, "val/sdf_l1")  # ...so the Trainer's signature rejects it before anything runs


# -------------------------------------------------------------------------------------------- config groups
@pytest.mark.parametrize("logger", ["tensorboard", "csv", "many", "wandb"])
def test_every_logger_option_builds(compose, tmp_path, logger):
    cfg = compose("train", [f"logger={logger}"])
    if logger == "wandb" and not _has("wandb"):
        with pytest.raises(ValueError, match="logger.wandb"):
            build_loggers(cfg, tmp_path)
        pytest.skip("wandb is not installed (pip install -e '.[wandb]'): logger=wandb composes, building it fails clearly")
    if logger == "wandb":
        cfg = compose("train", ["logger=wandb", "logger.wandb.offline=true"])
    names = {type(lg).__name__ for lg in build_loggers(cfg, tmp_path)}
    expected = {"tensorboard": {"TensorBoardLogger"}, "csv": {"CSVLogger"}, "many": {"TensorBoardLogger", "CSVLogger"},
                "wandb": {"WandbLogger"}}[logger]
    assert names == expected


def test_callback_groups_fill_the_monitor_and_run_folder(compose, tmp_path):
    from lightning.pytorch.callbacks import (EarlyStopping, EMAWeightAveraging, LearningRateMonitor, ModelCheckpoint,
                                             RichProgressBar)

    cfg = compose("train", ["callbacks=[default,ema,early_stopping]"])
    cbs = build_callbacks(cfg, tmp_path, "val/sdf_l1")
    by_type = {type(cb): cb for cb in cbs}
    assert {EarlyStopping, EMAWeightAveraging, LearningRateMonitor, RichProgressBar} <= set(by_type)
    assert by_type[EarlyStopping].monitor == "val/sdf_l1"
    best, last = [cb for cb in cbs if isinstance(cb, ModelCheckpoint)]
    assert best.monitor == "val/sdf_l1" and best.dirpath == str(tmp_path / "checkpoints")
    assert last.filename == "last" and last.monitor is None
    # no progress bar when trainer.progress_bar=false; callbacks=none keeps only last.ckpt
    quiet = build_callbacks(compose("train", ["trainer.progress_bar=false"]), tmp_path, "m")
    assert not any(isinstance(cb, RichProgressBar) for cb in quiet)
    only = build_callbacks(compose("train", ["callbacks=none"]), tmp_path, "m")  # the model's own callbacks stay
    from fourd.callbacks.meshes import SDFMeshes

    assert len(only) == 2 and isinstance(only[0], SDFMeshes) and only[1].filename == "last"
    with pytest.raises(ValueError, match="callbacks.bad"):
        build_callbacks(compose("train", ["+callbacks.bad._target_=no.such.Callback"]), tmp_path, "m")


def test_loggers_write_files_with_hyperparameters_and_metric(compose, tmp_path, anime_dir):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    cfg = compose("train", _tiny(anime_dir, tmp_path) + ["logger=many", "model.optimizer.lr=0.000321",
                                                        "trainer.max_epochs=2"])
    result = train(cfg, tmp_path / "run")
    run = tmp_path / "run"
    # train() returns the optimized metric (by default the model's validation metric)
    assert result["optimized_metric_name"] == "val/sdf_l1"
    assert result["optimized_metric"] == result["metrics"]["val/sdf_l1"]
    # CSV: metrics and the run config as hyperparameters
    assert "val/sdf_l1" in (run / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert yaml.safe_load((run / "csv" / "hparams.yaml").read_text())["model.optimizer.lr"] == 0.000321
    # TensorBoard: hparams.yaml, the hparams plugin's session with the learning rate, hp_metric = the metric
    assert yaml.safe_load((run / "tensorboard" / "hparams.yaml").read_text())["model.optimizer.lr"] == 0.000321
    from tensorboard.plugins.hparams import plugin_data_pb2

    acc = EventAccumulator(str(run / "tensorboard"))
    acc.Reload()
    content = acc.PluginTagToContent("hparams")
    session = plugin_data_pb2.HParamsPluginData.FromString(content["_hparams_/session_start_info"])
    assert session.session_start_info.hparams["model.optimizer.lr"].number_value == pytest.approx(0.000321)
    hp = acc.Scalars("hp_metric")
    assert hp[-1].value == pytest.approx(result["optimized_metric"], rel=1e-5)
    assert any(t.startswith("lr-") for t in acc.Tags()["scalars"])  # the learning-rate monitor
    # a named optimized_metric that never appears is an error, not a silent None
    with pytest.raises(ValueError, match="val/nope"):
        train(compose("train", _tiny(anime_dir, tmp_path) + ["optimized_metric=val/nope"]), tmp_path / "r2")


def test_ddp_child_argv_reruns_the_parent_job_only():
    env = {"FOURD_HYDRA_JOB": '{"run_dir": "/o/multirun/sdf/t/1", "overrides": ["model.optimizer.lr=0.0003"]}'}
    assert ddp_child_argv(["train.py", "-m", "model.optimizer.lr=1e-4,3e-4"], env) is None  # rank 0
    assert ddp_child_argv(["train.py", "-m"], dict(env, LOCAL_RANK="0")) is None
    assert ddp_child_argv(["train.py", "-m"], {"LOCAL_RANK": "1"}) is None  # not started by a fourd job
    child = ddp_child_argv(["train.py", "-m", "model.optimizer.lr=1e-4,3e-4"], dict(env, LOCAL_RANK="1"))
    assert child == ["train.py", "model.optimizer.lr=0.0003", "hydra.mode=RUN", 'hydra.run.dir="/o/multirun/sdf/t/1"',
                     "hydra.output_subdir=null", "hydra.job.name=train_ddp_process_1"]


def test_launcher_configs_size_slurm_jobs_from_hardware(compose):
    if not _has("hydra_plugins.hydra_submitit_launcher"):
        pytest.skip("hydra-submitit-launcher is not installed (pip install -e '.[cluster]')")
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    with initialize_config_dir(str(REPO / "conf"), version_base="1.3"):
        cfg = hydra_compose("train", ["hydra/launcher=slurm", "hardware=cluster", "hydra.launcher.partition=gpu"],
                            return_hydra_config=True)
    launcher = cfg.hydra.launcher
    assert launcher.nodes == 2 and launcher.tasks_per_node == 4 and launcher.gpus_per_node == 4
    assert launcher.partition == "gpu" and launcher._target_.endswith("SlurmLauncher")


# -------------------------------------------------------------------------------------- multiruns (train.py)
def _run_train(args, log_file: Path, timeout=900):
    """Run train.py in a fresh process, as a user would; its output goes to ``log_file``."""
    out = subprocess.run([sys.executable, "train.py", *args], cwd=REPO, capture_output=True, text=True, timeout=timeout)
    log_file.write_text(out.stdout + out.stderr)
    assert out.returncode == 0, f"train.py failed, output in {log_file}:\n{out.stderr[-2000:]}"
    return out


def _job_folders(output_dir: Path) -> list:
    sweeps = list((output_dir / "multirun").glob("*/*"))
    assert len(sweeps) == 1, sweeps  # one multirun folder
    return sorted(p for p in sweeps[0].iterdir() if p.is_dir() and p.name.isdigit())


@pytest.mark.slow
def test_optuna_sweep_two_trials(tmp_path, anime_dir):
    if not _has("hydra_plugins.hydra_optuna_sweeper"):
        pytest.skip("hydra-optuna-sweeper is not installed (pip install -e '.[sweep]')")
    out = _run_train(_tiny(anime_dir, tmp_path) + ["hparams_search=sdf_optuna", "hydra.sweeper.n_trials=2"],
                     tmp_path / "log")
    assert "alembic" not in out.stdout + out.stderr  # its plugin lines at INFO, shown with verbose=true
    jobs = _job_folders(tmp_path / "out")
    assert [j.name for j in jobs] == ["0", "1"]
    configs = [yaml.safe_load((j / "config.yaml").read_text()) for j in jobs]
    assert all(c["hparams_search"] == "sdf_optuna" and c["optimized_metric"] == "val/sdf_l1" for c in configs)
    assert configs[0]["model"]["optimizer"]["lr"] != configs[1]["model"]["optimizer"]["lr"]
    results = yaml.safe_load((jobs[0].parent / "optimization_results.yaml").read_text())
    assert isinstance(results["best_value"], float) and "model.optimizer.lr" in results["best_params"]


@pytest.mark.slow
def test_submitit_local_multirun_two_jobs(tmp_path, anime_dir):
    if not _has("hydra_plugins.hydra_submitit_launcher"):
        pytest.skip("hydra-submitit-launcher is not installed (pip install -e '.[cluster]')")
    _run_train(["-m", "hydra/launcher=local", "experiment=quickstart"] + _tiny(anime_dir, tmp_path)
               + ["model.optimizer.lr=1e-4,2e-4"], tmp_path / "log")
    jobs = _job_folders(tmp_path / "out")
    assert len(jobs) == 2 and all((j / "checkpoints" / "last.ckpt").exists() for j in jobs)
    lrs = {yaml.safe_load((j / "config.yaml").read_text())["model"]["optimizer"]["lr"] for j in jobs}
    assert lrs == {1e-4, 2e-4}
    assert yaml.safe_load((jobs[0] / "config.yaml").read_text())["experiment"] == "quickstart"


@pytest.mark.slow
def test_multirun_with_ddp_runs_each_job_once(tmp_path, anime_dir):
    _run_train(["-m", "hardware=ddp_cpu"] + _tiny(anime_dir, tmp_path) + ["model.optimizer.lr=1e-4,2e-4"],
               tmp_path / "log")
    out = tmp_path / "out"
    assert sorted(p.name for p in out.iterdir()) == ["multirun"]  # no stray run folder from a DDP child
    jobs = _job_folders(out)
    assert len(jobs) == 2 and all((j / "checkpoints" / "last.ckpt").exists() for j in jobs)
    assert {yaml.safe_load((j / "config.yaml").read_text())["model"]["optimizer"]["lr"] for j in jobs} == {1e-4, 2e-4}


def test_ema_and_early_stopping_train(compose, tmp_path, anime_dir):
    import torch

    cfg = compose("train", _tiny(anime_dir, tmp_path) + ["callbacks=[default,ema,early_stopping]",
                                                        "callbacks.early_stopping.patience=1", "trainer.max_epochs=6",
                                                        "model.optimizer.lr=0.0"])  # lr 0: no improvement, stops
    result = train(cfg, tmp_path / "run")
    ckpt = torch.load(result["last"], weights_only=True)
    assert any(k.startswith("EMAWeightAveraging") for k in ckpt["callbacks"])
    assert any(k.startswith("EarlyStopping") for k in ckpt["callbacks"])
    assert ckpt["epoch"] < 5  # early stopping ended the run before max_epochs
    assert ckpt["global_step"] == result["global_step"]  # last.ckpt still holds the final state


# ------------------------------------------------------------------------------------------------ batch limits
@pytest.mark.parametrize("override,key,value", [
    ("debug=overfit", "limit_train_batches", 1), ("trainer.limit_train_batches=1", "limit_train_batches", 1),
    ("trainer.limit_val_batches=3", "limit_val_batches", 3), ("trainer.limit_val_batches=0.5", "limit_val_batches", 0.5),
    ("trainer.limit_train_batches=1.0", "limit_train_batches", 1.0), ("trainer.fast_dev_run=3", "fast_dev_run", 3),
    ("debug=fast_dev_run", "fast_dev_run", True)])
def test_batch_limits_keep_their_type(compose, tmp_path, override, key, value):
    # Lightning reads an int as a count of batches and a float as a fraction: 1 is one batch, 1.0 all of them
    from fourd.config import check_train_config
    from fourd.pipeline.training import trainer_arguments

    cfg = compose("train", [override])
    check_train_config(cfg)
    got = trainer_arguments(cfg)[key]
    assert got == value and type(got) is type(value)
    assert getattr(build_trainer(cfg, tmp_path, "val/sdf_l1"), "fast_dev_run" if key == "fast_dev_run" else key) \
        == value


@pytest.mark.parametrize("override,match", [
    ("trainer.limit_train_batches=1.5", "trainer.limit_train_batches=1.5: a float is a fraction"),
    ("trainer.limit_train_batches=0", "trainer.limit_train_batches=0: must be >= 1"),
    ("trainer.limit_val_batches=-1", "trainer.limit_val_batches=-1: must be >= 0"),
    ("trainer.fast_dev_run=-2", "trainer.fast_dev_run=-2: must be true, false or a count"),
    ("trainer.limit_val_batches=abc", "trainer.limit_val_batches='abc'")])
def test_batch_limits_out_of_range_name_the_key(compose, override, match):
    from fourd.config import check_train_config

    with pytest.raises(ConfigError, match=match):
        check_train_config(compose("train", [override]))


def test_debug_overfit_trains_one_batch_per_epoch(compose, tmp_path):
    cfg = compose("train", ["experiment=smoke", "debug=overfit", "trainer.max_epochs=2", f"output_dir={tmp_path}",
                            f"paths.data_dir={tmp_path / 'data'}", "logger=csv"])
    assert train(cfg, tmp_path / "run")["global_step"] == 2  # 2 epochs of 1 batch (the split has 3 batches)


@pytest.mark.parametrize("debug", ["fast_dev_run", "overfit", "limit", "profiler"])
def test_debug_configs_turn_loggers_off_and_write_to_a_debug_folder(compose, tmp_path, debug):
    cfg = compose("train", [f"debug={debug}"])
    assert cfg.logger is None and build_loggers(cfg, tmp_path) == []
    assert "lr_monitor" not in [k for k, v in (cfg.callbacks or {}).items() if v is not None]  # it needs a logger
    assert Path(cfg.output_dir) == Path(cfg.paths.output_dir) / "debug"


def test_debug_limit_runs_a_few_batches_of_a_few_epochs(compose, tmp_path):
    cfg = compose("train", ["experiment=smoke", "debug=limit", f"paths.output_dir={tmp_path}",
                            f"paths.data_dir={tmp_path / 'data'}"])
    result = train(cfg)
    assert result["global_step"] == 3 * 3 and Path(result["run_dir"]).parent.parent == tmp_path / "debug"
    assert not (Path(result["run_dir"]) / "tensorboard").exists()


# ------------------------------------------------------------------------------------------------------ resume
def _train_py(args, env):
    return subprocess.run([sys.executable, "train.py", *map(str, args)], cwd=REPO, capture_output=True, text=True,
                          timeout=600, env=env)


def test_resume_continues_in_its_own_run_folder(tmp_path):
    """ckpt_path=last (and a run folder) resumes in that run folder: no second folder, the Hydra files of the resume
    in .hydra/resumed-<time>/, its log appended to the folder's train.log, no "not empty" warning, one TensorBoard
    hparams session."""
    import os

    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", "FOURD_OUTPUT_DIR": str(tmp_path / "out"),
           "FOURD_DATA_DIR": str(tmp_path / "data")}
    first = _train_py(["experiment=smoke", "trainer.max_epochs=2", "print_config=false"], env)
    assert first.returncode == 0, first.stderr[-3000:]
    runs = tmp_path / "out" / "smoke" / "sdf"
    (run,) = runs.iterdir()
    log_before = (run / "train.log").read_text()
    for ckpt, epochs in (("last", 3), (run, 4)):
        again = _train_py(["experiment=smoke", f"trainer.max_epochs={epochs}", f"ckpt_path={ckpt}",
                           "print_config=false"], env)
        assert again.returncode == 0, again.stderr[-3000:]
        assert list(runs.iterdir()) == [run]
        assert "exists and is not empty" not in again.stdout + again.stderr
    assert (run / ".hydra" / "config.yaml").is_file() and len(list((run / ".hydra").glob("resumed-*"))) == 2
    log = (run / "train.log").read_text()
    assert log.startswith(log_before) and log.count("resuming") == 2
    assert len(list(run.glob("config-resumed-*.yaml"))) == 2
    sessions = [p for p in (run / "tensorboard").rglob("events.out.tfevents.*")]
    hparams = 0
    from tensorboard.backend.event_processing.event_file_loader import EventFileLoader

    for events in sessions:
        for event in EventFileLoader(str(events)).Load():
            hparams += any(v.tag == "_hparams_/session_start_info" for v in event.summary.value)
    assert hparams == 1


# ------------------------------------------------------------------------------------------------------ noise
NOISE = ("litlogger", "LeafSpec", "FLOPs", "Modules in train mode", "%|")


@pytest.mark.parametrize("verbose", [False, True])
def test_quiet_by_default_and_everything_with_verbose(tmp_path, verbose):
    import os

    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0", "FOURD_OUTPUT_DIR": str(tmp_path / "out"),
           "FOURD_DATA_DIR": str(tmp_path / "data")}
    res = _train_py(["experiment=smoke", "trainer.max_epochs=1", "trainer.progress_bar=false", "print_config=false",
                     f"verbose={str(verbose).lower()}"], env)
    assert res.returncode == 0, res.stderr[-3000:]
    text = res.stdout + res.stderr
    shown = [n for n in NOISE if n in text]
    if verbose:
        assert {"FLOPs", "Modules in train mode"} <= set(shown), text[-3000:]  # Lightning's own summary
    else:
        assert shown == [], text[-3000:]
        assert "SDFModule: 28.0 K parameters" in text  # fourd's one-line summary instead
    done = [line for line in text.splitlines() if "] - done: " in line]
    assert len(done) == 1 and len(done[0]) < 400


def test_frozen_stage1_in_eval_mode_is_expected_anything_else_is_not():
    import torch.nn as nn

    from fourd.pipeline.quiet import eval_modules_expected

    system = nn.Module()
    system.stage1, system.prior = nn.Linear(2, 2).eval(), nn.Linear(2, 2)
    assert eval_modules_expected(system)
    system.prior.eval()
    assert not eval_modules_expected(system)
    assert not eval_modules_expected(nn.Linear(2, 2).eval())


def test_checkpoint_paths_of_a_run_are_absolute(compose, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = compose("train", ["experiment=smoke", "trainer.max_epochs=2", "output_dir=relative_out",
                            f"paths.data_dir={tmp_path / 'data'}", "logger=csv"])
    result = train(cfg)
    assert all(Path(result[k]).is_absolute() and Path(result[k]).is_file() for k in ("last", "best"))
    assert Path(result["run_dir"]).is_absolute()


# ------------------------------------------------------------------------------- tags, config tree, test stage
def test_tags_reach_the_config_the_loggers_and_wandb(compose, tmp_path, capsys):
    cfg = compose("train", ["experiment=smoke", "trainer.max_epochs=1", "tags=[baseline,cpu]", "logger=csv",
                            f"output_dir={tmp_path}", f"paths.data_dir={tmp_path / 'data'}"])
    assert list(compose("train", ["logger=wandb", "tags=[a,b]"]).logger.wandb.tags) == ["a", "b"]
    run = Path(train(cfg, tmp_path / "run")["run_dir"])
    assert yaml.safe_load((run / "config.yaml").read_text())["tags"] == ["baseline", "cpu"]
    assert "baseline" in str(yaml.safe_load((run / "csv" / "hparams.yaml").read_text())["tags"])
    # the config tree: saved in the run folder and printed (print_config=true, the default)
    tree = (run / "config_tree.txt").read_text()
    assert all(section in tree for section in ("model", "dataset", "trainer", "paths")) and "baseline" in tree
    assert tree in capsys.readouterr().out
    with pytest.raises(Exception, match="tags=abc"):  # a bare string is not a list: refused at composition
        compose("train", ["tags=abc"])
    with pytest.raises(ConfigError, match=r"tags=\['a', ' '\]: must be a list of non-empty strings"):
        train(compose("train", ["tags=[a,' ']"]), tmp_path / "bad")


def test_test_after_fit_logs_the_test_split_metrics(compose, tmp_path):
    cfg = compose("train", ["experiment=smoke", "trainer.max_epochs=2", "train.test_after_fit=true", "logger=csv",
                            f"output_dir={tmp_path}", f"paths.data_dir={tmp_path / 'data'}", "print_config=false"])
    result = train(cfg, tmp_path / "run")
    assert set(result["test_metrics"]) >= {"test/sdf_l1"} and result["optimized_metric_name"] == "val/sdf_l1"
    assert "test/sdf_l1" in (tmp_path / "run" / "csv" / "metrics.csv").read_text().splitlines()[0]
    assert train(compose("train", ["experiment=smoke", "trainer.max_epochs=1", f"output_dir={tmp_path}",
                                   f"paths.data_dir={tmp_path / 'data'}", "print_config=false"]),
                 tmp_path / "run2")["test_metrics"] is None
