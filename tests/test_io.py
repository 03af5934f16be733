"""fourd.io: animated GLB round trip and validity, exports, user mesh / point-cloud loading, previews."""

from __future__ import annotations

import json
import struct

import imageio.v3 as iio
import numpy as np
import pygltflib
import pytest
import trimesh

from fourd.data.formats import FormatError, MeshSequence, read_anime
from fourd.io import (
    Camera,
    color_by_part,
    export_sequence,
    load_mesh,
    load_point_cloud,
    part_palette,
    read_animated_glb,
    render_frames,
    render_points,
    save_comparison,
    save_gif,
    save_point_strip,
    save_strip,
    vertex_normals,
    write_animated_glb,
)


def _random_sequence(num_t: int, subdiv: int, seed: int) -> MeshSequence:
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=subdiv, radius=0.3)
    v0 = np.asarray(mesh.vertices)
    drift = np.cumsum(rng.normal(scale=0.05, size=(num_t, 1, 3)), axis=0)
    jitter = rng.normal(scale=0.02, size=(num_t, len(v0), 3))
    return MeshSequence((v0[None] + drift + jitter).astype(np.float32), mesh.faces)


# --------------------------------------------------------------------------------------- GLB, naive reference
def _parse_glb(path):
    """Split a GLB by hand (independent of pygltflib): (json dict, bin bytes, raw file bytes)."""
    data = path.read_bytes()
    magic, version, length = struct.unpack("<4sII", data[:12])
    assert magic == b"glTF" and version == 2 and length == len(data)
    json_len, json_type = struct.unpack("<I4s", data[12:20])
    assert json_type == b"JSON" and json_len % 4 == 0
    doc = json.loads(data[20 : 20 + json_len])
    off = 20 + json_len
    bin_len, bin_type = struct.unpack("<I4s", data[off : off + 8])
    assert bin_type == b"BIN\0" and bin_len % 4 == 0 and off + 8 + bin_len == len(data)
    assert (off + 8) % 4 == 0
    return doc, data[off + 8 : off + 8 + bin_len]


