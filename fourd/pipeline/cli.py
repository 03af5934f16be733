"""The error path of the entry points (``train.py``, ``evaluate.py``): an error that a user's input causes (a setting,
a file, a folder) is one line on stderr, naming the key or the file, and the exit status says which kind; anything
else is a bug and keeps its traceback. With ``HYDRA_FULL_ERROR=1`` every error keeps its traceback.

Exit status 2: a configuration error (a setting out of range, an unknown or missing key, a dataset that does not fit
its settings). Exit status 1: any other input error (a checkpoint, a data file, a folder that cannot be written, a
non-finite loss). The classes are listed in `USER_ERRORS`; an entry point extends it with its own.

A run that fails on its input leaves nothing behind: fourd writes nothing before its checks, and the run folder
Hydra made for it (holding only Hydra's own ``.hydra/`` and log file, all written by this process) is removed.
"""

from __future__ import annotations

import errno
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Callable, List, Optional, Tuple, Type

#: when this process started (files of a run folder older than this were not made by this run)
_STARTED = time.time() - 1.0

#: OSError numbers that come from the user's folders and files, not from fourd
_USER_ERRNOS = {errno.ENOSPC, errno.EROFS, errno.EACCES, errno.EPERM, errno.EDQUOT, errno.ENAMETOOLONG,
                errno.ENOTDIR, errno.EISDIR, errno.ENOENT, errno.ELOOP, errno.ENXIO}


def _user_errors() -> List[Tuple[Tuple[Type[BaseException], ...], int, str]]:
    from lightning.fabric.utilities.exceptions import MisconfigurationException
    from omegaconf.errors import OmegaConfBaseException

    from fourd.config import ConfigError, InputError
    from fourd.data.formats import FormatError
    from fourd.data.split import DatasetError
    from fourd.systems.base import NonFiniteLossError

    return [
        ((ConfigError, DatasetError, OmegaConfBaseException), 2, "configuration error"),
        ((InputError, FormatError, NonFiniteLossError, MisconfigurationException, FileNotFoundError,
          PermissionError, NotADirectoryError, IsADirectoryError), 1, "error"),
    ]


#: (exception classes, exit status, prefix) in order; the first match wins. Filled on first use (`user_error`).
USER_ERRORS: List[Tuple[Tuple[Type[BaseException], ...], int, str]] = []


def user_error(exc: BaseException) -> Optional[Tuple[int, str]]:
    """``(exit status, prefix)`` when ``exc`` is an error of the user's input, else None (a bug)."""
    if not USER_ERRORS:
        USER_ERRORS.extend(_user_errors())
    for classes, code, prefix in USER_ERRORS:
        if isinstance(exc, classes):
            return code, prefix
    if isinstance(exc, OSError) and exc.errno in _USER_ERRNOS:
        return 1, "error"
    return None


#: the longest error line printed (a message naming thousands of files is cut, with a count of what was left out)
MAX_LINE = 2000


def one_line(exc: BaseException, prefix: str) -> str:
    """``"<prefix>: <message>"`` on one line: a multi-line message is joined with " | ", a long one cut."""
    text = " | ".join(line.strip() for line in str(exc).strip().splitlines() if line.strip())
    if isinstance(exc, OSError) and exc.filename is not None and str(exc.filename) not in text:
        text = f"{exc.filename}: {text}"
    text = text or type(exc).__name__
    if len(text) > MAX_LINE:
        text = f"{text[:MAX_LINE]}... ({len(text) - MAX_LINE} more characters)"
    return f"{prefix}: {text}"


def remove_fresh_run_folder() -> Optional[Path]:
    """Remove the Hydra run folder of this job when it holds nothing but what Hydra wrote for it in this process
    (``.hydra/`` and ``*.log``), and the empty parents this process made for it; returns the folder removed."""
    from hydra.core.hydra_config import HydraConfig

    from fourd.config import CREATED_FOLDERS

    if not HydraConfig.initialized():
        return None
    hc = HydraConfig.get()
    if str(hc.mode) != "RunMode.RUN":
        return None
    folder = Path(hc.runtime.output_dir)
    if not folder.is_dir():
        return None
    for path in folder.rglob("*"):
        rel = path.relative_to(folder)
        hydra_own = rel.parts[0] == ".hydra" or (len(rel.parts) == 1 and path.suffix == ".log")
        if path.is_symlink() or not hydra_own or (path.is_file() and path.stat().st_mtime < _STARTED):
            return None
    shutil.rmtree(folder)
    for made in sorted(CREATED_FOLDERS, key=len, reverse=True):  # the parents claim_run_dir made, deepest first
        try:
            Path(made).rmdir()  # only when empty
        except OSError:
            pass
    return folder


def run_entry(function: Callable, *args, **kwargs):
    """``function(*args, **kwargs)``; an error of the user's input becomes one stderr line and ``sys.exit`` with its
    status (after `remove_fresh_run_folder`). Bugs, and everything under ``HYDRA_FULL_ERROR=1``, propagate."""
    try:
        return function(*args, **kwargs)
    except Exception as exc:  # noqa: BLE001 - sorted by user_error; anything not an input error is re-raised
        kind = user_error(exc)
        if kind is None or os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        code, prefix = kind
        try:
            remove_fresh_run_folder()
        except OSError:
            pass
        print(one_line(exc, prefix), file=sys.stderr)
        sys.exit(code)
