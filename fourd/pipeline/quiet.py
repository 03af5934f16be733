"""Quiet by default: each line of library noise a fourd run would print is left out where it starts, and one switch
(``verbose=true``, a key of every root config) shows everything, unfiltered.

What is left out, and why it is noise in a fourd run:

* Lightning's "Tip: ... litlogger" line (an advertisement, at every Trainer): a filter on Lightning's loggers;
* Lightning's model summary table, whose FLOPs column is all zeros (fourd modules have no example input) and whose
  "Modules in train / eval mode" counts say nothing a user acts on: fourd passes ``enable_model_summary=False``
  unless ``trainer.enable_model_summary`` is set, and logs `model_summary` instead, one line;
* torch's ``LeafSpec`` deprecation warning, raised inside Lightning's own pytree code at every fit;
* "Found N module(s) in eval mode at the start of training" when the only such modules are the frozen stage 1 of a
  stage-2 system, eval on purpose (`eval_modules_expected`); any other module in eval mode still warns;
* "Checkpoint directory ... exists and is not empty" when a run is resumed in its own folder (it must be);
* alembic's "setup plugin" INFO lines when Optuna is imported (conf/train.yaml's ``hydra.*_logging``).

The preprocessing progress bar is drawn on a terminal only (`fourd.data.preprocess`): in a log file it becomes one
long line.
"""

from __future__ import annotations

import logging
import warnings
from contextlib import contextmanager
from typing import Iterator

#: the Lightning loggers whose INFO lines `LightningNoise` filters
LIGHTNING_LOGGERS = ("lightning.pytorch", "lightning.fabric", "lightning.pytorch.utilities.rank_zero",
                     "lightning.fabric.utilities.rank_zero")
#: the start of each Lightning line left out
LIGHTNING_LINES = ("💡 Tip: For seamless cloud logging",)
#: warnings left out of every fourd run: (message regex, why)
WARNINGS = (
    (r"`isinstance\(treespec, LeafSpec\)` is deprecated", "torch's deprecation, raised inside Lightning's pytree code"),
)
#: libraries whose INFO lines are left out (their warnings and errors still show)
LIBRARY_LOGGERS = ("alembic",)

_STATE = {"verbose": None}


class LightningNoise(logging.Filter):
    """Drops the log records of `LIGHTNING_LINES`."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = record.getMessage()
        return not message.startswith(LIGHTNING_LINES)


_FILTER = LightningNoise()


def configure(verbose: bool) -> None:
    """Install (``verbose=False``) or remove (``verbose=True``) the process-wide filters: Lightning's lines, the
    `WARNINGS`, the `LIBRARY_LOGGERS`' INFO lines. Idempotent; the entry points call it with the run's ``verbose``."""
    verbose = bool(verbose)
    if _STATE["verbose"] is verbose:
        return
    _STATE["verbose"] = verbose
    for name in LIGHTNING_LOGGERS:
        logger = logging.getLogger(name)
        if verbose:
            logger.removeFilter(_FILTER)
        elif _FILTER not in logger.filters:
            logger.addFilter(_FILTER)
    for pattern, _why in WARNINGS:
        if verbose:
            warnings.filters[:] = [f for f in warnings.filters
                                   if not (f[0] == "ignore" and f[1] is not None and f[1].pattern == pattern)]
        else:
            warnings.filterwarnings("ignore", message=pattern)
    for name in LIBRARY_LOGGERS:
        logging.getLogger(name).setLevel(logging.NOTSET if verbose else logging.WARNING)


def is_verbose() -> bool:
    return bool(_STATE["verbose"])


def eval_modules_expected(module) -> bool:
    """Whether every submodule of ``module`` in eval mode lies inside its frozen stage 1 (``module.stage1``), so that
    Lightning's "module(s) in eval mode" warning says nothing the run did not mean."""
    stage1 = getattr(module, "stage1", None)
    if stage1 is None:
        return False
    frozen = {id(m) for m in stage1.modules()}
    eval_mode = [m for m in module.modules() if not m.training]
    return bool(eval_mode) and all(id(m) in frozen for m in eval_mode)


@contextmanager
def fit_warnings(module, *, resumed: bool) -> Iterator[None]:
    """Around ``trainer.fit``: leave out the warnings this run makes on purpose (see the module docstring)."""
    with warnings.catch_warnings():
        if not is_verbose():
            if eval_modules_expected(module):
                warnings.filterwarnings("ignore", message=r"Found \d+ module\(s\) in eval mode")
            if resumed:
                warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
        yield


def _count(n: int) -> str:
    for unit, size in (("M", 1e6), ("K", 1e3)):
        if n >= size:
            return f"{n / size:.1f} {unit}"
    return str(n)


def model_summary(module) -> str:
    """One line: the system, its parameters (trainable and frozen) and each top-level part with its own count,
    e.g. ``LatentDiffusionModule: 1.2 M parameters (0.9 M trainable, 0.3 M frozen): prior 0.9 M, stage1 0.3 M
    (frozen)``."""
    parts = []
    total = trainable = 0
    for name, child in module.named_children():
        n = sum(p.numel() for p in child.parameters())
        t = sum(p.numel() for p in child.parameters() if p.requires_grad)
        total, trainable = total + n, trainable + t
        if n:
            parts.append(f"{name} {_count(n)}" + (" (frozen)" if t == 0 else ""))
    own = sum(p.numel() for p in module.parameters(recurse=False))
    total += own
    trainable += sum(p.numel() for p in module.parameters(recurse=False) if p.requires_grad)
    frozen = total - trainable
    counts = f"{_count(total)} parameters ({_count(trainable)} trainable" + (f", {_count(frozen)} frozen)" if frozen
                                                                         else ")")
    return f"{type(module).__name__}: {counts}" + (f": {', '.join(parts)}" if parts else "")