def _naive_accessor(doc, blob, index):
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = {5126: "<f4", 5125: "<u4"}[acc["componentType"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    arr = np.frombuffer(blob[start : start + acc["count"] * width * 4], dtype=dtype)
    return arr.reshape(acc["count"], width)


def _naive_frames(doc, blob):
    """Frame at every keyframe by explicit loops: base + sum_j w[k, j] * target_j."""
    prim = doc["meshes"][0]["primitives"][0]
    base = _naive_accessor(doc, blob, prim["attributes"]["POSITION"]).astype(np.float64)
    targets = [_naive_accessor(doc, blob, t["POSITION"]).astype(np.float64) for t in prim.get("targets", [])]
    sampler = doc["animations"][0]["samplers"][0]
    times = _naive_accessor(doc, blob, sampler["input"])[:, 0]
    weights = _naive_accessor(doc, blob, sampler["output"])[:, 0].reshape(len(times), len(targets))
    frames = []
    for k in range(len(times)):
        frame = base.copy()
        for j in range(len(targets)):
            frame = frame + weights[k, j] * targets[j]
        frames.append(frame)
    return np.stack(frames), times, weights


@pytest.mark.parametrize("num_t,subdiv,seed", [(2, 0, 0), (5, 1, 1), (9, 2, 2)])
@pytest.mark.parametrize("interpolation", ["LINEAR", "STEP"])
def test_glb_round_trip_and_validity(tmp_path, num_t, subdiv, seed, interpolation):
    seq = _random_sequence(num_t, subdiv, seed)
    fps = 12.0
    path = write_animated_glb(tmp_path / "a.glb", seq, fps=fps, loop=False, interpolation=interpolation)
    doc, blob = _parse_glb(path)

    # structure: one buffer of the right length, 4-aligned views, targets on mesh views only
    assert doc["asset"]["version"] == "2.0"
    assert len(doc["buffers"]) == 1 and doc["buffers"][0]["byteLength"] <= len(blob) < doc["buffers"][0][
        "byteLength"
    ] + 4
    for view in doc["bufferViews"]:
        assert view.get("byteOffset", 0) % 4 == 0
        assert view.get("byteOffset", 0) + view["byteLength"] <= doc["buffers"][0]["byteLength"]
    prim = doc["meshes"][0]["primitives"][0]
    mesh_accessors = {prim["attributes"]["POSITION"], prim["indices"]} | {t["POSITION"] for t in prim["targets"]}
    # vertex normals by default (smooth shading), base and per target
    assert "NORMAL" in prim["attributes"] and all("NORMAL" in t for t in prim["targets"])
    mesh_accessors |= {prim["attributes"]["NORMAL"]} | {t["NORMAL"] for t in prim["targets"]}
    # the scene records the sequence's frame range
    assert doc["scenes"][0]["extras"] == {"frame_start": 0, "frame_end": num_t - 1, "fps": fps}
    sampler = doc["animations"][0]["samplers"][0]
    for i, acc in enumerate(doc["accessors"]):
        view = doc["bufferViews"][acc["bufferView"]]
        assert acc["count"] * {"SCALAR": 1, "VEC3": 3}[acc["type"]] * 4 == view["byteLength"]
        if i == prim["indices"]:
            assert acc["componentType"] == 5125 and view["target"] == 34963
        elif i in mesh_accessors:
            assert view["target"] == 34962
        else:
            assert "target" not in view
    # POSITION min / max (base and every target) and sampler input min / max match the data exactly
    for i in [prim["attributes"]["POSITION"], sampler["input"]] + [t["POSITION"] for t in prim["targets"]]:
        data = _naive_accessor(doc, blob, i)
        assert doc["accessors"][i]["min"] == [float(x) for x in data.min(axis=0)]
        assert doc["accessors"][i]["max"] == [float(x) for x in data.max(axis=0)]

    # T - 1 morph targets, default weights zero, T keyframes at k / fps, one-hot weights
    assert len(prim["targets"]) == num_t - 1
    assert doc["meshes"][0]["weights"] == [0.0] * (num_t - 1)
    assert sampler["interpolation"] == interpolation
    channel = doc["animations"][0]["channels"][0]
    assert channel["target"] == {"node": 0, "path": "weights"} and doc["nodes"][0]["mesh"] == 0
    frames, times, weights = _naive_frames(doc, blob)
    assert len(times) == num_t
    np.testing.assert_allclose(times, np.arange(num_t) / fps, rtol=0, atol=1e-7)
    expected_w = np.zeros((num_t, num_t - 1))
    for k in range(1, num_t):
        expected_w[k, k - 1] = 1.0
    np.testing.assert_array_equal(weights, expected_w)
    faces = _naive_accessor(doc, blob, prim["indices"]).reshape(-1, 3)
    np.testing.assert_array_equal(faces, seq.faces)
    for k in range(num_t):
        assert np.abs(frames[k] - seq.vertices[k]).max() <= 1e-6

    # the library reader agrees, and pygltflib loads the same counts
    back, t_back = read_animated_glb(path)
    assert back.vertices.shape == seq.vertices.shape
    assert np.abs(back.vertices - seq.vertices).max() <= 1e-6
    np.testing.assert_array_equal(back.faces, seq.faces)
    np.testing.assert_allclose(t_back, times)
    g = pygltflib.GLTF2.load(str(path))
    assert len(g.meshes[0].primitives[0].targets) == num_t - 1
    assert g.accessors[g.animations[0].samplers[0].input].count == num_t
    # an independent reader (trimesh) sees the base mesh = frame 0
    scene = trimesh.load(str(path), process=False)
    base = scene.dump()[0] if isinstance(scene, trimesh.Scene) else scene
    np.testing.assert_allclose(np.asarray(base.vertices), seq.vertices[0], atol=1e-6)


def test_glb_loop_closing_keyframe_and_normals(tmp_path):
    seq = _random_sequence(4, 1, 3)
    path = write_animated_glb(tmp_path / "loop.glb", seq, fps=5.0, loop=True, normals=True)
    doc, blob = _parse_glb(path)
    sampler = doc["animations"][0]["samplers"][0]
    frames, times, weights = _naive_frames(doc, blob)
    assert len(times) == 5 and times[-1] == np.float32(4 / 5.0)
    np.testing.assert_array_equal(weights[-1], 0.0)  # back to frame 0
    assert np.abs(frames[-1] - seq.vertices[0]).max() <= 1e-6
    assert sampler["input"] is not None
    back, t_back = read_animated_glb(path)
    assert back.num_frames == 4 and len(t_back) == 4
    assert np.abs(back.vertices - seq.vertices).max() <= 1e-6
    kept, t_kept = read_animated_glb(path, keep_closing_keyframe=True)
    assert kept.num_frames == 5 and np.abs(kept.vertices[-1] - seq.vertices[0]).max() <= 1e-6
    # normals: base NORMAL unit length, targets carry NORMAL displacements to each frame's normals
    prim = doc["meshes"][0]["primitives"][0]
    n0 = _naive_accessor(doc, blob, prim["attributes"]["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(n0, axis=1), 1.0, atol=1e-5)
    n2 = n0 + _naive_accessor(doc, blob, prim["targets"][1]["NORMAL"])
    np.testing.assert_allclose(n2, vertex_normals(seq.vertices[2], seq.faces), atol=1e-6)


def test_glb_single_frame_is_static(tmp_path):
    seq = _random_sequence(1, 1, 4)
    path = write_animated_glb(tmp_path / "one.glb", seq)
    doc, _ = _parse_glb(path)
    assert "animations" not in doc and "targets" not in doc["meshes"][0]["primitives"][0]
    back, times = read_animated_glb(path)
    assert back.num_frames == 1 and np.abs(back.vertices - seq.vertices).max() <= 1e-6
    np.testing.assert_array_equal(times, [0.0])


def test_glb_errors(tmp_path):
    seq = _random_sequence(3, 0, 5)
    with pytest.raises(ValueError, match="interpolation"):
        write_animated_glb(tmp_path / "x.glb", seq, interpolation="CUBIC")
    with pytest.raises(ValueError, match="fps"):
        write_animated_glb(tmp_path / "x.glb", seq, fps=0)
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"this is not a glb file at all")
    with pytest.raises(FormatError, match="bad.glb"):
        read_animated_glb(bad)


def test_vertex_normals_match_naive_loop():
    rng = np.random.default_rng(6)
    for subdiv in (0, 1):
        mesh = trimesh.creation.icosphere(subdivisions=subdiv)
        v = np.asarray(mesh.vertices) + rng.normal(scale=0.05, size=(3, len(mesh.vertices), 3))  # (T, N, 3)
        got = vertex_normals(v, mesh.faces)
        for t in range(3):
            acc = np.zeros((len(mesh.vertices), 3))
            for a, b, c in mesh.faces:
                n = np.cross(v[t, b] - v[t, a], v[t, c] - v[t, a])
                acc[a] += n
                acc[b] += n
                acc[c] += n
            np.testing.assert_allclose(got[t], acc / np.linalg.norm(acc, axis=1, keepdims=True), atol=1e-6)


# ------------------------------------------------------------------------------------------------- exports
def test_export_sequence_all_formats_readable(tmp_path):
    seq = _random_sequence(3, 1, 7)
    out = export_sequence(seq, tmp_path / "out", "walk", formats=("glb", "obj", "ply", "anime", "npz"), fps=8)
    assert set(out) == {"glb", "obj", "ply", "anime", "npz"}
    for fmt in ("obj", "ply"):
        assert [p.name for p in out[fmt]] == [f"frame_{t:04d}.{fmt}" for t in range(3)]
        assert all(p.parent == tmp_path / "out" / "walk" for p in out[fmt])
        for t, p in enumerate(out[fmt]):
            mesh = trimesh.load(str(p), process=False)
            np.testing.assert_allclose(np.asarray(mesh.vertices), seq.vertices[t], atol=1e-6)
            np.testing.assert_array_equal(np.asarray(mesh.faces), seq.faces)
    anime = read_anime(out["anime"])
    np.testing.assert_allclose(anime.vertices, seq.vertices, atol=1e-6)
    np.testing.assert_array_equal(anime.faces, seq.faces)
    with np.load(out["npz"]) as data:
        np.testing.assert_array_equal(data["vertices"], seq.vertices)
        np.testing.assert_array_equal(data["faces"], seq.faces)
        assert data["vertices"].dtype == np.float32 and data["faces"].dtype == np.int64
    glb, _ = read_animated_glb(out["glb"])
    assert np.abs(glb.vertices - seq.vertices).max() <= 1e-6
    leftovers = [p.name for p in (tmp_path / "out").rglob("*") if p.name.endswith(".tmp")]
    assert leftovers == []
    # default formats: no per-frame PLY
    out2 = export_sequence(seq, tmp_path / "out2", "s")
    assert set(out2) == {"glb", "obj", "anime", "npz"}


def test_export_sequence_rejects_bad_arguments(tmp_path):
    seq = _random_sequence(2, 0, 8)
    with pytest.raises(ValueError, match="unknown formats"):
        export_sequence(seq, tmp_path, "s", formats=("fbx",))
    with pytest.raises(ValueError, match="name"):
        export_sequence(seq, tmp_path, "a/b")
    with pytest.raises(ValueError, match="MeshSequence"):
        export_sequence(seq.vertices, tmp_path, "s")


# ---------------------------------------------------------------------------------------------- loading
@pytest.mark.parametrize("ext", ["obj", "ply", "off", "stl", "glb"])
def test_load_mesh_formats(tmp_path, ext):
    mesh = trimesh.creation.icosphere(subdivisions=1)
    mesh.vertices = mesh.vertices + np.array([0.1, -0.2, 0.3])
    path = tmp_path / f"m.{ext}"
    mesh.export(str(path))
    v, f = load_mesh(path)
    assert v.dtype == np.float32 and f.dtype == np.int64 and v.ndim == 2 and f.shape[1] == 3
    if ext in ("stl", "glb"):  # STL stores triangle soups, glTF may reorder; compare geometry, not indices
        np.testing.assert_allclose(v[f], mesh.vertices[mesh.faces], atol=1e-6)
    else:
        np.testing.assert_allclose(v, mesh.vertices, atol=1e-6)
        np.testing.assert_array_equal(f, mesh.faces)


def test_load_mesh_errors_name_the_file(tmp_path):
    garbage = tmp_path / "garbage_mesh.ply"
    garbage.write_bytes(b"\x00\x01 not a ply \xff" * 20)
    empty = tmp_path / "empty_mesh.obj"
    empty.write_text("")
    cloud = tmp_path / "only_points.ply"
    trimesh.PointCloud(np.random.default_rng(0).random((20, 3))).export(str(cloud))
    noface = tmp_path / "no_faces.obj"
    noface.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n")
    for path in (garbage, empty, cloud, noface, tmp_path / "missing_mesh.obj", tmp_path / "mesh.fbx"):
        with pytest.raises(ValueError) as info:
            load_mesh(path)
        assert path.name in str(info.value)


def test_load_point_cloud_formats(tmp_path):
    rng = np.random.default_rng(9)
    pts = rng.normal(size=(50, 3)).astype(np.float32)
    np.save(tmp_path / "p.npy", pts)
    np.savez(tmp_path / "p.npz", points=pts, other=np.zeros(3))
    np.savetxt(tmp_path / "p.xyz", np.concatenate([pts, rng.random((50, 3))], axis=1))  # extra columns ignored
    trimesh.PointCloud(pts).export(str(tmp_path / "p.ply"))
    (tmp_path / "p.obj").write_text("".join(f"v {x:.9g} {y:.9g} {z:.9g}\n" for x, y, z in pts) + "f 1 2 3\n")
    for name in ("p.npy", "p.npz", "p.xyz", "p.ply", "p.obj"):
        got = load_point_cloud(tmp_path / name)
        assert got.dtype == np.float32 and got.shape == (50, 3)
        np.testing.assert_allclose(got, pts, atol=1e-6, err_msg=name)
    np.save(tmp_path / "bad_shape.npy", np.zeros((5, 2)))
    np.savez(tmp_path / "ambiguous.npz", a=pts, b=pts)
    for name in ("bad_shape.npy", "ambiguous.npz", "absent.xyz"):
        with pytest.raises(ValueError, match=name):
            load_point_cloud(tmp_path / name)


# ---------------------------------------------------------------------------------------------- previews
def _silhouette(img, background=(255, 255, 255)):
    return np.any(img != np.asarray(background, dtype=np.uint8), axis=-1)


def test_render_frames_fixed_camera_shows_global_motion_and_y_up():
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.15)
    shift = np.linspace(0.0, 0.6, 4)
    seq = MeshSequence(np.asarray(mesh.vertices)[None] + shift[:, None, None] * np.array([0.0, 1.0, 0.0]),
                       mesh.faces)
    imgs = render_frames(seq, size=(80, 64), elev=10, azim=30)
    assert len(imgs) == 4
    rows = []
    for img in imgs:
        assert img.shape == (64, 80, 3) and img.dtype == np.uint8
        mask = _silhouette(img)
        assert mask.sum() > 50
        rows.append(np.nonzero(mask)[0].mean())
        assert mask.sum() == pytest.approx(_silhouette(imgs[0]).sum(), rel=0.1)  # same scale every frame
    assert all(b < a - 3 for a, b in zip(rows, rows[1:]))  # moving up in y = moving up the image
    sub = render_frames(seq, [3, 0], size=(80, 64), elev=10, azim=30)  # limits cover the whole sequence
    np.testing.assert_array_equal(sub[0], imgs[3])
    np.testing.assert_array_equal(sub[1], imgs[0])


def test_render_frames_depth_order_and_colors():
    # a near red square in front of a far blue one (camera on +z for azim=0, elev=0)
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    near, far = quad * 0.5 + [0, 0, 0.5], quad
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    # the near square's faces come first, so only depth sorting can draw it on top
    seq = MeshSequence(np.concatenate([far, near])[None], np.concatenate([faces[:2] + 4, faces[2:] - 4]))
    colors = np.array([[0, 0, 1]] * 4 + [[1, 0, 0]] * 4, dtype=np.float64)
    img = render_frames(seq, colors=colors, elev=0, azim=0, size=64, ambient=1.0)[0].astype(int)
    centre, corner = img[32, 32], img[4, 4]
    assert centre[0] > 200 and centre[2] < 50  # red in front
    assert corner[2] > 200 and corner[0] < 50  # blue only behind
    with pytest.raises(ValueError, match="colors"):
        render_frames(seq, colors=np.zeros((3, 3)))


def test_render_points_and_camera_validation():
    pts = np.random.default_rng(1).normal(size=(3, 40, 3))
    imgs = render_points(pts, size=48)
    assert len(imgs) == 3 and all(i.shape == (48, 48, 3) and _silhouette(i).sum() > 20 for i in imgs)
    with pytest.raises(ValueError, match="points"):
        render_points(np.zeros((2, 5, 2)))
    cam = Camera.fit(pts, elev=90, azim=0)  # straight down still gives an orthonormal frame
    np.testing.assert_allclose([cam.right @ cam.up, cam.right @ cam.toward], 0, atol=1e-9)


def test_save_strip_comparison_and_gif(tmp_path):
    seq_a = _random_sequence(5, 1, 10)
    seq_b = _random_sequence(3, 1, 11)  # fewer frames than columns: padded with background
    size, label = 40, 18
    strip = save_strip(tmp_path / "strip.png", [seq_a, seq_b], num_frames=4, titles=["a", "b"], size=size,
                       points=[seq_a.vertices[:, ::3]], point_titles=["pts"])
    img = iio.imread(strip)
    assert img.shape[:2] == (3 * (size + label), 4 * size)
    assert _silhouette(img[..., :3]).mean() > 0.05
    row_b = img[2 * label + size : 2 * (label + size), :, :3]
    assert _silhouette(row_b[:, :3 * size]).any() and not _silhouette(row_b[:, 3 * size :]).any()

    single = iio.imread(save_strip(tmp_path / "one.png", seq_a, num_frames=2, size=size))
    assert single.shape[:2] == (size, 2 * size)
    cmp_img = iio.imread(save_comparison(tmp_path / "cmp.png", [("gen", seq_a), (None, seq_a.vertices)],
                                         num_frames=3, size=size, share_camera=True))
    assert cmp_img.shape[:2] == (label + 2 * size, 3 * size)
    pimg = iio.imread(save_point_strip(tmp_path / "pts.png", seq_a.vertices, num_frames=5, size=size))
    assert pimg.shape[:2] == (size, 5 * size) and _silhouette(pimg[..., :3]).any()

    gif = save_gif(tmp_path / "a.gif", seq_a, fps=5, size=32)
    frames = iio.imread(gif, index=None)
    assert frames.shape[:3] == (5, 32, 32)
    assert all(_silhouette(f[..., :3]).any() for f in frames)
    assert not np.array_equal(frames[0], frames[-1])
    with pytest.raises(ValueError, match="titles"):
        save_strip(tmp_path / "x.png", [seq_a], titles=["a", "b"])


def test_color_by_part_matches_argmax():
    rng = np.random.default_rng(12)
    for n, k in [(30, 1), (50, 4), (200, 13), (300, 37)]:
        w = rng.random((n, k))
        cols = color_by_part(w)
        assert cols.shape == (n, 3) and cols.dtype == np.float32
        assert cols.min() >= 0 and cols.max() <= 1
        arg = w.argmax(axis=1)
        for i in range(n):
            for j in range(i + 1, min(n, i + 20)):
                assert np.array_equal(cols[i], cols[j]) == (arg[i] == arg[j])
    palette = part_palette(40)
    dists = np.linalg.norm(palette[:, None] - palette[None], axis=-1) + np.eye(40)
    assert dists.min() > 0.02  # distinct colours
    blended = color_by_part(np.array([[1.0, 0.0], [0.5, 0.5]]), blend=True)
    np.testing.assert_allclose(blended[1], part_palette(2).mean(axis=0), atol=1e-6)
    torch = pytest.importorskip("torch")
    np.testing.assert_array_equal(color_by_part(torch.tensor(w)), color_by_part(w))
    with pytest.raises(ValueError, match="weights"):
        color_by_part(np.zeros(5))
