"""Checkpoints are data, never code.

Every object fourd builds from a file (a checkpoint's stored config, a stage-1 config embedded in a stage-2
checkpoint) goes through :func:`instantiate`: every ``_target_`` in the config, at any depth and in ``_partial_``
nodes too, must be on :data:`ALLOWED_TARGETS`, and no string may hold an OmegaConf interpolation (``${...}``;
stored configs are resolved when they are written). Both are checked *before* anything is imported or built, so a
crafted checkpoint naming ``builtins.open`` or ``os.system`` is refused with a `CheckpointError` that names the
file and the target. Files are read with ``torch.load(weights_only=True)``, which unpickles no objects.

Every other section of a stored config (``dataset``, ``task``, ...) gets the same checks, so a section a command
reads is plain data; ``callbacks`` and ``logger`` (Lightning classes, never built from a file) get the interpolation
check. Before anything is read, a file's unpacked size is checked against ``limits.checkpoint_gib``
(:func:`set_checkpoint_limit`); before anything is allocated, the stored system is built on PyTorch's ``meta``
device (no memory) and its weight names and shapes compared with the file's, so a stored width that does not match
the weights is refused by name instead of allocating the network it describes.

A project that adds a class that configs build registers it with :func:`allow_target`; a checkpoint cannot.
"""

from __future__ import annotations

import hashlib
import os
import stat
import zipfile
from pathlib import Path
from typing import Any, Dict, Iterable, Optional

import torch

from fourd.config import CheckpointError, ConfigError, LimitsConfig, check_network_sizes
from fourd.upgrade import upgrade_checkpoint

__all__ = ["ALLOWED_TARGETS", "CheckpointError", "allow_target", "check_targets", "instantiate", "read_checkpoint",
           "checkpoint_file", "checkpoint_limit_bytes", "file_sha256", "set_checkpoint_limit", "unpacked_size",
           "weights_mismatch"]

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


#: the unpacked size (bytes) above which a checkpoint is refused unread; `set_checkpoint_limit` sets it from the
#: run config's ``limits.checkpoint_gib`` (train.py and evaluate.py do, before any checkpoint is read)
_LIMIT = {"bytes": int(LimitsConfig().checkpoint_gib * 2**30)}

#: sections of a stored run config that name Lightning classes and are never built from a file
_NEVER_BUILT = ("callbacks", "logger")


def set_checkpoint_limit(gib: float) -> None:
    """Refuse checkpoints that unpack to more than ``gib`` GiB (``limits.checkpoint_gib``)."""
    if isinstance(gib, bool) or not gib > 0:
        raise ConfigError("limits.checkpoint_gib", gib, "must be > 0")
    _LIMIT["bytes"] = int(float(gib) * 2**30)


def checkpoint_limit_bytes() -> int:
    """The unpacked size, in bytes, above which a checkpoint is refused (``limits.checkpoint_gib``)."""
    return _LIMIT["bytes"]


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
        yield where, ("an interpolation", node)
    elif isinstance(node, str) and node == "???":
        yield where, ("a missing value", node)


