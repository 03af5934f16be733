"""What of a resume checkpoint reaches Lightning: the weights, the optimiser and learning-rate-scheduler states and
the loop counters, each checked against what this run builds; nothing else.

A checkpoint is data a user may have been handed. Lightning, given a ``ckpt_path``, would restore every callback
state in it, and its ``ModelCheckpoint`` later deletes the "previous best" path it was handed (``fs.rm(path,
recursive=True)``, for ``local://`` and other fsspec paths too). So `train` reads the file once, checks it, and
hands Lightning (through `ResumeCheckpointIO`, in memory) a new dict made of:

* ``state_dict`` (already checked against the network by name and shape), ``epoch``, ``global_step``;
* ``optimizer_states`` / ``lr_schedulers``: as many as this config builds, each loadable into a fresh optimiser
  (scheduler) of this config, every state tensor shaped like its parameter, every setting of the same kind;
* ``loops``: the fit loop's counters, with exactly the keys and kinds of a fresh fit loop;
* ``callbacks``: for each callback of this run, its saved state if it holds plain values of the kinds a fresh one
  holds; a ``ModelCheckpoint``'s state is rebuilt: its paths are kept only when, after ``Path.resolve()``, they are
  ``.ckpt`` files directly in this callback's own folder (inside the run folder), with no fsspec protocol, and its
  top-k bookkeeping is recomputed from the paths kept. Nothing read from the file can name a path outside it.
* the weight-averaging (EMA) states, when this run averages weights: tensors named and shaped like the weights.

Anything else in the file (``hyper_parameters``, datamodule or precision-plugin states, unknown keys) is dropped.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any, Dict, List, Optional

import lightning as L
import torch
from lightning.fabric.plugins.io.torch_io import TorchCheckpointIO

from fourd.checkpoints import CheckpointError, weights_mismatch

__all__ = ["ResumeCheckpointIO", "resume_state", "checkpoint_callback_state", "plain_like"]

log = logging.getLogger(__name__)


class ResumeCheckpointIO(TorchCheckpointIO):
    """Lightning's checkpoint reader for a resumed run: it returns the state `resume_state` made, once, for the
    checked path, and refuses to read any other checkpoint file (saving is Lightning's own)."""

    def __init__(self):
        super().__init__()
        self._path: Optional[str] = None
        self._state: Optional[Dict[str, Any]] = None

    def hand_over(self, path, state: Dict[str, Any]) -> None:
        self._path, self._state = str(path), state

    def load_checkpoint(self, path, map_location=None, weights_only=None) -> Dict[str, Any]:
        if self._state is not None and (str(path) == self._path
                                        or os.path.realpath(path) == os.path.realpath(self._path)):
            state, self._state = self._state, None
            return state
        raise CheckpointError(f"{path}: not the checked resume checkpoint; training reads no other checkpoint file")


def plain_like(template: Any, value: Any) -> bool:
    """Whether ``value`` is plain data of the same kind as ``template`` (what a fresh object of this run saves):
    dicts with the same keys, lists / tuples of the same length, numbers for numbers, booleans for booleans, equal
    strings, tensors of the same shape; None stands in for a scalar and a scalar for None."""
    if template is None:
        return value is None or (isinstance(value, (int, float, bool)))
    if isinstance(template, bool):
        return isinstance(value, bool) or value is None
    if isinstance(template, int):
        return (isinstance(value, int) and not isinstance(value, bool)) or value is None
    if isinstance(template, float):
        return (isinstance(value, (int, float)) and not isinstance(value, bool)) or value is None
    if isinstance(template, str):
        return value == template
    if torch.is_tensor(template):
        return torch.is_tensor(value) and tuple(value.shape) == tuple(template.shape)
    if isinstance(template, (list, tuple)):
        return isinstance(value, (list, tuple)) and len(value) == len(template) and all(
            plain_like(t, v) for t, v in zip(template, value))
    if isinstance(template, dict):
        return isinstance(value, dict) and set(value) == set(template) and all(
            plain_like(template[k], value[k]) for k in template)
    return False


def _first_difference(template: Any, value: Any, where: str) -> str:
    """Where ``value`` first stops being `plain_like` ``template`` (for the error message)."""
    if isinstance(template, dict) and isinstance(value, dict):
        extra, lacking = sorted(map(str, set(value) - set(template))), sorted(map(str, set(template) - set(value)))
        if extra or lacking:
            return f"{where} has {'unexpected ' + extra[0] if extra else 'no ' + lacking[0]}"
        for key in template:
            if not plain_like(template[key], value[key]):
                return _first_difference(template[key], value[key], f"{where}.{key}")
    if isinstance(template, (list, tuple)) and isinstance(value, (list, tuple)) and len(template) == len(value):
        for i, (t, v) in enumerate(zip(template, value)):
            if not plain_like(t, v):
                return _first_difference(t, v, f"{where}[{i}]")
    shown = f"a tensor of shape {tuple(value.shape)}" if torch.is_tensor(value) else repr(value)[:80]
    return f"{where} is {shown}"


# ------------------------------------------------------------------------------------------------ optimisers
def _optimizer_states(saved: Any, optimizers: List[torch.optim.Optimizer], path: str) -> List[dict]:
    if not isinstance(saved, list) or len(saved) != len(optimizers):
        count = len(saved) if isinstance(saved, list) else type(saved).__name__
        raise CheckpointError(f"{path}: holds {count} optimiser states, this config builds {len(optimizers)}")
    for i, (opt, state) in enumerate(zip(optimizers, saved)):
        where = f"optimizer_states[{i}]"
        if not isinstance(state, dict) or set(state) != {"state", "param_groups"}:
            raise CheckpointError(f"{path}: {where} is not an optimiser state (keys 'state', 'param_groups')")
        fresh = opt.state_dict()["param_groups"]
        groups = state["param_groups"]
        if not isinstance(groups, list) or len(groups) != len(fresh):
            raise CheckpointError(f"{path}: {where} has {len(groups) if isinstance(groups, list) else '?'} "
                                  f"parameter groups, this config's {type(opt).__name__} has {len(fresh)}")
        params = {}
        for g, (mine, theirs) in enumerate(zip(fresh, groups)):
            ids = theirs.get("params") if isinstance(theirs, dict) else None
            if not isinstance(ids, list) or len(ids) != len(mine["params"]) or not all(
                    isinstance(x, int) and not isinstance(x, bool) for x in ids):
                raise CheckpointError(f"{path}: {where}.param_groups[{g}] does not hold the {len(mine['params'])} "
                                      "parameters of this network")
            for key, value in mine.items():
                if key != "params" and key in theirs and not plain_like(value, theirs[key]):
                    raise CheckpointError(f"{path}: {where}.param_groups[{g}].{key} is {theirs[key]!r}, not a "
                                          f"setting of {type(opt).__name__} ({value!r} in this config)")
            params.update(zip(ids, opt.param_groups[g]["params"]))
        if not isinstance(state["state"], dict):
            raise CheckpointError(f"{path}: {where}.state is not a mapping")
        for pid, pstate in state["state"].items():
            if pid not in params or not isinstance(pstate, dict):
                raise CheckpointError(f"{path}: {where}.state[{pid!r}] belongs to no parameter of its groups")
            for key, value in pstate.items():
                if torch.is_tensor(value):
                    if value.ndim > 0 and tuple(value.shape) != tuple(params[pid].shape):
                        raise CheckpointError(f"{path}: {where}.state[{pid}].{key} has shape {tuple(value.shape)}, "
                                              f"its parameter {tuple(params[pid].shape)}")
                elif value is not None and not isinstance(value, (int, float, bool)):
                    raise CheckpointError(f"{path}: {where}.state[{pid}].{key} is a {type(value).__name__}, not "
                                          "a tensor or number")
        try:
            opt.load_state_dict(state)  # a throwaway optimiser of this config: torch's own checks
        except (ValueError, KeyError, TypeError, RuntimeError, IndexError) as exc:
            raise CheckpointError(f"{path}: {where} does not load into this config's {type(opt).__name__} "
                                  f"({type(exc).__name__}: {str(exc).splitlines()[0][:200] if str(exc) else ''})") \
                from None
    return saved


def _scheduler_states(saved: Any, schedulers: list, path: str) -> List[dict]:
    if not isinstance(saved, list) or len(saved) != len(schedulers):
        count = len(saved) if isinstance(saved, list) else type(saved).__name__
        raise CheckpointError(f"{path}: holds {count} learning-rate scheduler states, this config builds "
                              f"{len(schedulers)}")
    for i, (sched, state) in enumerate(zip(schedulers, saved)):
        fresh = sched.state_dict()
        if not isinstance(state, dict) or set(state) - set(fresh):
            extra = sorted(map(str, set(state) - set(fresh))) if isinstance(state, dict) else []
            raise CheckpointError(f"{path}: lr_schedulers[{i}] is not a {type(sched).__name__} state"
                                  + (f" (unexpected {extra[0]!r})" if extra else ""))
        for key, value in state.items():
            if not plain_like(fresh[key], value):
                raise CheckpointError(f"{path}: {_first_difference(fresh[key], value, f'lr_schedulers[{i}].{key}')}"
                                      f", not what this config's {type(sched).__name__} holds")
    return saved


# ------------------------------------------------------------------------------------------------ callbacks
def _own_checkpoint(value: Any, folder: Path) -> Optional[str]:
    """``value`` as the resolved path of a ``.ckpt`` file directly in ``folder`` (already resolved), or None: a
    path with an fsspec protocol (``local://``, ``file://``, ...), relative, elsewhere after ``resolve()``
    (``..``, symlinks), or not an existing regular ``.ckpt`` file."""
    if not isinstance(value, str) or not value or "://" in value or ":" in value.split("/", 1)[0]:
        return None
    path = Path(value)
    if not path.is_absolute():
        return None
    try:
        real = path.resolve(strict=True)
    except (OSError, RuntimeError):
        return None
    if real.parent != folder or real.suffix != ".ckpt" or not real.is_file():
        return None
    return str(real)


def _score(value: Any) -> Optional[torch.Tensor]:
    if torch.is_tensor(value) and value.numel() == 1 and value.is_floating_point():
        return value.reshape(())
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return torch.tensor(float(value))
    return None


def checkpoint_callback_state(saved: Any, callback, path: str) -> Optional[dict]:
    """A `ModelCheckpoint` state rebuilt from the plain values of ``saved`` that check against ``callback``'s own
    folder (see the module docstring), or None when nothing usable is left. Dropped entries are logged."""
    if not isinstance(saved, dict) or callback.dirpath is None:
        return None
    folder = Path(callback.dirpath).resolve()
    if saved.get("monitor", callback.monitor) != callback.monitor:
        return None
    dropped = []

    def own(key, value):
        kept = _own_checkpoint(value, folder)
        if value not in (None, "") and kept is None:
            dropped.append(key)
        return kept

    best_k = {}
    for p, score in (saved.get("best_k_models") or {}).items() if isinstance(saved.get("best_k_models"), dict) else ():
        kept, s = own("best_k_models", p), _score(score)
        if kept is not None and s is not None:
            best_k[kept] = s
    minimise = callback.mode == "min"
    state = {"monitor": callback.monitor, "dirpath": callback.dirpath, "best_k_models": best_k,
             "last_model_path": own("last_model_path", saved.get("last_model_path")) or "",
             "current_score": _score(saved.get("current_score")),
             "kth_best_model_path": "", "kth_value": torch.tensor(torch.inf if minimise else -torch.inf),
             "best_model_path": "", "best_model_score": None}
    if best_k:
        worst, best = (max, min) if minimise else (min, max)
        if callback.save_top_k > 0 and len(best_k) >= callback.save_top_k:
            state["kth_best_model_path"] = worst(best_k, key=lambda k: float(best_k[k]))
            state["kth_value"] = best_k[state["kth_best_model_path"]]
        state["best_model_path"] = best(best_k, key=lambda k: float(best_k[k]))
        state["best_model_score"] = best_k[state["best_model_path"]]
    elif callback.monitor is None:  # last.ckpt: the previous save of this callback
        state["best_model_path"] = own("best_model_path", saved.get("best_model_path")) or ""
    else:
        own("best_model_path", saved.get("best_model_path"))
    own("kth_best_model_path", saved.get("kth_best_model_path"))
    if dropped:
        log.warning("%s: checkpoint-callback paths outside %s dropped (%s)", path, folder,
                    ", ".join(sorted(set(dropped))))
    return state


def _callback_states(saved: Any, callbacks: list, path: str) -> Dict[str, dict]:
    from lightning.pytorch.callbacks import ModelCheckpoint

    if not isinstance(saved, dict):
        return {}
    out = {}
    for cb in callbacks:
        state = saved.get(cb.state_key)
        if state is None:
            continue
        if isinstance(cb, ModelCheckpoint):
            state = checkpoint_callback_state(state, cb, path)
        elif not plain_like(cb.state_dict(), state):
            log.warning("%s: the saved state of callback %s is not what it holds; starting it afresh", path,
                        type(cb).__name__)
            state = None
        if state is not None:
            out[cb.state_key] = state
    return out


def _weight_averaging(ckpt: dict, trainer: L.Trainer, path: str) -> Dict[str, Any]:
    """The EMA callback's extra checkpoint keys, when this run averages weights and the file holds them."""
    from lightning.pytorch.callbacks import WeightAveraging

    if not any(isinstance(cb, WeightAveraging) for cb in trainer.callbacks):
        return {}
    if "current_model_state" not in ckpt and "averaging_state" not in ckpt:
        return {}
    current, averaging = ckpt.get("current_model_state"), ckpt.get("averaging_state")
    for key, value in (("current_model_state", current), ("averaging_state", averaging)):
        if not isinstance(value, dict) or not all(isinstance(k, str) and torch.is_tensor(v) for k, v in value.items()):
            raise CheckpointError(f"{path}: its {key} is not a mapping of tensors")
    problem = weights_mismatch({k: tuple(v.shape) for k, v in ckpt["state_dict"].items()},
                               {k: tuple(v.shape) for k, v in current.items()})
    if problem is not None:
        raise CheckpointError(f"{path}: its current_model_state does not fit its state_dict ({problem})")
    return {"current_model_state": current, "averaging_state": averaging}


# ------------------------------------------------------------------------------------------------ the state
def resume_state(ckpt: dict, path: str, trainer: L.Trainer, optimizers: list, schedulers: list) -> Dict[str, Any]:
    """The dict Lightning resumes ``trainer`` from: the checked parts of ``ckpt`` (read from ``path`` by
    `fourd.pipeline.training.read_resume_checkpoint`, weights already checked against the network) against the
    ``optimizers`` / ``schedulers`` this config builds (fresh ones, used as templates and then discarded).
    `CheckpointError` naming the file and the entry for anything that does not check."""
    loops = ckpt.get("loops")
    template = trainer.fit_loop.state_dict()
    fit_loop = loops.get("fit_loop") if isinstance(loops, dict) else None
    if not plain_like(template, fit_loop):
        raise CheckpointError(f"{path}: {_first_difference(template, fit_loop, 'loops.fit_loop')}, not a loop "
                              "counter of this Lightning version")
    state = {
        "state_dict": ckpt["state_dict"], "epoch": int(ckpt["epoch"]), "global_step": int(ckpt["global_step"]),
        "pytorch-lightning_version": L.__version__,
        "optimizer_states": _optimizer_states(ckpt["optimizer_states"], optimizers, path),
        "lr_schedulers": _scheduler_states(ckpt.get("lr_schedulers", []), schedulers, path),
        "loops": {"fit_loop": fit_loop},
        "callbacks": _callback_states(ckpt.get("callbacks"), trainer.callbacks, path),
    }
    state.update(_weight_averaging(ckpt, trainer, path))
    return state
