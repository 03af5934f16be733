"""What a path on disk is, in words, for the one-line errors of every loader (data files, checkpoints, user inputs)."""

from __future__ import annotations

import stat

__all__ = ["file_kind"]


def file_kind(mode: int) -> str:
    """``os.stat`` mode -> "a FIFO", "a socket", "a character device", "a block device", "a directory" or "not a
    regular file"."""
    for test, kind in ((stat.S_ISFIFO, "a FIFO"), (stat.S_ISSOCK, "a socket"), (stat.S_ISCHR, "a character device"),
                       (stat.S_ISBLK, "a block device"), (stat.S_ISDIR, "a directory")):
        if test(mode):
            return kind
    return "not a regular file"
