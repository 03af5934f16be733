"""The vertices and faces of a Wavefront OBJ frame, parsed with numpy over the file's bytes.

What is read: ``v x y z [...]`` lines (the first three numbers; a ``w`` or colours after them are ignored) and
``f a b c [...]`` lines (each corner's vertex index, before any ``/vt/vn``; a polygon is fanned from its first corner
into triangles; a negative index counts back from the vertices defined so far, as OBJ says). Every other line
(``vt``, ``vn``, ``g``, ``usemtl``, comments ...) is skipped. Lines end at ``\\n``, ``\\r`` or ``\\r\\n``; leading
blanks are allowed. A UTF-8 byte-order mark is skipped; UTF-16 text and NUL bytes are refused.

The vectorised reader (`parse_obj`) holds the file, the parsed numbers (about the file's size again), the text of
one kind of line, a few integers per line, and byte masks of one chunk (`_CHUNK`) at a time: a few times the file's
size, where lists of Python floats and ints take about ten times it (benchmarks/obj_memory.py measures both). A file
it cannot vouch for (a comment after a vertex, an odd token) goes to the line-by-line reader (`parse_obj_lines`, same
result, its numbers in flat arrays), which also names the first bad line.
"""

from __future__ import annotations

import re
from array import array
from typing import List, Optional, Tuple

import numpy as np

__all__ = ["ObjError", "parse_obj", "parse_obj_lines"]

_BLANKS = b" \t\x0b\x0c"
_BREAKS = b"\n\r"
_IS_BLANK = np.zeros(256, bool)
_IS_BLANK[list(_BLANKS + _BREAKS)] = True
_IS_SOLID = ~_IS_BLANK
_IS_BREAK = np.zeros(256, bool)
_IS_BREAK[list(_BREAKS)] = True
_IS_INDENT = np.zeros(256, bool)
_IS_INDENT[list(_BLANKS)] = True
_LINE = re.compile(rb"[^\r\n]*(?:\r\n|\r|\n|$)")
_UTF8_BOM = b"\xef\xbb\xbf"
#: leading blanks stripped by the vectorised reader before it hands the file to the line-by-line one
_MAX_INDENT = 64
#: characters of a '/vt/vn' tail the vectorised reader blanks before it hands the file on
_MAX_SLASH_TAIL = 64
#: bytes of text the vectorised reader masks at a time
_CHUNK = 1 << 20


class ObjError(ValueError):
    """An OBJ's content is malformed; the message says where (``line 12: ...``)."""


def _check_text(data: bytes) -> int:
    """Offset of the text (past a UTF-8 byte-order mark); UTF-16 / UTF-32 text or NUL bytes are an `ObjError`."""
    if data[:2] in (b"\xff\xfe", b"\xfe\xff") or data[:4] == b"\x00\x00\xfe\xff":
        raise ObjError("is UTF-16 or UTF-32 text (byte-order mark); an OBJ must be ASCII or UTF-8: save it as UTF-8")
    nul = data.find(b"\x00")
    if nul >= 0:
        line = data.count(b"\n", 0, nul) + 1
        raise ObjError(f"has a NUL byte at offset {nul} (line {line}): not ASCII / UTF-8 text (UTF-16, or binary?); "
                       "save it as UTF-8")
    return len(_UTF8_BOM) if data.startswith(_UTF8_BOM) else 0


def parse_obj(data: bytes) -> Tuple[np.ndarray, np.ndarray]:
    """Vertices (N, 3) float64 and triangles (F, 3) int64 (0-based, not range-checked) of the OBJ text ``data``.

    Raises `ObjError` naming the first bad line."""
    start = _check_text(data)
    out = _parse_vectorised(np.frombuffer(data, np.uint8)[start:])
    return out if out is not None else parse_obj_lines(data)


