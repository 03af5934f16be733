"""Writing generated sequences to disk, and reading users' own meshes and point clouds.

:func:`export_sequence` writes, for one `MeshSequence` called ``name`` under ``out_dir``::

    <name>/frame_0000.obj ...   one OBJ (or PLY) per frame, same vertex order and faces in every frame
    <name>.glb                  one animated glTF binary (morph targets + weights animation, see fourd.io.gltf)
    <name>.rigged.glb           with ``rig=``: the same motion as a glTF skin, one joint per part (fourd.io.skinned)
    <name>.anime                DeformingThings4D format (fourd.data.formats.write_anime)
    <name>.npz                  ``vertices`` (T, N, 3) float32, ``faces`` (F, 3) int64, ``fps``

Every file goes through a temporary file beside it and ``os.replace``, so an interrupted export never leaves a
half-written file under its final name.
"""

from __future__ import annotations

import logging
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Dict, Iterable, List, Optional, Tuple, Union

import numpy as np
import trimesh

from fourd.data.formats import FormatError, MeshSequence, atomic_path, write_anime
from fourd.io.gltf import write_animated_glb
from fourd.io.skinned import write_rigged_glb

__all__ = [
    "EXPORT_FORMATS",
    "MESH_EXTENSIONS",
    "POINT_CLOUD_EXTENSIONS",
    "RiggedMotion",
    "export_sequence",
    "write_frame",
    "load_mesh",
    "load_point_cloud",
]

log = logging.getLogger(__name__)

EXPORT_FORMATS = ("glb", "rigged_glb", "obj", "ply", "anime", "npz")
MESH_EXTENSIONS = (".obj", ".ply", ".off", ".stl", ".glb", ".gltf")
POINT_CLOUD_EXTENSIONS = (".ply", ".xyz", ".npy", ".npz", ".obj")


@dataclass
class RiggedMotion:
    """A sequence's deformation representation: rest vertices v0 (N, 3), skinning weights (N, K), part centres
    (K, 3) and per-frame part transforms (T, K, 7) ``[t, q]`` (numpy arrays or torch tensors)."""

    v0: Any
    weights: Any
    centers: Any
    transforms: Any


