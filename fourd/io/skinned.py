"""Rigged glTF 2.0 binary (``.glb``): the deformation representation written as a glTF skin, and its reader.

The deformation representation already is a rig: K parts with per-vertex skinning weights (N, K), part centres
c_k (K, 3) and per-frame rigid transforms (T, K, 7) ``[tx, ty, tz, qw, qx, qy, qz]``, part k mapping
``x -> R(q) (x - c_k) + t``. :func:`write_rigged_glb` writes it so Blender, game engines and glTF viewers play it
as an armature:

* node 0: the mesh (``POSITION`` = the rest vertices v0, ``NORMAL``, ``JOINTS_0`` / ``WEIGHTS_0``) with skin 0;
  node 1: the rig root (identity), parent of nodes ``2 .. K + 1``, one joint per part with rest translation
  ``c_k``; the inverse bind matrix of joint k is the translation by ``-c_k``. So at frame t joint k carries
  translation ``t_k(t)`` and rotation ``q_k(t)``, and its skinning matrix is exactly ``x -> R(q) (x - c_k) + t``.
* glTF stores at most 4 influences per vertex (``JOINTS_0``/``WEIGHTS_0``): the 4 largest weights are kept and
  renormalised to sum to one. :class:`RigReport` says what that costs (dropped weight mass, and the largest
  vertex distance between full-K LBS and the written 4-influence skin over every frame).
* one animation: per joint a ``translation`` and a ``rotation`` channel, keyframe k at ``k / fps``; with
  ``loop=True`` a closing keyframe at ``T / fps`` returns to frame 0 (marked in the animation's ``extras``, as in
  ``fourd.io.gltf``). Quaternions are written ``(x, y, z, w)`` as glTF wants, normalised, and sign-flipped where
  needed so consecutive keyframes lie in one hemisphere (a viewer's slerp takes the short way).
* the scene's ``extras`` hold ``frame_start``, ``frame_end`` and ``fps`` of the sequence; the skin's ``extras``
  hold ``fourd_top4``: ``dropped_weight_max`` and ``position_error_max`` of the `RigReport`.

:func:`read_skinned_glb` evaluates any skinned glTF of this shape (node hierarchy, TRS or matrix nodes,
``LINEAR`` / ``STEP`` translation, rotation and scale channels) at its keyframes, independently of
``fourd.ops.lbs``; the tests compare the two.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Tuple

import numpy as np
import pygltflib as gl

from fourd.data.formats import FormatError, MeshSequence
from fourd.io.gltf import (ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, _CLOSING_KEY, _BlobBuilder, _read_accessor, _save_glb,
                           frame_range, vertex_normals)

__all__ = ["RigReport", "top_weights", "write_rigged_glb", "read_skinned_glb"]

#: glTF's JOINTS_0 / WEIGHTS_0 hold 4 influences per vertex
MAX_INFLUENCES = 4


@dataclass
class RigReport:
    """What a rigged export wrote and what limiting every vertex to 4 influences cost."""

    path: Path
    num_parts: int
    num_frames: int
    #: weight mass outside each vertex's 4 largest weights, as a fraction of its row sum: max and mean over vertices
    dropped_weight_max: float
    dropped_weight_mean: float
    #: vertex distance between LBS with the full (N, K) weights and with the written top-4 weights, over all frames
    position_error_max: float
    position_error_mean: float


def top_weights(weights: np.ndarray, count: int = MAX_INFLUENCES) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The ``count`` largest weights per vertex, renormalised to sum to one.

    weights: (N, K) float, non-negative, every row with a positive sum. Returns ``(joints (N, count) int64,
    weights (N, count) float64 summing to 1 per row, dropped (N,) float64 = mass outside them / row sum)``, columns
    in decreasing weight; a zero weight (with K < count, the extra columns too) has joint 0.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] < 1:
        raise ValueError(f"top_weights: weights must be (N, K), got {w.shape}")
    if not np.isfinite(w).all() or (w < 0).any():
        raise ValueError("top_weights: weights must be finite and non-negative")
    total = w.sum(axis=1)  # (N,)
    if (total <= 0).any():
        raise ValueError(f"top_weights: {(total <= 0).sum()} vertices have all-zero weights")
    n, k = w.shape
    keep = min(count, k)
    order = np.argsort(-w, axis=1, kind="stable")[:, :keep]  # (N, keep)
    kept = np.take_along_axis(w, order, axis=1)
    joints = np.zeros((n, count), dtype=np.int64)
    out = np.zeros((n, count), dtype=np.float64)
    out[:, :keep] = kept / kept.sum(axis=1, keepdims=True)
    joints[:, :keep] = np.where(kept > 0, order, 0)  # glTF wants joint 0 wherever the weight is 0
    return joints, out, 1.0 - kept.sum(axis=1) / total


def _as_array(name: str, x, shape_hint: str) -> np.ndarray:
    try:
        import torch

        if isinstance(x, torch.Tensor):
            x = x.detach().cpu().numpy()
    except ImportError:  # pragma: no cover - torch is a dependency
        pass
    a = np.asarray(x)
    if a.dtype.kind not in "fiu":
        raise ValueError(f"write_rigged_glb: {name} must be numbers {shape_hint}, got dtype {a.dtype}")
    return a


def _check_rig(v0, faces, weights, centers, transforms):
    v0 = _as_array("v0", v0, "(N, 3)").astype(np.float64)
    faces = _as_array("faces", faces, "(F, 3)").astype(np.int64)
    weights = _as_array("weights", weights, "(N, K)").astype(np.float64)
    centers = _as_array("centers", centers, "(K, 3)").astype(np.float64)
    transforms = _as_array("transforms", transforms, "(T, K, 7)").astype(np.float64)
    if v0.ndim != 2 or v0.shape[1] != 3 or len(v0) == 0:
        raise ValueError(f"write_rigged_glb: v0 must be (N, 3) with N >= 1, got {v0.shape}")
    n = len(v0)
    if faces.ndim != 2 or faces.shape[1] != 3 or len(faces) == 0:
        raise ValueError(f"write_rigged_glb: faces must be (F, 3) with F >= 1, got {faces.shape}")
    if faces.min() < 0 or faces.max() >= n:
        raise ValueError(f"write_rigged_glb: faces: indices must lie in [0, {n}), got [{faces.min()}, {faces.max()}]")
    if weights.ndim != 2 or weights.shape[0] != n:
        raise ValueError(f"write_rigged_glb: weights must be (N={n}, K), got {weights.shape}")
    k = weights.shape[1]
    if centers.shape != (k, 3):
        raise ValueError(f"write_rigged_glb: centers must be (K={k}, 3), got {centers.shape}")
    if transforms.ndim != 3 or transforms.shape[1:] != (k, 7) or transforms.shape[0] < 1:
        raise ValueError(f"write_rigged_glb: transforms must be (T, K={k}, 7) with T >= 1, got {transforms.shape}")
    for name, a in (("v0", v0), ("centers", centers), ("transforms", transforms)):
        if not np.isfinite(a).all():
            raise ValueError(f"write_rigged_glb: {name} (shape {a.shape}) contain NaN or infinite values")
    qn = np.linalg.norm(transforms[..., 3:], axis=-1)
    if (qn < 1e-8).any():
        raise ValueError("write_rigged_glb: transforms hold a zero quaternion (transforms[..., 3:] == 0)")
    if k > 65535:
        raise ValueError(f"write_rigged_glb: {k} parts do not fit UNSIGNED_SHORT joint indices")
    return v0, faces, weights, centers, transforms


def _skinning_error(v0, weights, w4_full, centers, transforms) -> np.ndarray:
    """(T, N) distance between LBS with ``weights`` and with ``w4_full`` (both (N, K)), through fourd.ops.lbs."""
    import torch

    from fourd.ops.lbs import linear_blend_skinning

    args = [torch.as_tensor(a, dtype=torch.float64)[None] for a in (v0, weights, w4_full, centers, transforms)]
    full = linear_blend_skinning(args[0], args[1], args[3], args[4])[0]
    top = linear_blend_skinning(args[0], args[2], args[3], args[4])[0]
    return (full - top).norm(dim=-1).numpy()


def write_rigged_glb(
    path,
    v0,
    faces,
    weights,
    centers,
    transforms,
    *,
    fps: float = 10.0,
    loop: bool = True,
    interpolation: str = "LINEAR",
    normals: bool = True,
    name: str = "rig",
) -> RigReport:
    """Write a rigged, animated ``.glb`` (atomically): a glTF skin with one joint per part (module docstring).

    v0: (N, 3) float rest vertices; faces: (F, 3) int; weights: (N, K) float skinning weights (non-negative);
    centers: (K, 3) float part centres c_k; transforms: (T, K, 7) float ``[t, q]`` per frame and part (q w-first,
    normalised here). Numpy arrays or torch tensors. fps, loop, interpolation (``"LINEAR"`` | ``"STEP"``) as in
    `fourd.io.gltf.write_animated_glb`; normals: write rest vertex normals (skinned by the viewer).
    Returns a `RigReport` with the top-4 truncation error.
    """
    v0, faces, weights, centers, transforms = _check_rig(v0, faces, weights, centers, transforms)
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"write_rigged_glb: fps must be a positive number, got {fps}")
    if interpolation not in ("LINEAR", "STEP"):
        raise ValueError(f"write_rigged_glb: interpolation must be 'LINEAR' or 'STEP', got {interpolation!r}")
    n, k = weights.shape
    num_t = transforms.shape[0]
    joints4, w4, dropped = top_weights(weights)
    w4_full = np.zeros_like(weights)
    np.add.at(w4_full, (np.arange(n)[:, None], joints4), w4)  # zero weights add 0 to joint 0
    err = _skinning_error(v0, weights, w4_full, centers, transforms)  # (T, N)

    gltf = gl.GLTF2(asset=gl.Asset(version="2.0", generator="fourd"))
    blob = _BlobBuilder(gltf)
    idx = blob.add(faces.astype(np.uint32).reshape(-1), accessor_type="SCALAR", component=gl.UNSIGNED_INT,
                   target=ELEMENT_ARRAY_BUFFER, min_max=True)
    attributes = gl.Attributes(
        POSITION=blob.add(v0.astype(np.float32), accessor_type="VEC3", component=gl.FLOAT, target=ARRAY_BUFFER,
                          min_max=True))
    if normals:
        attributes.NORMAL = blob.add(vertex_normals(v0, faces), accessor_type="VEC3", component=gl.FLOAT,
                                     target=ARRAY_BUFFER)
    small = k <= 256
    attributes.JOINTS_0 = blob.add(joints4.astype(np.uint8 if small else np.uint16), accessor_type="VEC4",
                                   component=gl.UNSIGNED_BYTE if small else gl.UNSIGNED_SHORT, target=ARRAY_BUFFER)
    w4_32 = w4.astype(np.float32)
    w4_32[:, 0] += 1.0 - w4_32.sum(axis=1)  # exact float32 row sums (the heaviest weight absorbs the rounding)
    attributes.WEIGHTS_0 = blob.add(w4_32, accessor_type="VEC4", component=gl.FLOAT, target=ARRAY_BUFFER)
    gltf.meshes.append(gl.Mesh(primitives=[gl.Primitive(attributes=attributes, indices=idx, mode=gl.TRIANGLES)],
                               name=name))

    joint_nodes = list(range(2, 2 + k))
    gltf.nodes.append(gl.Node(mesh=0, skin=0, name=name))
    gltf.nodes.append(gl.Node(children=joint_nodes, name=f"{name}_rig"))
    for j in range(k):
        gltf.nodes.append(gl.Node(translation=[float(x) for x in centers[j]], name=f"part_{j:02d}"))
    ibm = np.tile(np.eye(4), (k, 1, 1))  # (K, 4, 4): translation by -c_k
    ibm[:, :3, 3] = -centers
    ibm_acc = blob.add(ibm.transpose(0, 2, 1).reshape(k, 16).astype(np.float32), accessor_type="MAT4",
                       component=gl.FLOAT, target=None)  # glTF matrices are column-major
    report = {"dropped_weight_max": float(dropped.max()), "position_error_max": float(err.max())}
    gltf.skins.append(gl.Skin(joints=joint_nodes, inverseBindMatrices=ibm_acc, skeleton=1, name=f"{name}_skin",
                              extras={"fourd_top4": report}))
    gltf.scenes.append(gl.Scene(nodes=[0, 1], extras=frame_range(num_t, fps)))
    gltf.scene = 0

    keys = np.concatenate([transforms, transforms[:1]]) if (loop and num_t > 1) else transforms  # (keys, K, 7)
    times = (np.arange(len(keys), dtype=np.float64) / float(fps)).astype(np.float32)
    if np.any(np.diff(times) <= 0):
        raise ValueError(f"write_rigged_glb: fps {fps} too high for float32 keyframe times of {len(keys)} keys")
    quat = keys[..., 3:] / np.linalg.norm(keys[..., 3:], axis=-1, keepdims=True)  # (keys, K, 4) w-first
    for i in range(1, len(quat)):  # one hemisphere from keyframe to keyframe
        flip = (quat[i] * quat[i - 1]).sum(-1) < 0
        quat[i, flip] *= -1
    xyzw = quat[..., [1, 2, 3, 0]].astype(np.float32)
    t_acc = blob.add(times, accessor_type="SCALAR", component=gl.FLOAT, target=None, min_max=True)
    samplers: List[gl.AnimationSampler] = []
    channels: List[gl.AnimationChannel] = []
    for j in range(k):
        for path_name, values, width in (("translation", keys[:, j, :3].astype(np.float32), "VEC3"),
                                         ("rotation", xyzw[:, j], "VEC4")):
            out = blob.add(np.ascontiguousarray(values), accessor_type=width, component=gl.FLOAT, target=None)
            samplers.append(gl.AnimationSampler(input=t_acc, output=out, interpolation=interpolation))
            channels.append(gl.AnimationChannel(sampler=len(samplers) - 1, target=gl.AnimationChannelTarget(
                node=joint_nodes[j], path=path_name)))
    anim = gl.Animation(name=f"{name}_motion", samplers=samplers, channels=channels)
    if loop and num_t > 1:
        anim.extras = {_CLOSING_KEY: True}
    gltf.animations.append(anim)

    path = _save_glb(gltf, blob, path, "write_rigged_glb")
    return RigReport(path=path, num_parts=k, num_frames=num_t, dropped_weight_max=float(dropped.max()),
                     dropped_weight_mean=float(dropped.mean()), position_error_max=float(err.max()),
                     position_error_mean=float(err.mean()))


# ------------------------------------------------------------------------------------------------------- reading
def _quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _slerp(a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
    a, b = a / np.linalg.norm(a), b / np.linalg.norm(b)
    d = float(a @ b)
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = a + s * (b - a)
        return q / np.linalg.norm(q)
    theta = np.arccos(min(d, 1.0))
    return (np.sin((1 - s) * theta) * a + np.sin(s * theta) * b) / np.sin(theta)


def _sample(times: np.ndarray, values: np.ndarray, t: float, interpolation: str, rotation: bool) -> np.ndarray:
    """A channel (keys (M,), values (M, C)) at time t: clamped outside, LINEAR (slerp for rotations) or STEP."""
    if t <= times[0]:
        return values[0]
    if t >= times[-1]:
        return values[-1]
    i = int(np.searchsorted(times, t, side="right")) - 1
    if interpolation == "STEP" or times[i] == t:
        return values[i]
    s = (t - times[i]) / (times[i + 1] - times[i])
    return _slerp(values[i], values[i + 1], s) if rotation else values[i] + s * (values[i + 1] - values[i])


def _local_matrix(node: gl.Node, trs: Dict[str, np.ndarray]) -> np.ndarray:
    if node.matrix is not None and not trs:
        return np.asarray(node.matrix, dtype=np.float64).reshape(4, 4).T
    m = np.eye(4)
    t = trs.get("translation", np.asarray(node.translation if node.translation is not None else [0, 0, 0], float))
    r = trs.get("rotation", np.asarray(node.rotation if node.rotation is not None else [0, 0, 0, 1], float))
    s = trs.get("scale", np.asarray(node.scale if node.scale is not None else [1, 1, 1], float))
    m[:3, :3] = _quat_xyzw_to_matrix(np.asarray(r, float)) * np.asarray(s, float)[None]
    m[:3, 3] = t
    return m


def read_skinned_glb(path, *, keep_closing_keyframe: bool = False) -> Tuple[MeshSequence, np.ndarray]:
    """Skinned vertices of the first skinned mesh node of a ``.glb``, at every keyframe of its first animation.

    Vertex ``v`` at time t is ``sum_i WEIGHTS_0[i] * (G_j(t) @ IBM_j) @ v`` for ``j = skin.joints[JOINTS_0[i]]``,
    with ``G_j`` the joint's global matrix through the node hierarchy (the mesh node's own transform is ignored, as
    the specification says). The closing keyframe of ``write_rigged_glb(loop=True)`` is dropped unless
    ``keep_closing_keyframe``. Returns ``(MeshSequence (T, N, 3) float32, times (T,) float32)``;
    raises `FormatError` naming the file for anything it cannot read.
    """
    path = Path(path)
    try:
        gltf = gl.GLTF2.load_binary(str(path))
    except (OSError, ValueError, KeyError, TypeError, UnicodeDecodeError, AttributeError, struct.error) as exc:
        raise FormatError(path, f"not a readable GLB file ({exc})") from exc
    blob = gltf.binary_blob()
    node = next((n for n in gltf.nodes if n.mesh is not None and n.skin is not None), None)
    if node is None:
        raise FormatError(path, "no node with both a mesh and a skin")
    prim = gltf.meshes[node.mesh].primitives[0]
    if prim.attributes.JOINTS_0 is None or prim.attributes.WEIGHTS_0 is None:
        raise FormatError(path, "skinned primitive lacks JOINTS_0 / WEIGHTS_0")
    v = _read_accessor(path, gltf, blob, prim.attributes.POSITION).astype(np.float64)  # (N, 3)
    joints = _read_accessor(path, gltf, blob, prim.attributes.JOINTS_0).astype(np.int64)  # (N, 4)
    weights = _read_accessor(path, gltf, blob, prim.attributes.WEIGHTS_0).astype(np.float64)  # (N, 4)
    faces = _read_accessor(path, gltf, blob, prim.indices).reshape(-1, 3).astype(np.int64)
    skin = gltf.skins[node.skin]
    k = len(skin.joints)
    if joints.max() >= k:
        raise FormatError(path, f"JOINTS_0 index {joints.max()} >= {k} joints of the skin")
    if skin.inverseBindMatrices is None:
        ibm = np.tile(np.eye(4), (k, 1, 1))
    else:
        ibm = _read_accessor(path, gltf, blob, skin.inverseBindMatrices).astype(np.float64).reshape(k, 4, 4)
        ibm = ibm.transpose(0, 2, 1)  # column-major in the file

    parent = {c: i for i, n in enumerate(gltf.nodes) for c in (n.children or [])}
    anim = gltf.animations[0] if gltf.animations else None
    tracks: Dict[int, Dict[str, tuple]] = {}
    all_times = [np.zeros(1, np.float32)]
    for ch in (anim.channels if anim else []):
        if ch.target.path not in ("translation", "rotation", "scale"):
            continue
        sampler = anim.samplers[ch.sampler]
        if sampler.interpolation not in (None, "LINEAR", "STEP"):
            raise FormatError(path, f"interpolation {sampler.interpolation} is not supported")
        times = _read_accessor(path, gltf, blob, sampler.input).reshape(-1)
        values = _read_accessor(path, gltf, blob, sampler.output).astype(np.float64)
        tracks.setdefault(ch.target.node, {})[ch.target.path] = (times, values, sampler.interpolation or "LINEAR")
        all_times.append(times)
    times = np.unique(np.concatenate(all_times)) if tracks else np.zeros(1, np.float32)
    if anim is not None and (anim.extras or {}).get(_CLOSING_KEY) and not keep_closing_keyframe and len(times) > 1:
        times = times[:-1]

    frames = []
    for t in times:
        cache: Dict[int, np.ndarray] = {}

        def world(i: int) -> np.ndarray:
            if i not in cache:
                trs = {p: _sample(tt, vv, float(t), interp, p == "rotation")
                       for p, (tt, vv, interp) in tracks.get(i, {}).items()}
                local = _local_matrix(gltf.nodes[i], trs)
                cache[i] = world(parent[i]) @ local if i in parent else local
            return cache[i]

        mats = np.stack([world(j) @ ibm[m] for m, j in enumerate(skin.joints)])  # (K, 4, 4)
        blended = np.einsum("ni,nirc->nrc", weights, mats[joints])  # (N, 4, 4)
        frames.append(np.einsum("nrc,nc->nr", blended[:, :3, :3], v) + blended[:, :3, 3])
    return MeshSequence(np.stack(frames).astype(np.float32), faces), times.astype(np.float32)
