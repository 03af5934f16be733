"""Checkpoints are data, never code.

Every object fourd builds from a file (a checkpoint's stored config, a stage-1 config embedded in a stage-2
checkpoint) goes through :func:`instantiate`: every ``_target_`` in the config, at any depth and in ``_partial_``
nodes too, must be on :data:`ALLOWED_TARGETS`, and no string may hold an OmegaConf interpolation (``${...}``;
stored configs are resolved when they are written). Both are checked *before* anything is imported or built, so a
crafted checkpoint naming ``builtins.open`` or ``os.system`` is refused with a `CheckpointError` that names the
file and the target. Files are read with ``torch.load(weights_only=True)``, which unpickles no objects.

A project that adds a class that configs build registers it with :func:`allow_target`; a checkpoint cannot.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any, Dict, Iterable, Optional

import torch

__all__ = ["ALLOWED_TARGETS", "CheckpointError", "allow_target", "check_targets", "instantiate", "read_checkpoint",
           "checkpoint_file", "file_sha256"]

#: the classes a stored config may name: the project's own systems and networks, and the optimisers and
#: learning-rate schedulers the configs use (the test suite checks every ``_target_`` under conf/ is here)
ALLOWED_TARGETS = {
    "fourd.systems.sdf.SDFModule",
    "fourd.systems.deformation.DeformationModule",
    "fourd.systems.diffusion.LatentDiffusionModule",
    "fourd.nn.shape.SDFNet",
    "fourd.nn.deformation.DeformationNet",
    "fourd.nn.motion.learned.LearnedMotion",
    "fourd.nn.motion.keyframes.KeyframeMotion",
    "fourd.nn.prior.PriorTransformer",
    "fourd.nn.condition.PointCloudEncoder",
    "fourd.diffusion.GaussianDiffusion",
    "torch.optim.Adam",
    "torch.optim.AdamW",
    "torch.optim.SGD",
    "torch.optim.lr_scheduler.StepLR",
    "torch.optim.lr_scheduler.MultiStepLR",
    "torch.optim.lr_scheduler.ExponentialLR",
    "torch.optim.lr_scheduler.CosineAnnealingLR",
    "torch.optim.lr_scheduler.OneCycleLR",
    "torch.optim.lr_scheduler.LinearLR",
}


class CheckpointError(ValueError):
    """A checkpoint (or a config read from a file) that fourd refuses: unreadable, foreign, unsafe or mismatched.
    The message names the file and what is wrong."""


def allow_target(name: str) -> None:
    """Put a dotted class name on the allowlist (for code that extends fourd; never called with data from files)."""
    ALLOWED_TARGETS.add(str(name))


def _walk(node: Any, where: str) -> Iterable[tuple]:
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _walk(value, f"{where}.{key}" if where else str(key))
        if "_target_" in node:
            yield where or "<root>", node["_target_"]
    elif isinstance(node, (list, tuple)):
        for i, value in enumerate(node):
            yield from _walk(value, f"{where}[{i}]")
    elif isinstance(node, str) and "${" in node:
        yield where, ("interpolation", node)


def check_targets(config: Any, source: str) -> None:
    """Raise `CheckpointError` naming ``source`` unless every ``_target_`` in ``config`` (plain dicts and lists,
    any depth) is a string on the allowlist and no string holds an interpolation."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(config, (DictConfig, ListConfig)):
        config = OmegaConf.to_container(config, resolve=False)
    for where, target in _walk(config, ""):
        if isinstance(target, tuple):
            raise CheckpointError(f"{source}: {where} holds an interpolation {target[1]!r}; stored configs must be "
                                  "plain values")
        if not isinstance(target, str) or target not in ALLOWED_TARGETS:
            raise CheckpointError(f"{source}: {where}._target_ = {target!r} is not on fourd's allowlist of classes "
                                  "a stored config may build (fourd.checkpoints.ALLOWED_TARGETS); refusing to load it")


def instantiate(config: Dict[str, Any], source: str, *, trusted: bool = False, **kwargs):
    """``hydra.utils.instantiate(config, **kwargs)`` after :func:`check_targets` (``kwargs`` are trusted objects;
    ``trusted=True``: a live config from the command line, not checked). A `CheckpointError` or missing file met
    while building (stage 2 loading its stage-1 checkpoints) is raised as itself, not wrapped by Hydra."""
    import hydra
    from hydra.errors import InstantiationException

    if not trusted:
        check_targets(config, source)
    try:
        return hydra.utils.instantiate(config, **kwargs)
    except InstantiationException as exc:
        cause = exc.__cause__
        while isinstance(cause, InstantiationException):
            cause = cause.__cause__
        if isinstance(cause, (CheckpointError, FileNotFoundError)):
            raise cause from None
        raise


def checkpoint_file(path, *, prefer: str = "best") -> Path:
    """A ``.ckpt`` file, or a run folder's checkpoint: its one ``checkpoints/best-*.ckpt`` (``prefer="best"``) or
    ``last.ckpt``. A folder with several best checkpoints is an error listing them (never the newest by mtime)."""
    if prefer not in ("best", "last"):
        raise ValueError(f"prefer must be 'best' or 'last', got {prefer!r}")
    p = Path(path)
    if p.is_dir():
        ckdir = p / "checkpoints" if (p / "checkpoints").is_dir() else p
        best = sorted(ckdir.glob("best-*.ckpt"))
        if prefer == "best" and len(best) > 1:
            raise CheckpointError(f"{path}: {len(best)} best checkpoints ({', '.join(b.name for b in best)}); name the "
                                  "file you mean")
        p = best[0] if prefer == "best" and best else ckdir / "last.ckpt"
    if not p.is_file():
        raise FileNotFoundError(f"checkpoint {str(path)!r}: {p} does not exist")
    return p


def file_sha256(path) -> str:
    """The sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_checkpoint(path, *, map_location="cpu", expected_target: Optional[str] = None) -> Dict[str, Any]:
    """Read a fourd checkpoint file safely and check it: a dict with ``state_dict`` (tensors) and ``fourd_config``
    whose model config (the part that is ever built) names only allowed targets; ``expected_target``: the class its ``model._target_`` must name.
    Anything else is a one-line `CheckpointError` naming the file."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    if path.stat().st_size == 0:
        raise CheckpointError(f"{path}: empty file, not a checkpoint")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises many types for a bad or truncated file
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {first[:200]})") from None
    if not isinstance(ckpt, dict) or not isinstance(ckpt.get("fourd_config"), dict):
        raise CheckpointError(f"{path}: not a fourd checkpoint (no 'fourd_config')")
    state = ckpt.get("state_dict")
    if not isinstance(state, dict) or not state or not all(torch.is_tensor(v) for v in state.values()):
        raise CheckpointError(f"{path}: holds no weights ('state_dict' missing, empty or not tensors)")
    model = ckpt["fourd_config"].get("model")
    if not isinstance(model, dict) or "_target_" not in model:
        raise CheckpointError(f"{path}: its fourd_config has no model._target_")
    check_targets(model, f"{path} (model)")  # the only part of the run config fourd ever builds
    for key, section in (ckpt.get("stage1") or {}).items():
        check_targets(section.get("config") if isinstance(section, dict) else section, f"{path} (stage1.{key})")
    if expected_target is not None and model["_target_"] != expected_target:
        raise CheckpointError(f"{path}: holds a {model['_target_'].rsplit('.', 1)[-1]}, expected a "
                              f"{expected_target.rsplit('.', 1)[-1]}")
    return ckpt
