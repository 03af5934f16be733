"""Rigged GLB (glTF skin): read back it skins exactly as fourd.ops.lbs does; the top-4 truncation is reported
honestly; both GLBs (morph-target and rigged) pass the Khronos validator with no error and no warning."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

import gltf_validator
from fourd.data.formats import FormatError, MeshSequence
from fourd.io import RiggedMotion, export_sequence, read_animated_glb, read_skinned_glb, write_animated_glb, write_rigged_glb
from fourd.io.skinned import top_weights
from fourd.ops.lbs import linear_blend_skinning


def _rig(num_t: int, num_k: int, per_vertex: int, seed: int, subdiv: int = 2):
    """A sphere with random rigid part motions and weights with at most ``per_vertex`` non-zero parts per vertex."""
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=subdiv, radius=0.3)
    v0 = np.asarray(mesh.vertices, np.float32)
    w = rng.random((len(v0), num_k)) + 0.05
    smallest = np.argsort(w, axis=1)[:, : num_k - per_vertex]  # (N, K - per_vertex)
    w[np.arange(len(v0))[:, None], smallest] = 0.0
    w /= w.sum(axis=1, keepdims=True)
    centers = rng.uniform(-0.3, 0.3, (num_k, 3))
    q = rng.normal(size=(num_t, num_k, 4))
    t = centers[None] + rng.normal(scale=0.1, size=(num_t, num_k, 3))
    return v0, np.asarray(mesh.faces), w.astype(np.float32), centers.astype(np.float32), \
        np.concatenate([t, q], axis=-1).astype(np.float32)


def _lbs(v0, w, c, tr) -> np.ndarray:
    args = [torch.as_tensor(np.asarray(a), dtype=torch.float64)[None] for a in (v0, w, c, tr)]
    return linear_blend_skinning(*args)[0].numpy()


@pytest.mark.parametrize("num_t,num_k,per_vertex", [(1, 1, 1), (2, 3, 3), (6, 4, 4), (5, 12, 4), (3, 40, 2)])
@pytest.mark.parametrize("loop", [True, False])
def test_rigged_glb_skins_like_project_lbs(tmp_path, num_t, num_k, per_vertex, loop):
    v0, faces, w, c, tr = _rig(num_t, num_k, per_vertex, seed=num_t * 100 + num_k)
    fps = 8.0
    report = write_rigged_glb(tmp_path / "r.glb", v0, faces, w, c, tr, fps=fps, loop=loop)
    seq, times = read_skinned_glb(report.path)
    expected = _lbs(v0, w, c, tr)  # (T, N, 3)
    assert seq.vertices.shape == expected.shape
    assert np.abs(seq.vertices - expected).max() < 1e-4
    np.testing.assert_array_equal(seq.faces, faces)
    np.testing.assert_allclose(times, np.arange(num_t) / fps, atol=1e-7)
    assert report.dropped_weight_max < 1e-6 and report.position_error_max < 1e-5  # <= 4 parts: nothing dropped
    if loop and num_t > 1:  # the closing keyframe returns to frame 0
        kept, kept_times = read_skinned_glb(report.path, keep_closing_keyframe=True)
        assert len(kept_times) == num_t + 1 and np.abs(kept.vertices[-1] - expected[0]).max() < 1e-4

    doc = _json(report.path)
    assert len(doc["skins"][0]["joints"]) == num_k and doc["scenes"][0]["extras"]["frame_end"] == num_t - 1
    joints = doc["skins"][0]["joints"]
    np.testing.assert_allclose([doc["nodes"][j]["translation"] for j in joints], c, atol=1e-7)  # joints at centres
    paths = {(ch["target"]["node"], ch["target"]["path"]) for ch in doc["animations"][0]["channels"]}
    assert paths == {(j, p) for j in joints for p in ("translation", "rotation")}


def test_rigged_glb_reports_top4_residual(tmp_path):
    v0, faces, w, c, tr = _rig(4, 8, 8, seed=3)  # every vertex uses all 8 parts
    report = write_rigged_glb(tmp_path / "r.glb", v0, faces, w, c, tr)
    seq, _ = read_skinned_glb(report.path)
    full = _lbs(v0, w, c, tr)
    err = np.linalg.norm(seq.vertices - full, axis=-1)  # what the file really does vs. the full-K rig
    assert report.position_error_max == pytest.approx(err.max(), abs=1e-4) and report.position_error_max > 1e-3
    assert report.position_error_mean == pytest.approx(err.mean(), abs=1e-4)
    naive = [1 - np.sort(row)[-4:].sum() / row.sum() for row in w.astype(np.float64)]
    assert report.dropped_weight_max == pytest.approx(max(naive), abs=1e-6)
    assert report.dropped_weight_mean == pytest.approx(np.mean(naive), abs=1e-6)
    assert _json(report.path)["skins"][0]["extras"]["fourd_top4"]["position_error_max"] == pytest.approx(
        report.position_error_max)


def test_top_weights_matches_naive_loop():
    rng = np.random.default_rng(5)
    for n, k in [(7, 1), (9, 3), (20, 4), (30, 11)]:
        w = rng.random((n, k)) * (rng.random((n, k)) > 0.3) + np.eye(n, k) * 0.1
        w[:, 0] += 1e-3  # no all-zero rows
        joints, top, dropped = top_weights(w)
        for i in range(n):
            order = sorted(range(k), key=lambda j: -w[i, j])[:4]
            kept = [w[i, j] for j in order]
            np.testing.assert_allclose(top[i, : len(kept)], np.array(kept) / sum(kept))
            assert top[i, len(kept):].sum() == 0 and dropped[i] == pytest.approx(1 - sum(kept) / w[i].sum())
            assert all(joints[i, m] == (order[m] if top[i, m] > 0 else 0) for m in range(len(order)))


def test_rigged_glb_rejects_bad_input(tmp_path):
    v0, faces, w, c, tr = _rig(3, 4, 4, seed=1, subdiv=0)
    bad = {"v0": (v0[:, :2], faces, w, c, tr), "weights": (v0, faces, w[:-1], c, tr), "centers": (v0, faces, w, c[:-1], tr),
           "transforms": (v0, faces, w, c, tr[..., :6]), "faces": (v0, faces + len(v0), w, c, tr)}
    for name, args in bad.items():
        with pytest.raises(ValueError, match=name):
            write_rigged_glb(tmp_path / "x.glb", *args)
    with pytest.raises(ValueError, match="non-negative"):
        write_rigged_glb(tmp_path / "x.glb", v0, faces, -w, c, tr)
    with pytest.raises(ValueError, match="rigged_glb"):
        export_sequence(MeshSequence(_lbs(v0, w, c, tr).astype(np.float32), faces), tmp_path, "s", formats=["rigged_glb"])
    (tmp_path / "plain.glb").write_bytes(b"junk")
    with pytest.raises(FormatError, match="plain.glb"):
        read_skinned_glb(tmp_path / "plain.glb")


def test_export_sequence_writes_both_glbs_of_one_motion(tmp_path):
    v0, faces, w, c, tr = _rig(5, 6, 4, seed=2)
    seq = MeshSequence(_lbs(v0, w, c, tr).astype(np.float32), faces)
    out = export_sequence(seq, tmp_path, "walk", formats=["glb", "rigged_glb"], rig=RiggedMotion(v0, w, c, tr), fps=6)
    morph, _ = read_animated_glb(out["glb"])
    skinned, times = read_skinned_glb(out["rigged_glb"])
    assert out["rigged_glb"].name == "walk.rigged.glb"
    assert np.abs(morph.vertices - skinned.vertices).max() < 1e-4  # the two files play the same motion
    np.testing.assert_allclose(times, np.arange(5) / 6, atol=1e-7)


def _json(path) -> dict:
    data = path.read_bytes()
    n = int.from_bytes(data[12:16], "little")
    return json.loads(data[20 : 20 + n])


def test_both_glbs_pass_the_khronos_validator(tmp_path):
    env, why = gltf_validator.find()
    if env is None:
        pytest.skip(f"Khronos glTF validator unavailable: {why}")
    v0, faces, w, c, tr = _rig(6, 40, 4, seed=7)  # the paper's K = 40 parts
    seq = MeshSequence(_lbs(v0, w, c, tr).astype(np.float32), faces)
    files = {"morph": write_animated_glb(tmp_path / "m.glb", seq),
             "morph_no_loop": write_animated_glb(tmp_path / "m2.glb", seq, loop=False, interpolation="STEP"),
             "rigged": write_rigged_glb(tmp_path / "r.glb", v0, faces, w, c, tr).path,
             "rigged_dense": write_rigged_glb(tmp_path / "r2.glb", *_rig(3, 8, 8, seed=8)).path,
             "rigged_two_parts": write_rigged_glb(tmp_path / "r3.glb", *_rig(2, 2, 2, seed=9)).path}
    for name, path in files.items():
        issues = gltf_validator.validate(path)
        assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, (name, issues["messages"][:5])


_BLENDER_SCRIPT = """
import sys, bpy, numpy as np
np.bool = bool  # Debian's Blender 3.4 glTF importer still uses np.bool, which numpy 1.24 removed
path, out, fps, count = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=path)
sc = bpy.context.scene
mesh = next(o for o in bpy.data.objects if o.type == "MESH")
arm = [o for o in bpy.data.objects if o.type == "ARMATURE"]
frames = []
for k in range(int(count)):
    t = k / float(fps) * sc.render.fps / sc.render.fps_base
    sc.frame_set(int(t), subframe=t - int(t))
    ev = mesh.evaluated_get(bpy.context.evaluated_depsgraph_get())
    frames.append([(ev.matrix_world @ v.co)[:] for v in ev.to_mesh().vertices])
    ev.to_mesh_clear()
