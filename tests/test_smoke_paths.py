"""The smoke run (experiment=smoke: tiny networks on tiny data, every stage of the quickstart) and the paths group
(project root, data and run folders that do not follow the working directory, <project>/.env, conf/local/)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from fourd.config import ConfigError

REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------------------------ smoke settings
def test_experiment_smoke_is_tiny_and_writes_under_smoke(compose):
    cfg = compose("train", ["experiment=smoke"])
    assert cfg.dataset.name == "synthetic_tiny" and cfg.dataset.generate.preset == "tiny"
    assert cfg.model.net.decoder_hidden == 32 and cfg.model.net.latent_dim == 16
    assert cfg.trainer.max_epochs == 50 and cfg.hardware.threads == 1
    assert Path(cfg.output_dir) == REPO / "outputs" / "smoke"
    paper = compose("train", [])
    assert paper.model.net.decoder_hidden > 32 and paper.dataset.name == "synthetic"


@pytest.mark.parametrize("model,key,value", [("deformation", "model.net.num_parts", 4),
                                             ("diffusion", "model.prior.width", 32)])
def test_smoke_sizes_follow_the_model(compose, model, key, value):
    from omegaconf import OmegaConf

    cfg = compose("train", ["experiment=smoke", f"model={model}"])
    assert OmegaConf.select(cfg, key) == value


def test_smoke_wins_over_an_experiment_and_the_command_line_over_smoke(compose):
    cfg = compose("train", ["experiment=quickstart_sdf", "smoke=tiny"])
    assert cfg.trainer.max_epochs == 50 and cfg.model.net.decoder_hidden == 32
    assert compose("train", ["experiment=smoke", "trainer.max_epochs=2"]).trainer.max_epochs == 2


def test_quickstart_experiment_smoke_overlays_conf_quickstart():
    from fourd.pipeline.quickstart import load_config, stage_overrides

    cfg = load_config(["experiment=smoke"])
    assert cfg.run_name == "smoke" and cfg.dataset == "synthetic_tiny"
    assert "smoke=tiny" in stage_overrides(cfg, "diffusion")
    assert load_config(["experiment=smoke", "samples.num_samples=3"]).samples.num_samples == 3
    with pytest.raises(ConfigError, match="experiment='nope'.*no conf/quickstart/nope.yaml.*smoke"):
        load_config(["experiment=nope"])
    with pytest.raises(ConfigError, match="sampels"):
        load_config(["sampels.num_samples=3"])


def test_smoke_quickstart_writes_every_output_from_another_folder(tmp_path):
    """``python -m fourd.pipeline.quickstart experiment=smoke`` run from an unrelated folder: every stage and output,
    in the run folder the paths group names (here moved by $FOURD_OUTPUT_DIR / $FOURD_DATA_DIR), nothing in the
    working directory."""
    cwd = tmp_path / "elsewhere"
    cwd.mkdir()
    env = {**os.environ, "FOURD_DATA_DIR": str(tmp_path / "data"), "FOURD_OUTPUT_DIR": str(tmp_path / "out"),
           "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    proc = subprocess.run([sys.executable, "-m", "fourd.pipeline.quickstart", "experiment=smoke"], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert list(cwd.iterdir()) == []
    (run,) = (tmp_path / "out" / "smoke").iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert set(summary["stages"]) == {"sdf", "deformation", "diffusion", "diffusion_conditional"}
    for key in ("samples_preview", "retarget_preview"):
        assert Path(summary[key]).is_file(), key
    assert (run / "index.html").is_file()  # the gallery, written after summary.json (it reads it)
    assert Path(summary["conditional"]["preview"]).is_file()
    assert (tmp_path / "data" / "synthetic_tiny").is_dir()


# ------------------------------------------------------------------------------------------------------ paths
def test_paths_do_not_follow_the_working_directory(compose, tmp_path, monkeypatch):
    monkeypatch.delenv("FOURD_DATA_DIR", raising=False)
    monkeypatch.delenv("FOURD_OUTPUT_DIR", raising=False)
    monkeypatch.delenv("FOURD_ROOT", raising=False)
    monkeypatch.chdir(tmp_path)
    cfg = compose("train", [])
    assert Path(cfg.paths.root_dir) == REPO
    assert Path(cfg.output_dir) == REPO / "outputs"
    assert Path(cfg.dataset.data_dir) == REPO / "data" / "synthetic"
    assert Path(cfg.dataset.cache_dir) == REPO / "data" / "cache" / "synthetic"
    assert Path(compose("preprocess", []).output_dir) == REPO / "outputs"
    assert Path(compose("evaluate", ["command=encode"]).output_dir) == REPO / "outputs"


def test_paths_move_with_environment_variables(compose, tmp_path, monkeypatch):
    monkeypatch.setenv("FOURD_DATA_DIR", str(tmp_path / "big"))
    monkeypatch.setenv("FOURD_OUTPUT_DIR", str(tmp_path / "runs"))
    monkeypatch.delenv("DT4D_ROOT", raising=False)
    cfg = compose("train", ["dataset=deformingthings4d"])
    assert Path(cfg.dataset.data_dir) == tmp_path / "big" / "DeformingThings4D"
    assert Path(cfg.output_dir) == tmp_path / "runs"


def test_project_env_file_is_read_without_replacing_set_variables(tmp_path, monkeypatch):
    from fourd.config import load_project_env, project_root

    (tmp_path / ".env").write_text("FOURD_TEST_FROM_ENV=from-file\nFOURD_TEST_ALREADY=from-file\n")
    monkeypatch.setenv("FOURD_ROOT", str(tmp_path))
    monkeypatch.setenv("FOURD_TEST_ALREADY", "from-shell")
    monkeypatch.delenv("FOURD_TEST_FROM_ENV", raising=False)
    assert project_root() == str(tmp_path.resolve())
    assert load_project_env() == str(tmp_path.resolve() / ".env")
    try:
        assert os.environ["FOURD_TEST_FROM_ENV"] == "from-file"
        assert os.environ["FOURD_TEST_ALREADY"] == "from-shell"
    finally:
        os.environ.pop("FOURD_TEST_FROM_ENV", None)


def test_local_config_is_git_ignored_and_read(compose):
    local = REPO / "conf" / "local" / "default.yaml"
    if local.exists():
        pytest.skip("conf/local/default.yaml exists: a user's own defaults")
    ignored = subprocess.run(["git", "check-ignore", "-q", str(local)], cwd=REPO)
    assert ignored.returncode == 0
    assert subprocess.run(["git", "check-ignore", "-q", ".env"], cwd=REPO).returncode == 0
    local.write_text("# @package _global_\ntrainer:\n  max_epochs: 7\n")
    try:
        assert compose("train", []).trainer.max_epochs == 7
        assert compose("train", ["trainer.max_epochs=3"]).trainer.max_epochs == 3
    finally:
        local.unlink()
