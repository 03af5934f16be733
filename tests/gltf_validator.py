"""The Khronos glTF validator (npm ``gltf-validator``) run through node, for tests; ``None`` where it is absent.

Looked for in ``NODE_PATH``, ``<venv>/node/node_modules`` (where docs/export.md installs it:
``npm install --prefix .venv/node gltf-validator``; ``.ci/run`` does not) and npm's global root.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from functools import lru_cache
from pathlib import Path
from typing import Optional, Tuple

_SCRIPT = """
const v = require('gltf-validator'); const fs = require('fs');
v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))
  .then(r => console.log(JSON.stringify(r.issues)))
  .catch(e => { console.error(String(e)); process.exit(2); });
"""


@lru_cache(maxsize=None)
def find() -> Tuple[Optional[dict], str]:
    """``(environment for node, "")`` when node and gltf-validator are found, else ``(None, why not)``."""
    node = shutil.which("node")
    if node is None:
        return None, "node is not installed (apt-get install nodejs npm; then npm install -g gltf-validator)"
    paths = [p for p in os.environ.get("NODE_PATH", "").split(os.pathsep) if p]
    paths.append(str(Path(sys.prefix) / "node" / "node_modules"))
    npm = shutil.which("npm")
    if npm:
        root = subprocess.run([npm, "root", "-g"], capture_output=True, text=True, timeout=60)
        if root.returncode == 0 and root.stdout.strip():
            paths.append(root.stdout.strip())
    env = dict(os.environ, NODE_PATH=os.pathsep.join(paths))
    probe = subprocess.run([node, "-e", "require.resolve('gltf-validator')"], env=env, capture_output=True,
                           timeout=60)
    if probe.returncode != 0:
        return None, f"npm package gltf-validator not found in {paths} (npm install -g gltf-validator)"
    return env, ""


def validate(path) -> dict:
    """The validator's ``issues`` for ``path``: ``numErrors``, ``numWarnings``, ``messages`` (list of dicts)."""
    env, why = find()
    if env is None:
        raise RuntimeError(why)
    out = subprocess.run(["node", "-e", _SCRIPT, str(path)], env=env, capture_output=True, text=True, timeout=120)
    if out.returncode != 0:
        raise RuntimeError(f"gltf-validator failed on {path}: {out.stderr}")
    return json.loads(out.stdout)