np.savez(out, frames=np.array(frames), bones=len(arm[0].data.bones) if arm else 0,
         smooth=all(p.use_smooth for p in mesh.data.polygons))
"""


@pytest.mark.slow
def test_blender_plays_both_glbs(tmp_path):
    import shutil
    import subprocess

    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (apt-get install blender python3-numpy)")
    v0, faces, w, c, tr = _rig(4, 6, 4, seed=11, subdiv=1)
    expected = _lbs(v0, w, c, tr)
    script = tmp_path / "import.py"
    script.write_text(_BLENDER_SCRIPT)
    files = {"rigged": write_rigged_glb(tmp_path / "r.glb", v0, faces, w, c, tr, fps=10).path,
             "morph": write_animated_glb(tmp_path / "m.glb", MeshSequence(expected.astype(np.float32), faces), fps=10)}
    for name, path in files.items():
        out = tmp_path / f"{name}.npz"
        run = subprocess.run(["blender", "-b", "--python-exit-code", "1", "--python", str(script), "--", str(path),
                              str(out), "10", "4"], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stdout[-2000:] + run.stderr[-2000:]
        got = np.load(out)
        frames = got["frames"][..., [0, 2, 1]] * np.array([1, 1, -1])  # Blender's Z-up back to glTF's Y-up
        assert np.abs(frames - expected).max() < 1e-4, name  # Blender's skinning / morphing = fourd's LBS
        assert bool(got["smooth"])  # vertex normals: smooth shading
        assert int(got["bones"]) == (6 if name == "rigged" else 0)  # one bone per part
