"""Readers and writers for the two real dataset formats, and the `MeshSequence` that every stage passes around.

* DeformingThings4D ``.anime`` (little-endian): ``int32 nf, nv, nt``; ``float32`` frame-0 vertices ``(nv, 3)``;
  ``int32`` faces ``(nt, 3)``; ``float32`` offsets ``(nf - 1, nv, 3)``, absolute displacements from frame 0.
* D-FAUST registrations hdf5: one dataset ``'<subject>_<motion>'`` of shape ``(N, 3, T)`` per sequence and one shared
  dataset ``'faces'`` of shape ``(F, 3)``.
* a sequence ``.npz`` (custom data): ``vertices`` ``(T, N, 3)`` float and ``faces`` ``(F, 3)`` integer, no pickles.
* a mesh folder (custom data): ``<sequence>/<frame>.obj`` or ``.ply`` (any case), one mesh per frame, every frame with
  the same vertex count and face list; frames in the order of the numbers in their file names, read as decimals
  (``2.obj`` before ``10.obj``, ``t0.25`` before ``t0.5``); two names with the same numbers (``1.obj``, ``01.obj``)
  are an error. OBJ text is parsed by `fourd.data.obj` (memory a small multiple of the file's size).

Every malformed input raises `FormatError`, whose message names the file and what is wrong. Sizes are checked against
the file before anything is allocated, so a header that claims 10^9 vertices fails at once, and every reader takes a
``max_bytes`` cap on the decoded sequence (counted at the bytes each element really takes: 8 for float64, at least the
4 of float32). Only regular files are opened (a FIFO or device named ``*.anime`` is
refused without blocking). hdf5 external storage, external links and virtual datasets are refused unless they point
inside ``root``. Writers go through a temporary file and ``os.replace``, so a crash never leaves a half-written file
under the final name, and the final file gets the usual ``0666 & ~umask`` mode.
"""

from __future__ import annotations

import os
import re
import stat
import tempfile
import zipfile
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path
from typing import Dict, Iterable, List, Optional

import numpy as np
import trimesh

from fourd.data.obj import ObjError, parse_obj
from fourd.files import file_kind

__all__ = [
    "FormatError",
    "MeshSequence",
    "read_anime",
    "write_anime",
    "read_dfaust",
    "write_dfaust",
    "list_dfaust",
    "read_npz_sequence",
    "write_npz_sequence",
    "read_mesh_folder",
    "write_mesh_folder",
    "atomic_path",
]

_HEADER = np.dtype("<i4")
_FLOAT = np.dtype("<f4")
_FLOAT32_MAX = float(np.finfo(np.float32).max)
MESH_SUFFIXES = (".obj", ".ply")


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
            if self.tmp.exists():  # mkstemp makes 0600; a finished file gets what open() would have given it
                os.chmod(self.tmp, 0o666 & ~current_umask())
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)
        return False


def current_umask() -> int:
    """The process umask (read without changing it where /proc allows)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except OSError:
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def open_regular(path, max_bytes: Optional[int] = None):
    """Open ``path`` for reading in binary, refusing anything but a regular file without blocking on it (a FIFO
    named ``x.anime`` would otherwise hang the reader), and files larger than ``max_bytes``."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except OSError as exc:
        raise FormatError(path, f"cannot read: {exc.strerror or exc}{link_note(path)}") from exc
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise FormatError(path, not_regular(path, info.st_mode))
    if max_bytes is not None and info.st_size > max_bytes:
        os.close(fd)
        raise FormatError(path, f"file has {info.st_size} bytes, more than the limit of {max_bytes} "
                                "(dataset.max_sequence_gib)")
    if hasattr(os, "O_NONBLOCK"):
        os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def link_note(path) -> str:
    """`` (a symbolic link to '<target>')`` when ``path`` is a symbolic link, else ``""``."""
    try:
        return f" (a symbolic link to {os.readlink(path)!r})" if os.path.islink(path) else ""
    except OSError:
        return " (a symbolic link)"


def not_regular(path, mode: int) -> str:
    """Why ``path`` of stat mode ``mode`` (its target's, for a link) is refused: "not a regular file (a FIFO)",
    with the link's target when it is a symbolic link."""
    return f"not a regular file ({file_kind(mode)}){link_note(path)}"


