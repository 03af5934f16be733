"""benchmarks/sample_motion.py: a motion code's size, a mesh's motion and the nearest shape, against loops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from conftest import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "sample_motion.py"


@pytest.fixture(scope="module")
def bench():
    return load_script(SCRIPT)


def test_code_motion_size_matches_a_loop_and_ignores_unused_parts(bench):
    rng = np.random.default_rng(0)
    motion = rng.normal(size=(3, 4, 6 * 5))
    usage = rng.dirichlet(np.ones(4), size=3)
    ref = [sum(usage[s, k] * max(np.linalg.norm(motion[s, k, 6 * f: 6 * f + 3]) for f in range(5)) for k in range(4))
           for s in range(3)]
    np.testing.assert_allclose(bench.code_motion_size(motion, usage), ref, rtol=1e-12)
    usage[:, 0], motion[:, 0] = 0.0, 100.0  # an unused part's code, however large, moves nothing
    assert bench.code_motion_size(motion, usage).max() < 100 * 0.5
    with pytest.raises(ValueError, match="6 numbers per keyframe"):
        bench.code_motion_size(motion[..., :-1], usage)


def test_mesh_motion_size_and_nearest(bench):
    frames = np.zeros((3, 2, 3))
    frames[1, :, 0] = [0.1, 0.3]  # mean displacement 0.2 at frame 1
    frames[2, :, 1] = [0.05, 0.05]
    assert bench.mesh_motion_size(frames) == pytest.approx(0.2)
    ref = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 1.0]])
    std = np.array([10.0, 1.0])  # in units of std, (10, 0) is as close as (0, 1)
    np.testing.assert_array_equal(bench.nearest(np.array([[9.0, 0.6], [0.0, 0.4]]), ref, std), [1, 0])
