"""The commands of ``evaluate.py``: module ``<name>`` here has ``run(cfg, run_dir) -> dict`` for ``command=<name>``."""

from __future__ import annotations

import importlib
import json
from pathlib import Path
from typing import Optional

import torch
from omegaconf import DictConfig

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
            raise ValueError(f"hardware.accelerator={acc!r}, but CUDA is not available (use hardware=cpu)")
        return "cuda"
    if acc == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    raise ValueError(f"hardware.accelerator must be cpu, gpu or auto for evaluate.py, got {acc!r}")


def run_command(cfg: DictConfig, run_dir: Optional[Path] = None) -> dict:
    """Run ``cfg.command`` into ``run_dir`` (default: the Hydra run folder) and write ``summary.json`` there."""
    name = cfg.command.name
    try:
        module = importlib.import_module(f"fourd.pipeline.commands.{name}")
    except ModuleNotFoundError as exc:
        raise ValueError(f"command={name!r}: no such command (fourd/pipeline/commands/{name}.py)") from exc
    run_dir = Path(run_dir) if run_dir is not None else run_directory(cfg)
    run_dir.mkdir(parents=True, exist_ok=True)
    configure_torch(cfg.hardware)
    torch.manual_seed(cfg.seed)
    result = module.run(cfg, run_dir)
    (run_dir / "summary.json").write_text(json.dumps(result, indent=1, default=str))
    return result
