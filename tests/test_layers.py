"""The package's layers are a checked contract (pyproject.toml, ``[tool.importlinter]``): no import runs back up the
layers and no sibling modules import each other in a circle. The contract holds, and it catches each kind of break."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT = "from importlinter.cli import lint_imports_command; lint_imports_command()"


def lint(cwd: Path, package_parent: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(package_parent)}
    return subprocess.run([sys.executable, "-c", LINT, "--no-cache"], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env=env)


def test_the_layers_contract_holds():
    out = lint(ROOT, ROOT)
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-3000:]
    assert "Contracts: 2 kept, 0 broken." in out.stdout


@pytest.mark.parametrize("module,line,broken", [
    ("fourd/nn/skinning.py", "import fourd.pipeline.generate", "no import runs back up the layers"),  # up
    ("fourd/data/synthetic/config.py", "import fourd.data.synthetic.humans", "no import circle"),  # a circle
    ("fourd/eval/tables.py", "import fourd.eval.generation", "no import circle"),  # one inside a layer
])
def test_the_contract_catches_a_break(tmp_path, module, line, broken):
    shutil.copytree(ROOT / "fourd", tmp_path / "fourd", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    path = tmp_path / module
    path.write_text(path.read_text() + f"\n{line}  # noqa\n")
    out = lint(tmp_path, tmp_path)
    assert out.returncode == 1, out.stdout[-3000:]
    verdicts = {line.rsplit(" ", 1)[0]: line.rsplit(" ", 1)[1] for line in out.stdout.splitlines()
                if line.endswith((" KEPT", " BROKEN"))}
    assert [v for k, v in verdicts.items() if k.startswith(broken)] == ["BROKEN"], out.stdout[-3000:]