def decoded_bytes(shape, itemsize: int) -> int:
    """Bytes of an array of ``shape`` with elements of ``itemsize`` bytes (float64 count, no int overflow)."""
    return int(np.prod(shape, dtype=np.float64)) * int(itemsize)


def _check_size(path, what: str, num_bytes: int, max_bytes: Optional[int]) -> None:
    if max_bytes is not None and num_bytes > max_bytes:
        raise FormatError(path, f"{what} would decode to {num_bytes / 2**30:.1f} GiB, more than the limit of "
                                f"{max_bytes / 2**30:.1f} GiB (dataset.max_sequence_gib)")


def _check_finite(path, name: str, array: np.ndarray, *, parts_finite: bool = False) -> None:
    """NaN / inf coordinates are an error; when the inputs were finite (``parts_finite``) the cause is overflow."""
    if not np.isfinite(array).all():
        bad = int((~np.isfinite(array)).any(axis=-1).sum()) if array.ndim > 1 else int((~np.isfinite(array)).sum())
        if parts_finite:
            raise FormatError(path, f"{name} overflow float32 ({bad} vertices beyond +-{_FLOAT32_MAX:.3g})")
        raise FormatError(path, f"{name} contain NaN or infinite coordinates ({bad} vertices)")


def _to_float32(path, name: str, array: np.ndarray) -> np.ndarray:
    """``array`` as float32; finite values beyond float32's range are a `FormatError` saying they overflow."""
    if array.dtype != np.float32 and array.size:
        finite = np.isfinite(array)
        if finite.all() and float(np.abs(array).max()) > _FLOAT32_MAX:
            raise FormatError(path, f"{name} overflow float32 (largest |coordinate| {float(np.abs(array).max()):.3g} "
                                    f"> {_FLOAT32_MAX:.3g})")
    return np.ascontiguousarray(array, dtype=np.float32)


def _check_faces(path, faces: np.ndarray, num_vertices: int) -> None:
    if faces.size and (faces.min() < 0 or faces.max() >= num_vertices):
        raise FormatError(
            path,
            f"face indices out of range [0, {num_vertices}): min {int(faces.min())}, max {int(faces.max())}",
        )


# ----------------------------------------------------------------------------------------------------------- .anime
def read_anime(path, *, max_bytes: Optional[int] = None) -> MeshSequence:
    """Read a DeformingThings4D ``.anime`` file into a `MeshSequence` of absolute vertex positions."""
    path = Path(path)
    with open_regular(path) as fh:
        try:
            size = os.fstat(fh.fileno()).st_size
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
            _check_size(path, f"{nf} frames x {nv} vertices", nf * nv * 12, max_bytes)
            v0 = np.frombuffer(fh.read(nv * 12), dtype=_FLOAT).reshape(nv, 3)
            faces = np.frombuffer(fh.read(nt * 12), dtype=_HEADER).reshape(nt, 3).astype(np.int64)
            offsets = np.frombuffer(fh.read((nf - 1) * nv * 12), dtype=_FLOAT).reshape(nf - 1, nv, 3)
        except OSError as exc:
            raise FormatError(path, f"cannot read: {exc.strerror or exc}") from exc
    _check_faces(path, faces, nv)
    _check_finite(path, "frame-0 vertices", v0)
    _check_finite(path, "vertex offsets", offsets)
    vertices = np.empty((nf, nv, 3), dtype=np.float32)
    vertices[0] = v0
    with np.errstate(over="ignore"):
        vertices[1:] = v0[None] + offsets
    _check_finite(path, "vertices (frame 0 + offsets)", vertices, parts_finite=True)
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

    if mode == "r":
        open_regular(path).close()  # never hand a FIFO or a device to HDF5
    try:
        return h5py.File(path, mode)
    except (OSError, ValueError) as exc:
        raise FormatError(path, f"not a readable hdf5 file ({exc})") from exc


def _inside(target: Path, root: Path) -> bool:
    target, root = Path(os.path.realpath(target)), Path(os.path.realpath(root))
    return target == root or root in target.parents


