"""benchmarks/device_check.sh's driver in its tiny mode on the CPU: every GPU part says SKIP, the rest runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.slow
@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the CPU-only behaviour")
def test_device_check_tiny_on_cpu(tmp_path):
    proc = subprocess.run([sys.executable, "benchmarks/device_check.py", "--tiny", "--out", str(tmp_path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    table = (tmp_path / "device_check.md").read_text()
    assert table in proc.stdout  # the one table, printed
    rows = {line.split("|")[1].strip(): line.split("|")[2].strip() for line in table.splitlines()[2:]}
    for part in ("CUDA-marked tests", "metrics, GPU", "generation speed, GPU"):
        assert rows[part] == "SKIP", rows
    assert "no CUDA device" in table
    for part in ("metrics, CPU", "generation speed, CPU (--quick)", "training, sdf", "training, deformation",
                 "training, diffusion"):
        assert rows[part] == "ok", rows
    assert (tmp_path / "runs" / "diffusion" / "checkpoints" / "last.ckpt").is_file()  # chained from stage 1
    assert (tmp_path / "generation_speed_cpu.log").read_text().strip()


def test_device_check_script_refuses_without_fourd(tmp_path):
    """The shell wrapper says what is missing instead of failing somewhere inside."""
    proc = subprocess.run(["bash", "benchmarks/device_check.sh", "--tiny"], cwd=ROOT, capture_output=True, text=True,
                          env={"PATH": "/usr/bin:/bin", "PYTHON": "/bin/false"}, timeout=60)
    assert proc.returncode == 2 and "cannot import fourd" in proc.stderr