def parse_obj_lines(data: bytes) -> Tuple[np.ndarray, np.ndarray]:
    """`parse_obj` one line at a time (the reference semantics; numbers kept in flat arrays, 8 bytes each)."""
    start = _check_text(data)
    verts, faces = array("d"), array("q")
    for number, match in enumerate(_LINE.finditer(data, start), 1):
        line = match.group()
        parts = line.split()
        if not parts or parts[0] not in (b"v", b"f"):
            continue
        try:
            if parts[0] == b"v":
                if len(parts) < 4:
                    raise ValueError("a vertex needs 3 coordinates")
                verts.extend(float(x) for x in parts[1:4])
            else:
                idx = [int(p.split(b"/")[0]) for p in parts[1:]]
                if len(idx) < 3:
                    raise ValueError("a face needs 3 or more vertices")
                count = len(verts) // 3
                idx = [i - 1 if i > 0 else count + i for i in idx]
                for k in range(1, len(idx) - 1):
                    faces.extend((idx[0], idx[k], idx[k + 1]))
        except (ValueError, OverflowError) as exc:
            text = line.decode("utf-8", errors="replace").strip()[:60]
            raise ObjError(f"line {number}: {exc} ({text!r})") from None
    return (np.frombuffer(verts, np.float64).reshape(-1, 3).copy(),
            np.frombuffer(faces, np.int64).reshape(-1, 3).copy())


# ------------------------------------------------------------------------------------------------- vectorised
def _chunks(begins: np.ndarray, total: int) -> List[Tuple[int, int]]:
    """Line index ranges [lo, hi) of about `_CHUNK` bytes each, for lines starting at ``begins`` (K,) sorted, in a
    text of ``total`` bytes: the temporary masks of the vectorised reader are a chunk's size, not the file's."""
    cuts = np.unique(np.concatenate([np.searchsorted(begins, np.arange(0, total, _CHUNK)), [len(begins)]]))
    return [(int(lo), int(hi)) for lo, hi in zip(cuts[:-1], cuts[1:]) if hi > lo]


