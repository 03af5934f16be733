"""Readers and writers for the two real dataset formats, and the `MeshSequence` that every stage passes around.

* DeformingThings4D ``.anime`` (little-endian): ``int32 nf, nv, nt``; ``float32`` frame-0 vertices ``(nv, 3)``;
  ``int32`` faces ``(nt, 3)``; ``float32`` offsets ``(nf - 1, nv, 3)``, absolute displacements from frame 0.
* D-FAUST registrations hdf5: one dataset ``'<subject>_<motion>'`` of shape ``(N, 3, T)`` per sequence and one shared
  dataset ``'faces'`` of shape ``(F, 3)``.

Every malformed input raises `FormatError`, whose message names the file and what is wrong. Sizes are checked against
the file before anything is allocated, so a header that claims 10^9 vertices fails at once. Writers go through a
temporary file and ``os.replace``, so a crash never leaves a half-written file under the final name.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, Iterable, List

import numpy as np
import trimesh

__all__ = [
    "FormatError",
    "MeshSequence",
    "read_anime",
    "write_anime",
    "read_dfaust",
    "write_dfaust",
    "list_dfaust",
    "atomic_path",
]

_HEADER = np.dtype("<i4")
_FLOAT = np.dtype("<f4")


class FormatError(ValueError):
    """A dataset file is malformed. ``path`` and ``problem`` are kept as attributes."""

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{self.path}: {problem}")


@dataclass
class MeshSequence:
    """A deforming triangle mesh with fixed topology.

    vertices: (T, N, 3) float32, faces: (F, 3) int64 indices into the N vertices.
    """

    vertices: np.ndarray
    faces: np.ndarray

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        if self.vertices.ndim != 3 or self.vertices.shape[-1] != 3 or self.vertices.shape[0] < 1:
            raise ValueError(f"MeshSequence.vertices must be (T, N, 3) with T >= 1, got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[-1] != 3:
            raise ValueError(f"MeshSequence.faces must be (F, 3), got {self.faces.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= self.vertices.shape[1]):
            raise ValueError(
                f"MeshSequence.faces index outside [0, {self.vertices.shape[1]}): "
                f"min {self.faces.min()}, max {self.faces.max()}"
            )

    @property
    def num_frames(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[1])

    def frame(self, t: int) -> trimesh.Trimesh:
        """Frame ``t`` as a `trimesh.Trimesh` (no vertex merging or reordering)."""
        return trimesh.Trimesh(self.vertices[t], self.faces, process=False)

    def select_frames(self, indices: Iterable[int]) -> "MeshSequence":
        return MeshSequence(self.vertices[np.asarray(list(indices), dtype=np.int64)], self.faces)


class atomic_path:
    """Context manager giving a temporary path beside ``path``; on success it is renamed onto ``path``.

    On an exception the temporary file is removed and ``path`` is left as it was.
    """

    def __init__(self, path, suffix: str = ""):
        self.path = Path(path)
        self.suffix = suffix

    def __enter__(self) -> Path:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=f"{self.suffix}.tmp", dir=self.path.parent)
        os.close(fd)
        self.tmp = Path(tmp)
        return self.tmp

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def _check_finite(path, name: str, array: np.ndarray) -> None:
    if not np.isfinite(array).all():
        bad = int((~np.isfinite(array)).any(axis=-1).sum()) if array.ndim > 1 else int((~np.isfinite(array)).sum())
        raise FormatError(path, f"{name} contain NaN or infinite coordinates ({bad} vertices)")


def _check_faces(path, faces: np.ndarray, num_vertices: int) -> None:
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise FormatError(
            path,
            f"face indices out of range [0, {num_vertices}): min {int(faces.min())}, max {int(faces.max())}",
        )


# ----------------------------------------------------------------------------------------------------------- .anime
def read_anime(path) -> MeshSequence:
    """Read a DeformingThings4D ``.anime`` file into a `MeshSequence` of absolute vertex positions."""
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            header = fh.read(12)
            if len(header) < 12:
                raise FormatError(path, f"truncated header: {len(header)} of 12 bytes")
            nf, nv, nt = (int(x) for x in np.frombuffer(header, dtype=_HEADER))
            for name, value in (("frame count", nf), ("vertex count", nv), ("face count", nt)):
                if value <= 0:
                    raise FormatError(path, f"header {name} is {value}; must be positive")
            expected = 12 + 4 * (nv * 3 + nt * 3 + (nf - 1) * nv * 3)
            if size != expected:
                raise FormatError(
                    path,
                    f"header says {nf} frames, {nv} vertices, {nt} faces = {expected} bytes, but the file has "
                    f"{size} bytes" + (" (truncated)" if size < expected else " (trailing data)"),
                )
            v0 = np.frombuffer(fh.read(nv * 12), dtype=_FLOAT).reshape(nv, 3)
            faces = np.frombuffer(fh.read(nt * 12), dtype=_HEADER).reshape(nt, 3).astype(np.int64)
            offsets = np.frombuffer(fh.read((nf - 1) * nv * 12), dtype=_FLOAT).reshape(nf - 1, nv, 3)
    except OSError as exc:
        raise FormatError(path, f"cannot read: {exc.strerror or exc}") from exc
    _check_faces(path, faces, nv)
    vertices = np.empty((nf, nv, 3), dtype=np.float32)
    vertices[0] = v0
    vertices[1:] = v0[None] + offsets
    _check_finite(path, "vertices", vertices)
    return MeshSequence(vertices, faces)


def write_anime(path, seq: MeshSequence) -> None:
    """Write ``seq`` as a DeformingThings4D ``.anime`` file (atomically)."""
    v = seq.vertices.astype(_FLOAT)
    header = np.array([seq.num_frames, seq.num_vertices, len(seq.faces)], dtype=_HEADER)
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(header.tobytes())
        fh.write(v[0].tobytes())
        fh.write(seq.faces.astype(_HEADER).tobytes())
        fh.write((v[1:] - v[0][None]).astype(_FLOAT).tobytes())


# ---------------------------------------------------------------------------------------------------------- D-FAUST
def _open_h5(path, mode="r"):
    import h5py

    try:
        return h5py.File(path, mode)
    except (OSError, ValueError) as exc:
        raise FormatError(path, f"not a readable hdf5 file ({exc})") from exc


def list_dfaust(path) -> List[str]:
    """Sequence keys (``'<subject>_<motion>'``) in a D-FAUST registrations file, sorted."""
    with _open_h5(path) as h5:
        if "faces" not in h5:
            raise FormatError(path, "missing dataset 'faces'")
        return sorted(k for k in h5.keys() if k != "faces")


def read_dfaust(path, key: str) -> MeshSequence:
    """Read sequence ``key`` of a D-FAUST registrations hdf5 (dataset ``(N, 3, T)``, shared ``'faces'`` ``(F, 3)``)."""
    import h5py

    with _open_h5(path) as h5:
        if "faces" not in h5:
            raise FormatError(path, "missing dataset 'faces'")
        if key not in h5:
            raise FormatError(path, f"missing dataset {key!r} (has {len(h5.keys()) - 1} sequences)")
        fds, vds = h5["faces"], h5[key]
        if not isinstance(fds, h5py.Dataset) or not isinstance(vds, h5py.Dataset):
            raise FormatError(path, f"'faces' and {key!r} must be datasets, not groups")
        if fds.ndim != 2 or fds.shape[1] != 3 or fds.shape[0] == 0:
            raise FormatError(path, f"dataset 'faces' has shape {fds.shape}; expected (F, 3) with F > 0")
        if vds.ndim != 3 or vds.shape[1] != 3 or vds.shape[0] == 0 or vds.shape[2] == 0:
            raise FormatError(path, f"dataset {key!r} has shape {vds.shape}; expected (N, 3, T) with N, T > 0")
        if fds.dtype.kind not in "iu":
            raise FormatError(path, f"dataset 'faces' has dtype {fds.dtype}; expected integers")
        if vds.dtype.kind != "f":
            raise FormatError(path, f"dataset {key!r} has dtype {vds.dtype}; expected floats")
        faces = fds[()].astype(np.int64)
        vertices = np.ascontiguousarray(np.transpose(vds[()], (2, 0, 1)), dtype=np.float32)
    _check_faces(path, faces, vertices.shape[1])
    _check_finite(path, f"dataset {key!r}", vertices)
    return MeshSequence(vertices, faces)


def write_dfaust(path, sequences: Dict[str, MeshSequence]) -> None:
    """Write sequences (all with one face list, as in D-FAUST) to a registrations hdf5 file (atomically)."""
    import h5py

    if not sequences:
        raise ValueError("write_dfaust: no sequences given")
    items = sorted(sequences.items())
    faces = items[0][1].faces
    for key, seq in items:
        if key == "faces":
            raise ValueError("write_dfaust: 'faces' is reserved and cannot name a sequence")
        if seq.faces.shape != faces.shape or not np.array_equal(seq.faces, faces):
            raise ValueError(f"write_dfaust: sequence {key!r} has a different face list; D-FAUST shares one")
    with atomic_path(path, suffix=".hdf5") as tmp:
        with h5py.File(tmp, "w") as h5:
            h5.create_dataset("faces", data=faces.astype(np.int32))
            for key, seq in items:
                h5.create_dataset(key, data=np.transpose(seq.vertices, (1, 2, 0)).astype(np.float32))