def check_targets(config: Any, source: str) -> None:
    """Raise `CheckpointError` naming ``source`` unless every ``_target_`` in ``config`` (plain dicts and lists,
    any depth) is a string on the allowlist and no string holds an interpolation or is a missing value (``???``)."""
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(config, (DictConfig, ListConfig)):
        config = OmegaConf.to_container(config, resolve=False)
    for where, target in _walk(config, ""):
        if isinstance(target, tuple):
            raise CheckpointError(f"{source}: {where} holds {target[0]} {target[1]!r}; stored configs must be "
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
            shown = ", ".join(b.name for b in best[:3]) + (f", ... and {len(best) - 3} more" if len(best) > 3 else "")
            raise CheckpointError(f"{path}: {len(best)} best checkpoints ({shown}); name the file you mean")
        p = best[0] if prefer == "best" and best else ckdir / "last.ckpt"
    regular_file(p, f"checkpoint {str(path)!r}: {p}")
    return p


def regular_file(path, what: str) -> os.stat_result:
    """``os.stat`` of ``path`` if it is a regular file (links followed); a missing one is `FileNotFoundError`, a
    FIFO, device, socket or folder a `CheckpointError`, each starting with ``what``."""
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise FileNotFoundError(f"{what} does not exist") from None
    except OSError as exc:
        raise CheckpointError(f"{what}: cannot read it ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        from fourd.files import file_kind

        raise CheckpointError(f"{what} is {file_kind(info.st_mode)}, not a checkpoint file")
    return info


def unpacked_size(path, size: Optional[int] = None) -> int:
    """Bytes a checkpoint unpacks to: the sum of its zip members' uncompressed sizes (torch's format), or the file
    size for anything else. Reads the zip directory only."""
    size = os.stat(path).st_size if size is None else size
    try:
        with zipfile.ZipFile(path) as zf:
            return sum(info.file_size for info in zf.infolist())
    except (zipfile.BadZipFile, OSError, ValueError):
        return size


def file_sha256(path) -> str:
    """The sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_checkpoint(path, *, map_location="cpu", expected_target: Optional[str] = None,
                    strict: bool = True) -> Dict[str, Any]:
    """Read a fourd checkpoint file safely and check it: a regular file that unpacks to at most
    ``limits.checkpoint_gib``; a dict with ``state_dict`` (tensors) and ``fourd_config``, every section of which
    names only allowed targets and holds no interpolation; network sizes that are positive integers; weights whose
    names and shapes are those of the system its config builds (built first on the ``meta`` device, allocating
    nothing). A checkpoint of an earlier layout is translated (`fourd.upgrade`) after its targets are checked and
    before it is built. ``expected_target``: the class its ``model._target_`` must name. ``strict=False``
    (Lightning's ``load_from_checkpoint(strict=False)``): weights the network lacks, or the file lacks, are allowed; a
    shared weight of another shape is still refused. Anything else is a one-line `CheckpointError` naming the
    file."""
    path = Path(path)
    try:
        info = regular_file(path, str(path))
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint file") from None
    if info.st_size == 0:
        raise CheckpointError(f"{path}: empty file, not a checkpoint")
    size = unpacked_size(path, info.st_size)
    if size > _LIMIT["bytes"]:
        raise CheckpointError(f"{path}: unpacks to {size / 2**30:.2f} GiB, more than limits.checkpoint_gib="
                              f"{_LIMIT['bytes'] / 2**30:g}; refusing to read it (raise the limit if it is yours)")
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
    config = ckpt["fourd_config"]
    model = config.get("model")
    if not isinstance(model, dict) or "_target_" not in model:
        raise CheckpointError(f"{path}: its fourd_config has no model._target_")
    check_targets(model, f"{path} (model)")
    for key, section in config.items():  # every other section a command may read is plain data too
        if key == "model":
            continue
        if key in _NEVER_BUILT:
            _check_plain_strings(section, f"{path} ({key})")
        else:
            check_targets(section, f"{path} ({key})")
    stage1 = ckpt.get("stage1")
    if stage1 is not None and not isinstance(stage1, dict):
        raise CheckpointError(f"{path}: its stage1 section is a {type(stage1).__name__}, not a mapping")
    for key, section in (stage1 or {}).items():  # network configs, provenance, the dataset each was trained on
        check_targets(section, f"{path} (stage1.{key})")
    upgraded = upgrade_checkpoint(ckpt, str(path))  # an earlier layout, translated before anything is built from it
    if upgraded is not ckpt:
        ckpt, model, stage1 = upgraded, upgraded["fourd_config"]["model"], upgraded.get("stage1")
        check_targets(model, f"{path} (model, upgraded)")
        for key, section in (stage1 or {}).items():
            check_targets(section, f"{path} (stage1.{key}, upgraded)")
    if expected_target is not None and model["_target_"] != expected_target:
        raise CheckpointError(f"{path}: holds a {model['_target_'].rsplit('.', 1)[-1]}, expected a "
                              f"{expected_target.rsplit('.', 1)[-1]}")
    try:
        check_network_sizes(model)
        for key, section in (stage1 or {}).items():
            if isinstance(section, dict):
                check_network_sizes(section.get("config"), f"stage1.{key}.config")
    except ConfigError as exc:
        raise CheckpointError(f"{path}: {exc}") from None
    check_build(ckpt, str(path), strict=strict)
    return ckpt


def _check_plain_strings(node: Any, source: str) -> None:
    for where, target in _walk(node, ""):
        if isinstance(target, tuple):
            raise CheckpointError(f"{source}: {where} holds {target[0]} {target[1]!r}; stored configs must be "
                                  "plain values")


def weights_mismatch(mine: Dict[str, tuple], theirs: Dict[str, tuple]) -> Optional[str]:
    """None when two ``{name: shape}`` maps agree, else a short account naming the first differing weight."""
    if mine == theirs:
        return None
    extra, lacking = sorted(set(theirs) - set(mine)), sorted(set(mine) - set(theirs))
    shape = sorted(k for k in set(mine) & set(theirs) if mine[k] != theirs[k])
    detail = (f"unexpected {extra[0]!r}" if extra else f"missing {lacking[0]!r}" if lacking else
              f"{shape[0]!r} is {theirs[shape[0]]} in the file, {mine[shape[0]]} in the config")
    return f"{detail}; {len(extra)} unexpected, {len(lacking)} missing, {len(shape)} of other shapes"


def check_build(ckpt: Dict[str, Any], source: str, *, strict: bool = True) -> None:
    """Build the system a checked checkpoint's config describes on the ``meta`` device (no memory is allocated)
    and compare its weight names and shapes with the file's ``state_dict``: a `CheckpointError` naming the first
    difference, or the error its config raised while building."""
    from hydra.utils import get_class

    model = ckpt["fourd_config"]["model"]
    try:
        with torch.device("meta"):
            objects = get_class(model["_target_"]).checkpoint_objects(ckpt, source)
            module = instantiate(model, f"{source} (model)", **objects)
    except CheckpointError:
        raise
    except Exception as exc:  # noqa: BLE001 - whatever a stored config makes a constructor raise is the file's fault
        cause = exc
        while cause.__cause__ is not None:
            cause = cause.__cause__
        text = str(cause).strip().splitlines()[0] if str(cause).strip() else ""
        raise CheckpointError(f"{source}: its model config does not build ({type(cause).__name__}: {text[:300]})") \
            from None
    mine = {k: tuple(v.shape) for k, v in module.state_dict().items()}
    theirs = {k: tuple(v.shape) for k, v in ckpt["state_dict"].items()}
    if not strict:  # strict=False: only the weights both hold must agree
        shared = set(mine) & set(theirs)
        mine = {k: v for k, v in mine.items() if k in shared}
        theirs = {k: v for k, v in theirs.items() if k in shared}
    problem = weights_mismatch(mine, theirs)
    if problem is not None:
        raise CheckpointError(f"{source}: its weights do not match the network its config builds ({problem})")