def _lines(arr: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(spans, starts, ends) of the lines of ``arr``: spans (L + 1,) bound line i with its break as
    [spans[i], spans[i + 1]); starts (L,) is past its leading blanks and ends (L,) at its break (int32 offsets below
    2 GiB). None when a line is indented deeper than `_MAX_INDENT`."""
    index = np.int32 if len(arr) < 2**31 - 1 else np.int64
    breaks = np.concatenate([np.zeros(0, index)] + [np.flatnonzero(_IS_BREAK[arr[c:c + _CHUNK]]).astype(index) + c
                                                    for c in range(0, len(arr), _CHUNK)])
    spans = np.concatenate((np.zeros(1, index), breaks + 1, np.full(1, len(arr), index)))
    starts = spans[:-1].copy()
    ends = np.concatenate((breaks, np.full(1, len(arr), index)))
    del breaks
    todo = np.arange(len(starts), dtype=index)
    for _ in range(_MAX_INDENT):
        todo = todo[starts[todo] < ends[todo]]
        todo = todo[_IS_INDENT[arr[starts[todo]]]]
        if not len(todo):
            return spans, starts, ends
        starts[todo] += 1
    return None


def _commands(arr: np.ndarray, starts: np.ndarray, ends: np.ndarray, letter: str) -> np.ndarray:
    """Lines whose first word is ``letter`` (bool (L,))."""
    last = len(arr) - 1
    length = ends - starts
    first = np.where(length > 0, arr[np.minimum(starts, last)], 0)
    second = np.where(length > 1, arr[np.minimum(starts + 1, last)], ord(" "))
    return (first == ord(letter)) & _IS_BLANK[second]


def _content(arr: np.ndarray, spans: np.ndarray, starts: np.ndarray, chosen: np.ndarray, *, slash_tails: bool = False
             ) -> Optional[Tuple[bytes, np.ndarray]]:
    """The ``chosen`` lines (bool (L,)) with their breaks as one text, each command letter blanked (with
    ``slash_tails`` each word's ``/vt/vn`` tail too); and the number of words (blank-separated tokens) after the letter
    on each chosen line, (K,) int32 (int64 for texts over 2 GiB). None when a tail is too long to blank. Works a
    chunk of lines at a time."""
    index = spans.dtype  # int32 below 2 GiB: these per-line arrays together are about the size of the text
    lines = np.flatnonzero(chosen).astype(index)
    lengths = spans[lines + 1] - spans[lines]
    ends_at = np.cumsum(lengths, dtype=index)
    begins = ends_at - lengths
    buf = np.empty(int(ends_at[-1]) if len(lines) else 0, np.uint8)
    for lo, hi in _chunks(spans[lines], len(arr)):  # gather, a source chunk at a time
        first, last = lines[lo], lines[hi - 1] + 1
        keep = np.repeat(chosen[first:last], np.diff(spans[first:last + 1]))
        buf[begins[lo]:ends_at[hi - 1]] = arr[spans[first]:spans[last]][keep]
    buf[begins + (starts[lines] - spans[lines])] = ord(" ")
    counts = np.zeros(len(lines), index)
    for lo, hi in _chunks(begins, len(buf)):  # words, and slash tails, a chunk of whole lines at a time
        part = buf[begins[lo]:ends_at[hi - 1]]
        solid = _IS_SOLID[part]
        words = np.flatnonzero(np.greater(solid[1:], solid[:-1]))  # a line's first byte is blank: indent or letter
        del solid
        words += 1
        counts[lo:hi] = (np.searchsorted(words, ends_at[lo:hi] - begins[lo])
                         - np.searchsorted(words, begins[lo:hi] - begins[lo]))
        del words
        if slash_tails and not _blank_slash_tails(part):
            return None
    return buf.tobytes(), counts


def _numbers(text: bytes, dtype, expected: int) -> Optional[np.ndarray]:
    try:
        values = np.fromstring(text, dtype=dtype, sep=" ")
    except ValueError:
        return None
    return values if len(values) == expected else None


def _first_three(values: np.ndarray, counts: np.ndarray) -> np.ndarray:
    if (counts == 3).all():
        return values.reshape(-1, 3)
    offsets = np.cumsum(counts) - counts
    return values[offsets[:, None] + np.arange(3)]


def _blank_slash_tails(buf: np.ndarray) -> bool:
    """Blank each word's ``/vt/vn`` tail in place; False when a tail is longer than `_MAX_SLASH_TAIL`."""
    tail = buf == ord("/")
    if not tail.any():
        return True
    solid = _IS_SOLID[buf]
    for _ in range(_MAX_SLASH_TAIL):
        grow = tail[:-1] & solid[1:] & ~tail[1:]
        if not grow.any():
            buf[tail] = ord(" ")
            return True
        tail[1:] |= grow
    return False


def _fan(corners: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Triangles (F, 3) of polygons given as their corners (sum(counts),) one polygon after another."""
    if (counts == 3).all():
        return corners.reshape(-1, 3)
    offsets = np.cumsum(counts) - counts
    fans = counts - 2
    first = np.repeat(offsets, fans)
    k = np.arange(fans.sum()) - np.repeat(np.cumsum(fans) - fans, fans) + 1
    return np.stack([corners[first], corners[first + k], corners[first + k + 1]], axis=1)


def _parse_vectorised(arr: np.ndarray) -> Optional[Tuple[np.ndarray, np.ndarray]]:
    """`parse_obj` without a Python loop over lines; None when the line-by-line reader has to decide."""
    if not len(arr):
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64)
    lines = _lines(arr)
    if lines is None:
        return None
    spans, starts, ends = lines
    is_v = _commands(arr, starts, ends, "v")
    is_f = _commands(arr, starts, ends, "f")
    del ends

    text, counts = _content(arr, spans, starts, is_v)
    if (counts < 3).any():
        return None
    values = _numbers(text, np.float64, int(counts.sum()))
    del text
    if values is None:
        return None
    vertices = _first_three(values, counts)
    del values

    content = _content(arr, spans, starts, is_f, slash_tails=True)
    del spans, starts
    if content is None or (content[1] < 3).any():
        return None
    text, counts = content
    del content
    corners = _numbers(text, np.int64, int(counts.sum()))
    del text
    if corners is None:
        return None
    corners -= 1
    relative = np.flatnonzero(corners < 0)  # 0 and negative indices count back from the vertices so far
    if len(relative):
        line = np.searchsorted(np.cumsum(counts), relative, side="right")
        corners[relative] += 1 + np.cumsum(is_v)[is_f][line]
    return vertices, _fan(corners, counts)