def _link_target(path: Path, h5, name: str, root: Path):
    """The object ``name`` of an open file, after refusing external links that leave ``root``."""
    import h5py

    link = h5.get(name, getlink=True)
    if link is None:
        return None
    if isinstance(link, h5py.ExternalLink):
        target = Path(link.filename)
        target = target if target.is_absolute() else path.parent / target
        if not _inside(target, root):
            raise FormatError(path, f"{name!r} is an external link to {link.filename!r}, outside {str(root)!r}")
    try:
        return h5[name]
    except (KeyError, OSError) as exc:
        raise FormatError(path, f"{name!r} cannot be opened ({exc})") from exc


def _check_storage(path: Path, name: str, ds, root: Path, max_bytes: Optional[int], min_itemsize: int) -> None:
    """Refuse, before reading: external raw storage or virtual sources outside ``root``, a decoded size over
    ``max_bytes`` (elements counted at their own size, at least ``min_itemsize``: the size they are converted to),
    and declared data that the file does not hold (unwritten chunks, a short contiguous block)."""
    _check_size(path, f"dataset {name!r} of shape {ds.shape} ({ds.dtype})",
                decoded_bytes(ds.shape, max(ds.dtype.itemsize, min_itemsize)), max_bytes)
    if ds.external:
        for file_name, _, _ in ds.external:
            target = Path(os.fsdecode(file_name))
            if target.is_absolute() or not _inside(path.parent / target, root) or not _inside(Path.cwd() / target, root):
                raise FormatError(path, f"dataset {name!r} keeps its data in the external file {os.fsdecode(file_name)!r}, "
                                        f"outside {str(root)!r}; refused")
        return
    if ds.is_virtual:
        for source in ds.virtual_sources():
            target = Path(source.file_name)
            if source.file_name != "." and not _inside(target if target.is_absolute() else path.parent / target, root):
                raise FormatError(path, f"dataset {name!r} is virtual, mapped from {source.file_name!r}, outside "
                                        f"{str(root)!r}; refused")
        return
    if ds.chunks is not None:
        expected = int(np.prod([-(-s // c) for s, c in zip(ds.shape, ds.chunks)], dtype=np.float64))
        written = ds.id.get_num_chunks()
        if written < expected:
            raise FormatError(path, f"dataset {name!r} declares shape {ds.shape} ({expected} chunks) but only {written} "
                                    "chunks are written; refused before reading")
    elif ds.id.get_storage_size() < ds.size * ds.dtype.itemsize and ds.size:
        raise FormatError(path, f"dataset {name!r} declares shape {ds.shape} but stores only "
                                f"{ds.id.get_storage_size()} bytes; refused before reading")


def list_dfaust(path) -> List[str]:
    """Sequence keys (``'<subject>_<motion>'``) in a D-FAUST registrations file, sorted."""
    with _open_h5(path) as h5:
        if h5.get("faces", getlink=True) is None:
            raise FormatError(path, "missing dataset 'faces'")
        return sorted(k for k in h5.keys() if k != "faces")


def read_dfaust(path, key: str, *, root=None, max_bytes: Optional[int] = None) -> MeshSequence:
    """Read sequence ``key`` of a D-FAUST registrations hdf5 (dataset ``(N, 3, T)``, shared ``'faces'`` ``(F, 3)``).

    ``root``: external links, external storage and virtual sources must stay inside it (default: the file's folder).
    """
    import h5py

    path = Path(path)
    root = Path(root) if root is not None else path.parent
    with _open_h5(path) as h5:
        fds = _link_target(path, h5, "faces", root)
        if fds is None:
            raise FormatError(path, "missing dataset 'faces'")
        vds = _link_target(path, h5, key, root)
        if vds is None:
            raise FormatError(path, f"missing dataset {key!r} (has {len(h5.keys()) - 1} sequences)")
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
        _check_storage(path, "faces", fds, root, max_bytes, 8)
        _check_storage(path, key, vds, root, max_bytes, 4)
        try:
            faces = fds[()].astype(np.int64)
            raw = vds[()]
        except OSError as exc:
            raise FormatError(path, f"cannot read dataset {key!r} ({exc})") from exc
    _check_finite(path, f"dataset {key!r}", raw.reshape(-1, 3) if raw.ndim else raw)
    vertices = _to_float32(path, f"dataset {key!r}", np.transpose(raw, (2, 0, 1)))
    _check_faces(path, faces, vertices.shape[1])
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


# ------------------------------------------------------------------------------------------------ sequence .npz
def _npz_header(path: Path, zf: zipfile.ZipFile, name: str):
    """(shape, dtype) of member ``name``.npy, read from its header alone."""
    try:
        with zf.open(f"{name}.npy") as fh:
            version = np.lib.format.read_magic(fh)
            read_header = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape, _, dtype = read_header(fh)
    except KeyError:
        raise FormatError(path, f"missing array {name!r} (has {sorted(n[:-4] for n in zf.namelist())})") from None
    except (ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(path, f"array {name!r} has an unreadable header ({exc})") from exc
    return shape, dtype


def read_npz_sequence(path, *, max_bytes: Optional[int] = None) -> MeshSequence:
    """Read a sequence ``.npz``: ``vertices`` (T, N, 3) float, ``faces`` (F, 3) integer (no pickles).

    Shapes and dtypes are checked from the array headers before any data is read."""
    path = Path(path)
    with open_regular(path) as fh:
        try:
            with zipfile.ZipFile(fh) as zf:
                vshape, vdtype = _npz_header(path, zf, "vertices")
                fshape, fdtype = _npz_header(path, zf, "faces")
                if len(vshape) != 3 or vshape[2] != 3 or min(vshape) == 0:
                    raise FormatError(path, f"array 'vertices' has shape {vshape}; expected (T, N, 3) with T, N > 0")
                if len(fshape) != 2 or fshape[1] != 3 or fshape[0] == 0:
                    raise FormatError(path, f"array 'faces' has shape {fshape}; expected (F, 3) with F > 0")
                if vdtype.kind != "f":
                    raise FormatError(path, f"array 'vertices' has dtype {vdtype}; expected floats")
                if fdtype.kind not in "iu":
                    raise FormatError(path, f"array 'faces' has dtype {fdtype}; expected integers")
                _check_size(path, f"array 'vertices' of shape {vshape} ({vdtype})",
                            decoded_bytes(vshape, max(vdtype.itemsize, 4)), max_bytes)
                _check_size(path, f"array 'faces' of shape {fshape} ({fdtype})",
                            decoded_bytes(fshape, max(fdtype.itemsize, 8)), max_bytes)
                arrays = {}
                for name in ("vertices", "faces"):
                    with zf.open(f"{name}.npy") as member:
                        arrays[name] = np.lib.format.read_array(member, allow_pickle=False)
        except FormatError:
            raise
        except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
            raise FormatError(path, f"not a readable .npz ({exc})") from exc
    raw = arrays["vertices"]
    _check_finite(path, "vertices", raw)
    vertices = _to_float32(path, "vertices", raw)
    faces = arrays["faces"].astype(np.int64)
    _check_faces(path, faces, vertices.shape[1])
    return MeshSequence(vertices, faces)


def write_npz_sequence(path, seq: MeshSequence) -> None:
    """Write ``seq`` as a sequence ``.npz`` (``vertices`` (T, N, 3) float32, ``faces`` (F, 3) int64), atomically."""
    with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, vertices=seq.vertices.astype(np.float32), faces=seq.faces.astype(np.int64))


# ------------------------------------------------------------------------------------------------- mesh folders
_NUMBER = re.compile(r"(\d+(?:\.\d+)?)")


def frame_key(name: str) -> tuple:
    """Sort key of a frame file's stem: its text between numbers, and each number (digits with an optional decimal
    part) by value, so ``2`` < ``10`` and ``t0.25`` < ``t0.5``; ``1``, ``01`` and ``1.0`` have one key."""
    parts = _NUMBER.split(name)
    return tuple(Decimal(p) if i % 2 else p for i, p in enumerate(parts))


def mesh_frames(folder) -> List[Path]:
    """The frame files of a mesh folder (``*.obj`` or ``*.ply`` in any case, directly inside it), ordered by
    `frame_key`; two files with one key (``1.obj``, ``01.obj``) are a `FormatError` naming them."""
    folder = Path(folder)
    frames = sorted((p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES), key=lambda p: p.name)
    keyed = sorted(((frame_key(p.stem), p) for p in frames), key=lambda kp: kp[0])
    for (k1, p1), (k2, _) in zip(keyed, keyed[1:]):
        if k1 == k2:
            tied = [p.name for k, p in keyed if k == k1]
            raise FormatError(folder, f"frames {', '.join(tied)} have the same numbers in their names, so their order "
                                      "is unknown; rename them (frames are ordered by the numbers in their names)")
    return [p for _, p in keyed]


def _read_frame(path: Path, max_bytes: Optional[int]):
    """Vertices (N, 3) float64 and triangles (F, 3) int64 of one frame file."""
    with open_regular(path, max_bytes) as fh:
        try:
            data = fh.read()
        except OSError as exc:
            raise FormatError(path, f"cannot read: {exc.strerror or exc}") from exc
    if path.suffix.lower() == ".obj":
        try:
            return parse_obj(data)
        except ObjError as exc:
            raise FormatError(path, str(exc)) from None
    import io

    try:
        mesh = trimesh.load(io.BytesIO(data), file_type="ply", process=False, force="mesh")
    except Exception as exc:  # trimesh raises many kinds on a malformed PLY
        raise FormatError(path, f"not a readable PLY ({type(exc).__name__}: {exc})") from exc
    return np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)


def read_mesh_folder(folder, *, max_bytes: Optional[int] = None) -> MeshSequence:
    """Read a folder of per-frame meshes (``<frame>.obj`` / ``.ply``, ordered by `frame_key`) sharing one face list.

    The sequence (T, N, 3) float32 is allocated once frame 0 gives N, after the size check; each frame is then
    parsed and copied in, so at most one frame is held in float64."""
    folder = Path(folder)
    frames = mesh_frames(folder) if folder.is_dir() else []
    if not frames:
        raise FormatError(folder, "no .obj or .ply frames in this folder")
    suffixes = {p.suffix.lower() for p in frames}
    if len(suffixes) > 1:
        raise FormatError(folder, f"mixes frame formats {sorted(suffixes)}; use one")
    vertices, faces = None, None
    for t, frame in enumerate(frames):
        v, f = _read_frame(frame, max_bytes)
        if len(v) == 0 or len(f) == 0:
            raise FormatError(frame, f"has {len(v)} vertices and {len(f)} faces; a frame needs both")
        if faces is None:
            faces = f
            _check_faces(frame, faces, len(v))
            _check_size(folder, f"{len(frames)} frames x {len(v)} vertices", decoded_bytes((len(frames), len(v), 3), 4),
                        max_bytes)
            vertices = np.empty((len(frames), len(v), 3), np.float32)
        elif len(v) != vertices.shape[1]:
            raise FormatError(frame, f"has {len(v)} vertices but {frames[0].name} has {vertices.shape[1]}; every frame "
                                     "needs the same vertices (fixed topology)")
        elif f.shape != faces.shape or not np.array_equal(f, faces):
            raise FormatError(frame, f"has a different face list from {frames[0].name}; every frame needs the same one")
        _check_finite(frame, "vertices", v)
        vertices[t] = _to_float32(frame, "vertices", v)
        del v, f
    return MeshSequence(vertices, faces)


def write_mesh_folder(folder, seq: MeshSequence, *, file_type: str = "obj") -> List[Path]:
    """Write ``seq`` as ``<folder>/<t:04d>.<file_type>`` (obj or ply), one mesh per frame, each atomically."""
    if f".{file_type}" not in MESH_SUFFIXES:
        raise ValueError(f"write_mesh_folder: file_type must be 'obj' or 'ply', got {file_type!r}")
    paths = []
    for t in range(seq.num_frames):
        path = Path(folder) / f"{t:04d}.{file_type}"
        with atomic_path(path, suffix=f".{file_type}") as tmp:
            if file_type == "obj":
                lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in seq.vertices[t].tolist()]
                lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in seq.faces.tolist()]
                tmp.write_text("\n".join(lines) + "\n")
            else:
                tmp.write_bytes(trimesh.exchange.ply.export_ply(seq.frame(t), encoding="binary"))
        paths.append(path)
    return paths
