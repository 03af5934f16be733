"""Animated glTF 2.0 binary (``.glb``) export of a `MeshSequence` as morph targets, and the matching reader.

Layout written by :func:`write_animated_glb`, for a sequence of ``T`` frames, ``N`` vertices, ``F`` faces:

* one mesh, one triangle primitive; ``POSITION`` = frame 0, indices ``UNSIGNED_INT``;
* ``T - 1`` morph targets, target ``j`` holding the ``POSITION`` displacement ``frame[j + 1] - frame[0]``
  (optionally ``NORMAL`` displacements too); the mesh's default ``weights`` are all zero (frame 0);
* one animation with one channel (path ``weights``) whose sampler has keyframe ``k`` at time ``k / fps`` and
  one-hot weights (target ``k - 1`` has weight 1, all others 0; keyframe 0 is all zeros). With ``LINEAR``
  interpolation each keyframe reproduces its frame exactly and the viewer blends between consecutive frames;
  with ``STEP`` it holds each frame.

With ``loop=True`` a closing keyframe at ``T / fps`` returns to frame 0, so a looping player shows every frame for
``1 / fps`` (the clip lasts ``T / fps``) instead of showing the last frame for no time at all. The animation's
``extras`` mark it (``{"fourd_closing_keyframe": true}``) so :func:`read_animated_glb` can drop it again.

Every buffer view is 4-byte aligned and tightly packed; vertex data views carry ``target`` 34962
(``ARRAY_BUFFER``), the index view 34963 (``ELEMENT_ARRAY_BUFFER``), animation views none. ``POSITION`` accessors
(base and targets) carry exact float32 ``min`` / ``max``, as the specification requires. Vertex normals are written
by default (base + per-target displacements). The scene's ``extras`` hold the sequence's frame range
(``frame_start`` 0, ``frame_end`` T - 1, ``fps``); the animation's keyframes span exactly those frames.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np
import pygltflib as gl

from fourd.data.formats import FormatError, MeshSequence, atomic_path

__all__ = ["write_animated_glb", "read_animated_glb", "vertex_normals", "frame_range"]

ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
_CLOSING_KEY = "fourd_closing_keyframe"

_COMPONENT_DTYPES = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
_TYPE_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}


def frame_range(num_frames: int, fps: float) -> dict:
    """The scene ``extras`` that record the sequence's frame range: ``frame_start``, ``frame_end``, ``fps``."""
    return {"frame_start": 0, "frame_end": int(num_frames) - 1, "fps": float(fps)}


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals.

    vertices: (..., N, 3) float, faces: (F, 3) int. Returns (..., N, 3) float32; vertices on no face (or only on
    degenerate faces) get ``(0, 1, 0)`` so the result is always unit length.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim < 2 or v.shape[-1] != 3:
        raise ValueError(f"vertex_normals: vertices must be (..., N, 3), got {v.shape}")
    if f.ndim != 2 or f.shape[1] != 3:
        raise ValueError(f"vertex_normals: faces must be (F, 3), got {f.shape}")
    tri = v[..., f, :]  # (..., F, 3, 3)
    fn = np.cross(tri[..., 1, :] - tri[..., 0, :], tri[..., 2, :] - tri[..., 0, :])  # (..., F, 3), |fn| = 2 area
    num_v = v.shape[-2]
    lead = v.shape[:-2]
    flat = fn.reshape(-1, f.shape[0], 3)  # (B', F, 3)
    num_b = flat.shape[0]
    # scatter every face normal onto its three corners: one bincount per axis over all batches and corners
    corner = (np.arange(num_b)[:, None, None] * num_v + f[None]).reshape(-1)  # (B' * F * 3,)
    out = np.stack(
        [np.bincount(corner, weights=np.repeat(flat[..., c].reshape(-1), 3), minlength=num_b * num_v)
         for c in range(3)],
        axis=-1,
    ).reshape(num_b, num_v, 3)
    norm = np.linalg.norm(out, axis=-1, keepdims=True)
    ok = norm[..., 0] > 1e-20
    out = np.where(ok[..., None], out / np.where(norm > 0, norm, 1.0), np.array([0.0, 1.0, 0.0]))
    return out.reshape(*lead, num_v, 3).astype(np.float32)


