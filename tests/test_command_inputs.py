"""User inputs of the generation commands met through evaluate.py: a bad resolution and an all-failed run exit
non-zero, two user meshes with one file name keep both outputs, a small condition cloud is resampled with a warning."""

import logging
import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from conftest import REPO


@pytest.mark.parametrize("command", ["sample", "retarget"])
def test_bad_resolution_exits_non_zero_naming_the_key(tmp_path, command):
    args = {"sample": ["command.checkpoint=none.ckpt"],
            "retarget": ["command.deformation=none.ckpt", "command.shape=a.obj", "command.motion=b.npz"]}[command]
    res = subprocess.run([sys.executable, "evaluate.py", f"command={command}", *args, "command.resolution=-4",
                          f"hydra.run.dir={tmp_path}"], cwd=REPO, capture_output=True, text=True, timeout=120,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode != 0
    assert "command.resolution=-4: must be an integer >= 2" in res.stderr


def test_every_sample_failing_is_an_error(compose, tiny_checkpoints, tmp_path, monkeypatch):
    from fourd.pipeline.commands import run_command
    from fourd.pipeline.commands import sample as sample_cmd

    real = sample_cmd.generate

    def no_surface(*args, **kwargs):
        out = real(*args, **kwargs)
        for s in out:
            s.sequence, s.error = None, "the SDF has no zero level set"
        return out

    monkeypatch.setattr(sample_cmd, "generate", no_surface)
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion']}",
                               "command.num_samples=2", "command.num_frames=3", "command.resolution=16"])
    with pytest.raises(RuntimeError, match="all 2 samples failed"):
        run_command(cfg, tmp_path)
    assert (tmp_path / "summary.json").is_file()


def test_two_user_meshes_with_one_file_name_keep_both(compose, tiny_checkpoints, tmp_path):
    from fourd.pipeline.commands import run_command

    paths = []
    for folder, size in (("a", 1.0), ("b", 2.0)):
        mesh = trimesh.creation.box(extents=(size, 0.5, 0.3)).subdivide()
        (tmp_path / folder).mkdir()
        mesh.export(tmp_path / folder / "bear.obj")
        paths.append(tmp_path / folder / "bear.obj")
    dataset = [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]
    cfg = compose("evaluate", ["command=retarget", f"command.deformation={tiny_checkpoints['deformation']}",
                               f"command.shape=['{paths[0]}','{paths[1]}']", "command.motion=sphere00_move0",
                               "command.motion_points=64", "command.formats=[npz]", "command.preview_frames=2",
                               "command.preview_size=32"] + dataset)
    result = run_command(cfg, tmp_path / "out")
    names = [r["name"] for r in result["results"]]
    assert names == ["bear__sphere00_move0", "bear_2__sphere00_move0"]
    extents = []
    for name in names:
        with np.load(tmp_path / "out" / "retarget" / f"{name}.npz") as data:
            extents.append(float(np.ptp(data["vertices"][0][:, 0])))
    assert extents[1] > 1.5 * extents[0]  # two different outputs, in each user's own frame


def test_small_condition_cloud_is_resampled_with_a_warning(tmp_path, caplog):
    from fourd.pipeline.commands.sample import condition_from_file

    pts = np.random.default_rng(0).normal(size=(100, 3))
    np.savetxt(tmp_path / "few.xyz", pts)
    with caplog.at_level(logging.WARNING):
        c = condition_from_file(tmp_path / "few.xyz", num_points=256, box_size=0.9, seed=0)
    assert c.shape == (256, 3)
    assert "has 100 points, fewer than command.condition_points=256" in caplog.text
    assert len(np.unique(c, axis=0)) == 100  # every point kept