def write_frame(path, vertices: np.ndarray, faces: np.ndarray, *, file_type: str) -> Path:
    """Write one triangle mesh (vertices (N, 3) float, faces (F, 3) int) as ``obj`` or ``ply``, atomically.

    Vertex order is kept (no merging); PLY is binary little-endian.
    """
    v = np.asarray(vertices)
    f = np.asarray(faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise ValueError(f"write_frame: vertices must be (N, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"write_frame: faces must be (F, 3), got {f.shape}")
    if file_type not in ("obj", "ply"):
        raise ValueError(f"write_frame: file_type must be 'obj' or 'ply', got {file_type!r}")
    mesh = trimesh.Trimesh(v, f, process=False)
    if file_type == "obj":
        data = trimesh.exchange.obj.export_obj(mesh, include_normals=False, include_color=False,
                                               include_texture=False, digits=9)
        mode = "w"
    else:
        data = trimesh.exchange.ply.export_ply(mesh, encoding="binary", include_attributes=False)
        mode = "wb"
    path = Path(path)
    with atomic_path(path, suffix=f".{file_type}") as tmp, open(tmp, mode) as fh:
        fh.write(data)
    return path


def export_sequence(
    seq: MeshSequence,
    out_dir,
    name: str,
    *,
    formats: Iterable[str] = ("glb", "obj", "anime", "npz"),
    fps: float = 10.0,
    loop: bool = True,
    rig: Optional[RiggedMotion] = None,
) -> Dict[str, Union[Path, List[Path]]]:
    """Export ``seq`` (vertices (T, N, 3) float32, faces (F, 3) int64) in each of ``formats``.

    formats: any of ``"obj"``, ``"ply"`` (one file per frame, ``<out_dir>/<name>/frame_0000.<ext>``), ``"glb"``
    (``<out_dir>/<name>.glb``, animated at ``fps``, ``loop`` as in `write_animated_glb`), ``"rigged_glb"``
    (``<out_dir>/<name>.rigged.glb`` from ``rig``, see `write_rigged_glb`), ``"anime"``, ``"npz"``.
    Returns ``{format: path}``, with a list of per-frame paths for ``obj`` / ``ply``.
    """
    if not isinstance(seq, MeshSequence):
        raise ValueError(f"export_sequence: seq must be a MeshSequence, got {type(seq).__name__}")
    formats = tuple(formats)
    unknown = [f for f in formats if f not in EXPORT_FORMATS]
    if unknown:
        raise ValueError(f"export_sequence: unknown formats {unknown}; choose from {EXPORT_FORMATS}")
    if "rigged_glb" in formats and rig is None:
        raise ValueError("export_sequence: format 'rigged_glb' needs rig=RiggedMotion(v0, weights, centers, transforms)")
    if not name or Path(name).name != name or name in (".", ".."):
        raise ValueError(f"export_sequence: name must be a plain file name, got {name!r}")
    if not np.isfinite(seq.vertices).all():
        raise ValueError(f"export_sequence: seq.vertices (shape {seq.vertices.shape}) contain NaN or inf")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    written: Dict[str, Union[Path, List[Path]]] = {}
    for fmt in dict.fromkeys(formats):  # keep order, drop repeats
        if fmt in ("obj", "ply"):
            frame_dir = out_dir / name
            frame_dir.mkdir(parents=True, exist_ok=True)
            written[fmt] = [
                write_frame(frame_dir / f"frame_{t:04d}.{fmt}", seq.vertices[t], seq.faces, file_type=fmt)
                for t in range(seq.num_frames)
            ]
        elif fmt == "glb":
            written[fmt] = write_animated_glb(out_dir / f"{name}.glb", seq, fps=fps, loop=loop, name=name)
        elif fmt == "rigged_glb":
            report = write_rigged_glb(out_dir / f"{name}.rigged.glb", rig.v0, seq.faces, rig.weights, rig.centers,
                                      rig.transforms, fps=fps, loop=loop, name=name)
            log.info("%s: top-4 skinning weights drop at most %.3g of a vertex's weight; vertices move at most %.3g",
                     report.path, report.dropped_weight_max, report.position_error_max)
            written[fmt] = report.path
        elif fmt == "anime":
            path = out_dir / f"{name}.anime"
            write_anime(path, seq)
            written[fmt] = path
        elif fmt == "npz":
            path = out_dir / f"{name}.npz"
            with atomic_path(path, suffix=".npz") as tmp, open(tmp, "wb") as fh:
                np.savez_compressed(fh, vertices=seq.vertices, faces=seq.faces, fps=np.float32(fps))
            written[fmt] = path
    return written


# --------------------------------------------------------------------------------------------------- loading
def _existing(path, what: str, extensions: Tuple[str, ...]) -> Path:
    path = Path(path)
    ext = path.suffix.lower()
    if ext not in extensions:
        raise FormatError(path, f"unsupported {what} extension {ext!r}; supported: {', '.join(extensions)}")
    if not path.is_file():
        raise FormatError(path, "no such file")
    if path.stat().st_size == 0:
        raise FormatError(path, "file is empty")
    return path


def _trimesh_load(path: Path):
    try:
        return trimesh.load(str(path), process=False)
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, IndexError, struct.error, ...)
        raise FormatError(path, f"unreadable ({type(exc).__name__}: {exc})") from exc


def load_mesh(path) -> Tuple[np.ndarray, np.ndarray]:
    """Load a user's triangle mesh (.obj, .ply, .off, .stl, .glb/.gltf through trimesh; vertex order kept).

    Polygons are triangulated by trimesh; a scene (glTF) is flattened with its node transforms applied.
    Returns ``(vertices (N, 3) float32, faces (F, 3) int64)``. Raises `FormatError` (a ValueError) naming the file
    when it is missing, empty, unreadable, not a triangle mesh (e.g. a point cloud), or has non-finite vertices.
    """
    path = _existing(path, "mesh", MESH_EXTENSIONS)
    loaded = _trimesh_load(path)
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
        if not meshes:
            raise FormatError(path, "scene holds no triangle mesh")
        loaded = trimesh.util.concatenate(meshes) if len(meshes) > 1 else meshes[0]
    if not isinstance(loaded, trimesh.Trimesh):
        raise FormatError(path, f"not a triangle mesh (trimesh read a {type(loaded).__name__})")
    vertices = np.asarray(loaded.vertices, dtype=np.float32)
    faces = np.asarray(loaded.faces, dtype=np.int64)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
        raise FormatError(path, f"no vertices (shape {vertices.shape})")
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise FormatError(path, f"no triangle faces (faces shape {faces.shape}); is it a point cloud?")
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise FormatError(path, f"face indices outside [0, {len(vertices)})")
    if not np.isfinite(vertices).all():
        raise FormatError(path, "vertices contain NaN or infinite coordinates")
    return vertices, faces


def _points_from_array(path: Path, array) -> np.ndarray:
    a = np.asarray(array)
    if a.dtype.kind not in "fiu":
        raise FormatError(path, f"point array has dtype {a.dtype}; expected numbers")
    if a.ndim != 2 or a.shape[1] < 3:
        raise FormatError(path, f"point array has shape {a.shape}; expected (N, 3) (extra columns are ignored)")
    return a[:, :3]


def load_point_cloud(path) -> np.ndarray:
    """Load a point cloud: .ply (vertices; faces ignored), .xyz (text, first 3 columns), .npy ((N, 3) array),
    .npz (array ``points``, else ``vertices``, else the only array), .obj (its ``v`` lines).

    Returns (N, 3) float32 with N >= 1. Raises `FormatError` (a ValueError) naming the file on any problem.
    """
    path = _existing(path, "point cloud", POINT_CLOUD_EXTENSIONS)
    ext = path.suffix.lower()
    if ext == ".ply":
        loaded = _trimesh_load(path)
        if not hasattr(loaded, "vertices"):
            raise FormatError(path, f"no vertices (trimesh read a {type(loaded).__name__})")
        points = _points_from_array(path, np.asarray(loaded.vertices))
    elif ext == ".xyz":
        try:
            points = _points_from_array(path, np.loadtxt(path, dtype=np.float64, ndmin=2, comments="#"))
        except ValueError as exc:
            raise FormatError(path, f"unreadable text point list ({exc})") from exc
    elif ext == ".npy":
        try:
            points = _points_from_array(path, np.load(path, allow_pickle=False))
        except (ValueError, OSError) as exc:
            raise FormatError(path, f"unreadable .npy ({exc})") from exc
    elif ext == ".npz":
        try:
            with np.load(path, allow_pickle=False) as data:
                keys = list(data.keys())
                key = next((k for k in ("points", "vertices") if k in keys), keys[0] if len(keys) == 1 else None)
                if key is None:
                    raise FormatError(path, f"no array 'points' or 'vertices' among {keys}")
                points = _points_from_array(path, data[key])
        except (ValueError, OSError) as exc:
            if isinstance(exc, FormatError):
                raise
            raise FormatError(path, f"unreadable .npz ({exc})") from exc
    else:  # .obj: read 'v x y z' lines directly; trimesh drops vertices that no face uses
        rows = []
        try:
            with open(path, "r", errors="replace") as fh:
                for line in fh:
                    if line.startswith("v "):
                        rows.append([float(x) for x in line.split()[1:4]])
        except ValueError as exc:
            raise FormatError(path, f"bad vertex line ({exc})") from exc
        if any(len(r) != 3 for r in rows):
            raise FormatError(path, "a vertex line has fewer than 3 coordinates")
        points = np.asarray(rows, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise FormatError(path, "no points")
    points = points.astype(np.float32)
    if not np.isfinite(points).all():
        raise FormatError(path, "points contain NaN or infinite coordinates")
    return points