class _BlobBuilder:
    """Collects 4-byte-aligned buffer views and their accessors into one binary buffer."""

    def __init__(self, gltf: gl.GLTF2):
        self.gltf = gltf
        self.chunks: List[bytes] = []
        self.offset = 0

    def add(self, array: np.ndarray, *, accessor_type: str, component: int, target: Optional[int],
            min_max: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        pad = (-len(data)) % 4
        self.gltf.bufferViews.append(
            gl.BufferView(buffer=0, byteOffset=self.offset, byteLength=len(data), target=target)
        )
        self.chunks.append(data + b"\0" * pad)
        self.offset += len(data) + pad
        width = _TYPE_SIZES[accessor_type]
        flat = np.asarray(array).reshape(-1, width)
        acc = gl.Accessor(
            bufferView=len(self.gltf.bufferViews) - 1,
            byteOffset=0,
            componentType=component,
            count=int(flat.shape[0]),
            type=accessor_type,
        )
        if min_max:
            acc.min = [float(x) for x in flat.min(axis=0)]
            acc.max = [float(x) for x in flat.max(axis=0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def blob(self) -> bytes:
        return b"".join(self.chunks)


def _save_glb(gltf: gl.GLTF2, blob: "_BlobBuilder", path, who: str) -> Path:
    """Attach the binary blob as the one buffer and write the ``.glb`` atomically."""
    data = blob.blob()
    gltf.buffers.append(gl.Buffer(byteLength=len(data)))
    gltf.set_binary_blob(data)
    path = Path(path)
    with atomic_path(path, suffix=".glb") as tmp:
        if not gltf.save_binary(str(tmp)):
            raise OSError(f"{who}: pygltflib failed to write {path}")
    return path


def _check_seq(seq, where: str) -> MeshSequence:
    if not isinstance(seq, MeshSequence):
        raise ValueError(f"{where}: seq must be a MeshSequence, got {type(seq).__name__}")
    if len(seq.faces) == 0:
        raise ValueError(f"{where}: seq.faces is empty, shape {seq.faces.shape}; nothing to export")
    if not np.isfinite(seq.vertices).all():
        raise ValueError(f"{where}: seq.vertices (shape {seq.vertices.shape}) contain NaN or infinite values")
    return seq


def write_animated_glb(
    path,
    seq: MeshSequence,
    *,
    fps: float = 10.0,
    loop: bool = True,
    interpolation: str = "LINEAR",
    normals: bool = True,
    name: str = "sequence",
) -> Path:
    """Write ``seq`` (vertices (T, N, 3) float32, faces (F, 3) int64) as an animated ``.glb`` (atomically).

    fps: keyframe rate; keyframe k is at ``k / fps`` seconds. loop: add a closing keyframe back to frame 0 at
    ``T / fps`` (see the module docstring). interpolation: ``"LINEAR"`` or ``"STEP"``. normals: also store vertex
    normals (base + per-target displacements), so viewers shade smoothly instead of per face. A one-frame sequence is written as a static mesh, no animation.
    Returns ``path`` as a `Path`.
    """
    seq = _check_seq(seq, "write_animated_glb")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"write_animated_glb: fps must be a positive number, got {fps}")
    if interpolation not in ("LINEAR", "STEP"):
        raise ValueError(f"write_animated_glb: interpolation must be 'LINEAR' or 'STEP', got {interpolation!r}")
    if seq.num_vertices >= 2**32 - 1:
        raise ValueError(f"write_animated_glb: {seq.num_vertices} vertices do not fit UNSIGNED_INT indices")

    verts = seq.vertices  # (T, N, 3) float32
    num_t = seq.num_frames
    gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator="fourd"))
    blob = _BlobBuilder(gltf)

    idx = blob.add(seq.faces.astype(np.uint32).reshape(-1), accessor_type="SCALAR", component=gl.UNSIGNED_INT,
                   target=ELEMENT_ARRAY_BUFFER, min_max=True)
    base = blob.add(verts[0], accessor_type="VEC3", component=gl.FLOAT, target=ARRAY_BUFFER, min_max=True)
    attributes = gl.Attributes(POSITION=base)
    nrm = None
    if normals:
        nrm = vertex_normals(verts, seq.faces)  # (T, N, 3)
        attributes.NORMAL = blob.add(nrm[0], accessor_type="VEC3", component=gl.FLOAT, target=ARRAY_BUFFER)

    targets = []
    for k in range(1, num_t):
        disp = (verts[k] - verts[0]).astype(np.float32)  # (N, 3)
        tgt = gl.Attributes(
            POSITION=blob.add(disp, accessor_type="VEC3", component=gl.FLOAT, target=ARRAY_BUFFER, min_max=True)
        )
        if nrm is not None:
            tgt.NORMAL = blob.add((nrm[k] - nrm[0]).astype(np.float32), accessor_type="VEC3", component=gl.FLOAT,
                                  target=ARRAY_BUFFER)
        targets.append(tgt)

    primitive = gl.Primitive(attributes=attributes, indices=idx, mode=gl.TRIANGLES, targets=targets)
    mesh = gl.Mesh(primitives=[primitive], weights=[0.0] * (num_t - 1), name=name)
    if num_t > 1:
        mesh.extras = {"targetNames": [f"frame_{k:04d}" for k in range(1, num_t)]}
    gltf.meshes.append(mesh)
    gltf.nodes.append(gl.Node(mesh=0, name=name))
    gltf.scenes.append(gl.Scene(nodes=[0], extras=frame_range(num_t, fps)))
    gltf.scene = 0

    if num_t > 1:
        num_keys = num_t + 1 if loop else num_t
        times = (np.arange(num_keys, dtype=np.float64) / float(fps)).astype(np.float32)
        if np.any(np.diff(times) <= 0):
            raise ValueError(f"write_animated_glb: fps {fps} too high for float32 keyframe times of {num_keys} keys")
        weights = np.zeros((num_keys, num_t - 1), dtype=np.float32)  # (keys, T - 1); key 0 (and closing) = zeros
        weights[np.arange(1, num_t), np.arange(num_t - 1)] = 1.0
        t_acc = blob.add(times, accessor_type="SCALAR", component=gl.FLOAT, target=None, min_max=True)
        w_acc = blob.add(weights.reshape(-1), accessor_type="SCALAR", component=gl.FLOAT, target=None)
        anim = gl.Animation(
            name=f"{name}_morph",
            samplers=[gl.AnimationSampler(input=t_acc, output=w_acc, interpolation=interpolation)],
            channels=[gl.AnimationChannel(sampler=0, target=gl.AnimationChannelTarget(node=0, path="weights"))],
        )
        if loop:
            anim.extras = {_CLOSING_KEY: True}
        gltf.animations.append(anim)

    return _save_glb(gltf, blob, path, "write_animated_glb")


