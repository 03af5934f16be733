"""docs/make_readme_picture.py draws a quickstart run's exported samples, and refuses a run without any."""

from __future__ import annotations


from pathlib import Path

import numpy as np
import pytest

from fourd.io.export import export_sequence

from conftest import load_script, moving_shape

SCRIPT = Path(__file__).resolve().parents[1] / "docs" / "make_readme_picture.py"


def _script():
    return load_script(SCRIPT)


def test_picture_of_a_run_samples(tmp_path):
    import imageio.v3 as iio

    run = tmp_path / "outputs" / "quickstart" / "2026-01-01_00-00-00"
    for i, kind in enumerate(["sphere", "box"]):
        export_sequence(moving_shape(kind, 5, i), run / "samples", f"sample_{i:03d}", formats=["npz"])
    pic = _script()
    assert pic.newest_run(tmp_path / "outputs") == run
    gif, png = pic.make_picture(run, tmp_path / "docs", size=48, frames=3)
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == 5 and frames.shape[2] == 2 * 48  # every frame, two samples side by side
    assert not np.all(frames[0] == frames[-1])  # it moves
    assert iio.imread(png).shape[1] == 3 * 48


def test_no_samples_is_an_error(tmp_path):
    pic = _script()
    with pytest.raises(FileNotFoundError, match="run the quickstart first"):
        pic.newest_run(tmp_path)
    (tmp_path / "run" / "samples").mkdir(parents=True)
    with pytest.raises(FileNotFoundError, match="no sample_"):
        pic.make_picture(tmp_path / "run", tmp_path / "docs")
