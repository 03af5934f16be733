"""The commands of ``evaluate.py``: module ``<name>`` here has ``run(cfg, run_dir) -> dict`` for ``command=<name>``,
and may have ``check(cfg)``: the checks of its settings that need no file, run before anything is read or written.

Every command checks its settings and reads its inputs (checkpoints, user files) before it writes anything, and
makes the run folder only then: a refused input leaves no folder behind. Shared here: the device rule, the checks of
user files and settings, and the dataset a checkpoint was trained on (`stored_dataset`).
"""

from __future__ import annotations

import importlib
import json
import math
import zipfile
from pathlib import Path
from typing import Iterable, Optional, Sequence

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from fourd.config import ConfigError, InputError, check_size
from fourd.pipeline.training import configure_torch, run_directory


def command_device(cfg: DictConfig) -> str:
    """The torch device every command runs on, from the ``hardware`` group (the one device rule of train.py and
    evaluate.py): accelerator ``cpu`` -> "cpu"; ``gpu`` / ``cuda`` -> "cuda" (an error without CUDA); ``auto`` ->
    CUDA when available, else the CPU."""
    acc = str(cfg.hardware.accelerator)
    if acc == "cpu":
        return "cpu"
    if acc in ("gpu", "cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("hardware.accelerator", acc, "CUDA is not available (use hardware=cpu)")
        return "cuda"
    if acc == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    raise ConfigError("hardware.accelerator", acc, "must be cpu, gpu or auto for evaluate.py")


def run_command(cfg: DictConfig, run_dir: Optional[Path] = None) -> dict:
    """Run ``cfg.command`` into ``run_dir`` (default: the Hydra run folder) and write ``summary.json`` there."""
    from fourd.checkpoints import set_checkpoint_limit
    from fourd.config import check_evaluate_config
    from fourd.pipeline import quiet

    quiet.configure(cfg.get("verbose", False))

    if cfg.get("command") is None:
        raise ConfigError("command", None, "required: pick what to run with command=<name>, one of "
                                           f"{', '.join(command_names())} (conf/command/<name>.yaml)")
    name = cfg.command.name
    try:
        module = importlib.import_module(f"fourd.pipeline.commands.{name}")
    except ModuleNotFoundError as exc:
        raise ConfigError("command", name, f"no such command (fourd/pipeline/commands/{name}.py)") from exc
    check_evaluate_config(cfg)
    command_device(cfg)
    if hasattr(module, "check"):
        module.check(cfg)
    set_checkpoint_limit(cfg.limits.checkpoint_gib)
    run_dir = Path(run_dir) if run_dir is not None else run_directory(cfg)
    configure_torch(cfg.hardware)
    torch.manual_seed(cfg.seed)
    result = module.run(cfg, run_dir)
    from fourd.pipeline.provenance import write_json

    write_json(run_dir / "summary.json", result)
    return result


def command_names() -> list:
    """The commands evaluate.py can run: the names of conf/command/*.yaml."""
    conf = Path(__file__).resolve().parents[3] / "conf" / "command"
    return sorted(p.stem for p in conf.glob("*.yaml"))


# ------------------------------------------------------------------------------------------ settings
def check_choice(key: str, value, choices: Sequence) -> None:
    if value not in choices:
        raise ConfigError(key, value, f"must be one of {', '.join(map(str, choices))}")


def check_count(key: str, value, *, low: int = 1, optional: bool = False) -> None:
    """An integer >= ``low`` (None passes with ``optional``)."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(key, value, f"must be an integer >= {low}")


def check_number(key: str, value, *, low: float = 0.0, inclusive: bool = False, high: Optional[float] = None) -> None:
    ok = not isinstance(value, bool) and isinstance(value, (int, float)) and math.isfinite(value) and (
        value >= low if inclusive else value > low) and (high is None or value <= high)
    if not ok:
        raise ConfigError(key, value, f"must be a finite number {'>=' if inclusive else '>'} {low}"
                                      + (f" and <= {high}" if high is not None else ""))


def check_resolution(cfg, key: str = "command.resolution") -> None:
    """``command.resolution`` must give a grid (>= 2 samples per axis, at most ``limits.resolution``); checked
    before any checkpoint is loaded."""
    value = cfg.command.resolution
    if isinstance(value, bool) or not isinstance(value, int) or value < 2:
        raise ConfigError(key, value, "must be an integer >= 2 (grid samples per axis)")
    check_size(key, value, int(cfg.limits.resolution), "limits.resolution", low=2)


def check_formats(key: str, formats, *, allowed: Optional[Iterable[str]] = None) -> None:
    from fourd.io.export import EXPORT_FORMATS

    allowed = tuple(allowed or EXPORT_FORMATS)
    formats = list(formats) if not isinstance(formats, str) else [formats]
    unknown = [f for f in formats if f not in allowed]
    if not formats or unknown:
        raise ConfigError(key, formats, f"each format must be one of {', '.join(allowed)}")


def check_sampler_overrides(cfg, key: str = "command.sampler") -> dict:
    """The non-null ``command.sampler`` overrides, checked for what needs no checkpoint (the steps against the
    checkpoint's schedule: `fourd.pipeline.generate.check_sampler`, after loading)."""
    from fourd.pipeline.generate import check_sampler

    node = cfg.command.sampler
    overrides = {k: v for k, v in (OmegaConf.to_container(node, resolve=True) if node is not None else {}).items()
                 if v is not None}
    unknown = sorted(set(overrides) - {"name", "steps", "eta", "guidance_scale"})
    if unknown:
        raise ConfigError(f"{key}.{unknown[0]}", overrides[unknown[0]], "is not a sampler setting (name, steps, "
                                                                        "eta, guidance_scale)")
    check_sampler(overrides, None, key, max_steps=int(cfg.limits.sampler_steps))
    return overrides


# ------------------------------------------------------------------------------------------ user files
def user_file(value, key: str, *, suffixes: Sequence[str], max_bytes: int) -> Path:
    """A file a setting names (a condition cloud, a mesh, a sequence ``.npz``), checked before it is read: it
    exists, is a regular file (not a FIFO or a device such as ``/dev/zero``), has one of ``suffixes`` (any case), a
    text format (.obj, .xyz, .off) is not UTF-16, and its arrays (``.npy``, ``.npz``: read from their headers)
    declare at most ``max_bytes``. `InputError` naming ``key`` otherwise."""
    import os
    import stat

    from fourd.files import file_kind

    path = Path(str(value))
    try:
        info = os.stat(path)
    except FileNotFoundError:
        raise InputError(f"{key}={str(value)!r}: no such file") from None
    except OSError as exc:
        raise InputError(f"{key}={str(value)!r}: cannot read it ({exc.strerror or exc})") from None
    if not stat.S_ISREG(info.st_mode):
        raise InputError(f"{key}={str(value)!r}: is {file_kind(info.st_mode)}, not a file to read")
    if path.suffix.lower() not in tuple(s.lower() for s in suffixes):
        raise InputError(f"{key}={str(value)!r}: not one of the file types {', '.join(suffixes)}")
    if path.suffix.lower() in (".obj", ".xyz", ".off"):
        with open(path, "rb") as fh:
            head = fh.read(4096)
        if head.startswith((b"\xff\xfe", b"\xfe\xff")) or b"\x00" in head:
            raise InputError(f"{key}={str(value)!r}: is UTF-16 or binary, not the ASCII / UTF-8 text a "
                             f"{path.suffix.lower()} file holds")
    declared = declared_bytes(path)
    if declared > max_bytes:
        raise InputError(f"{key}={str(value)!r}: its arrays declare {declared / 2**30:.2f} GiB, more than "
                         f"dataset.max_sequence_gib={max_bytes / 2**30:g}")
    return path


def _npy_bytes(fh) -> int:
    version = np.lib.format.read_magic(fh)
    read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
    shape, _, dtype = read(fh)
    return int(np.prod(shape, dtype=np.float64) * max(dtype.itemsize, 1))


def declared_bytes(path: Path) -> int:
    """Bytes the arrays of a ``.npy`` / ``.npz`` file declare in their headers (real bytes per element); the file
    size for any other file. A header that does not read is an `InputError` naming the file."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npy":
            with open(path, "rb") as fh:
                return _npy_bytes(fh)
        if suffix == ".npz":
            total = 0
            with zipfile.ZipFile(path) as zf:
                for name in zf.namelist():
                    if name.endswith(".npy"):
                        with zf.open(name) as fh:
                            total += _npy_bytes(fh)
            return total
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{path}: not a readable {suffix} file ({exc})") from None
    return path.stat().st_size


def user_array_cap(cfg) -> int:
    """The declared-size cap of user ``.npy`` / ``.npz`` inputs: the datasets' ``dataset.max_sequence_gib``."""
    return int(float(cfg.dataset.max_sequence_gib) * 2**30)


# ------------------------------------------------------------------------------------------ stored datasets
#: what a checkpoint's dataset section decides: which items (format, selection), how they were preprocessed and
#: split. Where data lives and how it is loaded (data_dir, cache_dir, split lists, generation, loader sizes and the
#: size cap) always come from this run's own dataset config.
STORED_DATASET_KEYS = ("name", "format", "subsets", "max_sequences", "preprocess")
STORED_SPLIT_KEYS = ("train", "val", "test", "seed", "group_by")


def stored_dataset(stored, live, source: str):
    """The dataset a checkpoint was trained on, for this run: a `fourd.config.DatasetConfig` with the checkpoint's
    `STORED_DATASET_KEYS` and split fractions over this run's ``live`` dataset config. The stored section must be
    plain data (`fourd.checkpoints.check_targets`) of the dataset schema, and its cache must already exist in this
    run's ``dataset.cache_dir``: nothing is preprocessed, generated or written from a file's settings, and no folder
    or list file named by a file is read. Anything else is a `CheckpointError` naming ``source``."""
    from omegaconf.errors import OmegaConfBaseException

    from fourd.checkpoints import CheckpointError, check_targets
    from fourd.data.preprocess import as_dataset_config, cache_root

    if not isinstance(stored, dict):
        raise CheckpointError(f"{source}: its dataset section is a {type(stored).__name__}, not a mapping")
    check_targets(stored, f"{source} (dataset)")

    def schema(node):
        try:
            return as_dataset_config(node)
        except (ConfigError, OmegaConfBaseException, ValueError, TypeError) as exc:
            text = " ".join(str(exc).split())
            raise CheckpointError(f"{source}: its dataset section does not fit the dataset schema ({text[:300]})") \
                from None

    theirs = schema(stored)  # the whole section: unknown keys, wrong kinds and missing values are refused
    mine = as_dataset_config(live)
    merged = OmegaConf.to_container(OmegaConf.structured(mine))
    stored = OmegaConf.to_container(OmegaConf.structured(theirs))
    for key in STORED_DATASET_KEYS:
        merged[key] = stored[key]
    split = stored["split"]
    merged["split"].update({k: split[k] for k in STORED_SPLIT_KEYS})
    if (split.get("lists") is None) != (mine.split.lists is None):
        raise CheckpointError(
            f"{source}: its dataset was split {'by list files' if split.get('lists') else 'by seed'}, this run's "
            f"dataset.split.lists={mine.split.lists!r} {'is not' if mine.split.lists is None else 'is'}: name the "
            "lists folder it was trained with on the command line (a checkpoint never names a folder to read), or "
            "use this run's dataset config")
    merged["generate"] = None
    ds = schema(merged)
    root = cache_root(ds)
    if not (root / "index.json").is_file():
        trained = stored.get("cache_dir")
        raise CheckpointError(
            f"{source}: the dataset it was trained on ({ds.name}, format {ds.format}) has no cache {root.name}/ in "
            f"this run's dataset.cache_dir={mine.cache_dir!r} (it was trained with dataset.cache_dir={trained!r}); "
            "a checkpoint never has data preprocessed: give the dataset it was trained with (dataset=..., "
            "dataset.cache_dir=...), or use this run's dataset config")
    return ds


def checkpoint_sha256(path) -> str:
    from fourd.checkpoints import file_sha256

    return file_sha256(path)


def read_jsonl(path: Path) -> list:
    """The JSON objects of a ``.jsonl`` file, one a line; lines that do not parse (a half-written last line) are
    skipped."""
    rows = []
    if Path(path).is_file():
        for line in Path(path).read_text().splitlines():
            try:
                row = json.loads(line)
            except ValueError:
                continue
            if isinstance(row, dict):
                rows.append(row)
    return rows


def write_jsonl(path: Path, rows: Iterable[dict]) -> None:
    """``rows``, one JSON object a line, replacing ``path`` atomically (a crash keeps the previous file)."""
    from fourd.data.formats import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path, suffix=".jsonl") as tmp:
        tmp.write_text("".join(json.dumps(r, default=str) + "\n" for r in rows))