# ------------------------------------------------------------------------------------------------------- reading
def _read_accessor(path, gltf: gl.GLTF2, blob: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` as an array of shape (count, width) (float32 unless it is an integer accessor)."""
    if index is None or not (0 <= index < len(gltf.accessors)):
        raise FormatError(path, f"accessor index {index} out of range ({len(gltf.accessors)} accessors)")
    acc = gltf.accessors[index]
    if acc.sparse is not None:
        raise FormatError(path, f"accessor {index} is sparse; sparse accessors are not supported")
    if acc.componentType not in _COMPONENT_DTYPES or acc.type not in _TYPE_SIZES:
        raise FormatError(path, f"accessor {index} has componentType {acc.componentType}, type {acc.type}")
    dtype = np.dtype(_COMPONENT_DTYPES[acc.componentType]).newbyteorder("<")
    width = _TYPE_SIZES[acc.type]
    count = int(acc.count)
    if acc.bufferView is None:  # all zeros by specification
        return np.zeros((count, width), dtype=dtype)
    view = gltf.bufferViews[acc.bufferView]
    if view.buffer != 0 or blob is None:
        raise FormatError(path, f"accessor {index} reads buffer {view.buffer}; only the GLB binary chunk is supported")
    start = int(view.byteOffset or 0) + int(acc.byteOffset or 0)
    elem = dtype.itemsize * width
    stride = int(view.byteStride or elem)
    end = start + stride * (count - 1) + elem if count else start
    if end > int(view.byteOffset or 0) + int(view.byteLength) or end > len(blob):
        raise FormatError(path, f"accessor {index} runs past its buffer view ({end} > view end or blob size)")
    raw = np.frombuffer(blob, dtype=np.uint8, count=end - start, offset=start) if count else np.zeros(0, np.uint8)
    if stride == elem:
        out = raw.view(dtype).reshape(count, width)
    else:
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
        out = np.ascontiguousarray(rows).view(dtype).reshape(count, width)
    if acc.normalized and dtype.kind in "iu":
        info = np.iinfo(dtype)
        out = np.maximum(out.astype(np.float32) / info.max, -1.0)
    return out


def read_animated_glb(path, *, keep_closing_keyframe: bool = False) -> Tuple[MeshSequence, np.ndarray]:
    """Read a morph-target animated ``.glb`` back into frames, one per keyframe.

    Takes the first mesh's first triangle primitive; frame k = base ``POSITION`` + sum_j w[k, j] * target_j, with
    the weights of the first animation channel that drives the ``weights`` of a node using that mesh (for
    ``CUBICSPLINE`` the keyframe values, not the tangents). Without such an animation a single frame is returned,
    from the mesh's default weights. The closing keyframe written by ``write_animated_glb(loop=True)`` is dropped
    unless ``keep_closing_keyframe``. Node transforms are not applied.

    Returns ``(MeshSequence with vertices (T, N, 3) float32, times (T,) float32 seconds)``.
    Raises `FormatError` naming the file for anything it cannot read.
    """
    path = Path(path)
    try:
        gltf = gl.GLTF2.load_binary(str(path))
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, AttributeError) as exc:
        raise FormatError(path, f"not a readable GLB file ({exc})") from exc
    if gltf is None:
        raise FormatError(path, "no JSON chunk")
    blob = gltf.binary_blob()
    if not gltf.meshes or not gltf.meshes[0].primitives:
        raise FormatError(path, "no mesh with a primitive")
    mesh = gltf.meshes[0]
    prim = mesh.primitives[0]
    if prim.mode not in (None, gl.TRIANGLES):
        raise FormatError(path, f"primitive mode {prim.mode} is not TRIANGLES (4)")
    if prim.attributes.POSITION is None:
        raise FormatError(path, "primitive has no POSITION attribute")
    base = _read_accessor(path, gltf, blob, prim.attributes.POSITION).astype(np.float64)  # (N, 3)
    num_v = base.shape[0]
    if prim.indices is not None:
        faces = _read_accessor(path, gltf, blob, prim.indices).reshape(-1).astype(np.int64)
    else:
        faces = np.arange(num_v, dtype=np.int64)
    if faces.size % 3:
        raise FormatError(path, f"{faces.size} indices is not a multiple of 3")
    faces = faces.reshape(-1, 3)
    targets = [
        _read_accessor(path, gltf, blob, t["POSITION"] if isinstance(t, dict) else t.POSITION).astype(np.float64)
        for t in (prim.targets or [])
    ]
    for j, t in enumerate(targets):
        if t.shape != base.shape:
            raise FormatError(path, f"morph target {j} has {t.shape[0]} positions, base has {num_v}")
    num_targets = len(targets)
    disp = np.stack(targets) if targets else np.zeros((0, num_v, 3))  # (M, N, 3)

    weights, times = None, np.zeros(1, dtype=np.float32)
    node_ids = {i for i, n in enumerate(gltf.nodes) if n.mesh == 0}
    for anim in gltf.animations:
        for ch in anim.channels:
            if ch.target is None or ch.target.path != "weights" or ch.target.node not in node_ids:
                continue
            sampler = anim.samplers[ch.sampler]
            times = _read_accessor(path, gltf, blob, sampler.input).reshape(-1).astype(np.float32)
            out = _read_accessor(path, gltf, blob, sampler.output).reshape(-1).astype(np.float64)
            per_key = 3 * num_targets if sampler.interpolation == "CUBICSPLINE" else num_targets
            if num_targets == 0 or out.size != per_key * times.size:
                raise FormatError(path, f"weights output has {out.size} values for {times.size} keyframes and "
                                        f"{num_targets} targets ({sampler.interpolation})")
            weights = out.reshape(times.size, -1)
            if sampler.interpolation == "CUBICSPLINE":
                weights = weights[:, num_targets : 2 * num_targets]
            if (anim.extras or {}).get(_CLOSING_KEY) and not keep_closing_keyframe and times.size > 1:
                times, weights = times[:-1], weights[:-1]
            break
        if weights is not None:
            break
    if weights is None:
        default = np.asarray(mesh.weights or [0.0] * num_targets, dtype=np.float64)
        if default.size != num_targets:
            raise FormatError(path, f"mesh has {default.size} default weights for {num_targets} targets")
        weights = default[None]  # (1, M)
    frames = base[None] + np.einsum("km,mnc->knc", weights, disp)  # (T, N, 3)
    return MeshSequence(frames.astype(np.float32), faces), times
