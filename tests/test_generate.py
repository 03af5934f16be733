"""Generation, retargeting and their evaluate.py commands (fourd.pipeline.generate / retarget / commands)."""

from __future__ import annotations

import json
import math
from functools import partial

import numpy as np
import pytest
import torch
import trimesh
from torch import nn

from fourd.data.formats import MeshSequence, read_anime
from fourd.nn.deformation import DeformationNet
from fourd.nn.motion import LearnedMotion
from fourd.nn.shape import SDFNet
from fourd.ops.extract import extract_mesh
from fourd.pipeline.commands import run_command
from fourd.pipeline.generate import generate
from fourd.pipeline.retarget import denormalise, normalise_mesh, retarget
from fourd.stage1 import Stage1
from fourd.systems.deformation import DeformationModule
from fourd.systems.diffusion import LatentDiffusionModule
from fourd.systems.sdf import SDFModule

RES = 20  # marching-cubes samples per axis in these tests


class SphereSDF(nn.Module):
    """A handcrafted stage-1 'SDF net': the exact distance to a sphere whose radius depends on the latent."""

    def __init__(self, latent_dim: int):
        super().__init__()
        self.latent_dim = latent_dim
        self.dummy = nn.Parameter(torch.zeros(1))

    def radius(self, latent):  # (B, D) -> (B,)
        return 0.2 + 0.15 * torch.sigmoid(latent[:, 0])

    def decode_planes(self, latent):
        return {"r": self.radius(latent)}

    def sdf(self, planes, query):  # (B, P, 3) -> (B, P)
        return query.norm(dim=-1) - planes["r"][:, None]

    extract_mesh = SDFNet.extract_mesh  # the real extraction, through decode_planes and sdf above


def tiny_deformation_net(seed: int = 0, init_scale: float = 0.05) -> DeformationNet:
    torch.manual_seed(seed)
    motion = partial(LearnedMotion, latent_dim=8, decoder_layers=3, decoder_hidden=32, init_scale=init_scale)
    return DeformationNet(num_parts=4, plane_channels=8, plane_resolution=8, encoder_hidden=16, encoder_blocks=2,
                          encoder_unet=False, classifier_hidden=[16], motion=motion).eval().requires_grad_(False)


@pytest.fixture(scope="module")
def handcrafted(tiny_checkpoints):
    """The tiny trained prior, decoding through a sphere SDF and a deformation net with visible motion."""
    module = LatentDiffusionModule.load_from_checkpoint(tiny_checkpoints["diffusion"])
    module.stage1 = Stage1(SphereSDF(module.shape_dim), tiny_deformation_net())
    return module


def quaternion_matrix_naive(q):
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def skin_naive(v0, weights, centers, transforms):
    """Eq. 3 with loops: v0 (N, 3), weights (N, K), centers (K, 3), transforms (T, K, 7) -> (T, N, 3)."""
    out = np.zeros((len(transforms), len(v0), 3))
    for t in range(len(transforms)):
        mats = [quaternion_matrix_naive(transforms[t, k, 3:]) for k in range(len(centers))]
        for n in range(len(v0)):
            for k in range(len(centers)):
                out[t, n] += weights[n, k] * (mats[k] @ (v0[n] - centers[k]) + transforms[t, k, :3])
    return out


# ------------------------------------------------------------------------------------------ generation
@pytest.mark.parametrize("num_frames", [5, 23])
def test_generate_any_number_of_frames_one_face_list(handcrafted, num_frames):
    samples = generate(handcrafted, 2, num_frames=num_frames, resolution=RES, seed=1)
    assert len(samples) == 2
    for s in samples:
        assert s.error is None and isinstance(s.sequence, MeshSequence)
        assert s.sequence.vertices.shape[0] == num_frames
        assert s.sequence.faces.ndim == 2 and len(s.sequence.faces) > 0
        n, k = s.weights.shape
        assert n == s.sequence.num_vertices and k == handcrafted.num_parts
        np.testing.assert_allclose(s.weights.sum(1), 1.0, atol=1e-5)
        assert s.latent.shape == (handcrafted.latent_dim,)
        assert s.total_seconds >= s.extract_seconds >= 0
        # frames really move (the handcrafted decoder is far from the identity)
        assert np.abs(s.sequence.vertices[-1] - s.sequence.vertices[0]).max() > 1e-3


def test_generate_matches_extraction_then_naive_skinning(handcrafted):
    T = 4
    (s,) = generate(handcrafted, 1, num_frames=T, resolution=RES, seed=3)
    sdf, dfm = handcrafted.stage1.sdf, handcrafted.stage1.deformation
    shape, motion = handcrafted.split_latent(torch.as_tensor(s.latent)[None])
    r = float(sdf.radius(shape))
    v, f = extract_mesh(lambda p: p.norm(dim=-1) - r, RES)  # the one frame-0 extraction, by hand
    np.testing.assert_array_equal(s.sequence.faces, f)
    v0 = torch.as_tensor(v)[None]
    w = dfm.skinning_weights(v0)[0].numpy().astype(np.float64)
    centers = (w.T @ v) / w.sum(0)[:, None]  # Eq. 2
    transforms = dfm.decode_transforms(motion, torch.linspace(0, 1, T)[None],
                                       centers=torch.as_tensor(centers, dtype=torch.float32)[None])[0].numpy()
    ref = skin_naive(v.astype(np.float64), w, centers, transforms)
    np.testing.assert_allclose(s.sequence.vertices, ref, atol=1e-4)
    assert np.abs(s.sequence.vertices[0] - v).max() < 0.05  # t = 0 is close to the extracted rest mesh


def test_per_frame_mode_gives_the_same_vertices(handcrafted):
    (ours,) = generate(handcrafted, 1, num_frames=6, resolution=RES, seed=2)
    (base,) = generate(handcrafted, 1, num_frames=6, resolution=RES, seed=2, mode="per_frame")
    np.testing.assert_array_equal(ours.sequence.faces, base.sequence.faces)
    np.testing.assert_allclose(ours.sequence.vertices, base.sequence.vertices, atol=1e-5)
    with pytest.raises(ValueError, match="mode"):
        generate(handcrafted, 1, mode="hyper")


def test_same_seed_same_result(handcrafted):
    a = generate(handcrafted, 2, num_frames=3, resolution=RES, seed=7)
    b = generate(handcrafted, 2, num_frames=3, resolution=RES, seed=7)
    c = generate(handcrafted, 2, num_frames=3, resolution=RES, seed=8)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.latent, y.latent)
        np.testing.assert_array_equal(x.sequence.vertices, y.sequence.vertices)
    assert not np.allclose(a[0].latent, c[0].latent)


def test_generate_from_trained_checkpoint_surface_or_clear_error(tiny_checkpoints):
    module = LatentDiffusionModule.load_from_checkpoint(tiny_checkpoints["diffusion"])
    for s in generate(module, 2, num_frames=3, resolution=16):
        assert s.latent.shape == (module.latent_dim,)
        if s.sequence is None:
            assert s.weights is None and "no zero level set" in s.error
        else:
            assert s.error is None and s.sequence.num_frames == 3


def test_conditional_generation_checks_condition(tiny_checkpoints):
    module = LatentDiffusionModule.load_from_checkpoint(tiny_checkpoints["diffusion_conditional"])
    module.stage1 = Stage1(SphereSDF(module.shape_dim), tiny_deformation_net())
    with pytest.raises(ValueError, match="condition_points"):
        generate(module, 2)
    with pytest.raises(ValueError, match="condition_points"):
        generate(module, 2, condition_points=torch.zeros(3, 64, 3))
    pts = torch.rand(2, 64, 3) - 0.5
    samples = generate(module, 2, num_frames=3, resolution=RES, condition_points=pts)
    assert all(s.sequence is not None and s.sequence.num_frames == 3 for s in samples)
    uncond = LatentDiffusionModule.load_from_checkpoint(tiny_checkpoints["diffusion"])
    with pytest.raises(ValueError, match="unconditional"):
        generate(uncond, 2, condition_points=pts)


# ------------------------------------------------------------------------------------------ retargeting
def user_mesh(tmp_path, center=(5.0, -2.0, 3.0), size=7.0, name="user.obj"):
    mesh = trimesh.creation.box(extents=(size, 0.5 * size, 0.3 * size)).subdivide()
    mesh.apply_translation(center)
    path = tmp_path / name
    mesh.export(path)
    return path, np.asarray(mesh.vertices, np.float32), np.asarray(mesh.faces)


def test_normalise_roundtrip():
    v = np.random.default_rng(0).normal(3.0, 5.0, size=(50, 3))
    n, c, s = normalise_mesh(v, box_size=0.9)
    assert np.isclose((n.max(0) - n.min(0)).max(), 0.9, atol=1e-5)
    np.testing.assert_allclose((n.max(0) + n.min(0)) / 2, 0, atol=1e-5)
    np.testing.assert_allclose(denormalise(n, c, s), v, rtol=1e-5, atol=1e-4)


def test_retarget_user_obj_keeps_vertices_faces_and_frame(tmp_path):
    path, v, f = user_mesh(tmp_path)
    net = tiny_deformation_net(init_scale=0.0)  # decoder output 0: identity transforms for any motion latent
    motion = torch.randn(4, 8)
    out = retarget(Stage1(None, net), shape_source=path, motion_source=motion, num_frames=5)
    assert out.vertices.shape == (5, len(v), 3)
    np.testing.assert_array_equal(out.faces, f)
    np.testing.assert_allclose(out.vertices, np.broadcast_to(v, out.vertices.shape), atol=1e-4)
    # a pure translation of 0.1 in the network's cube is 0.1 / scale in the user's coordinates
    net.motion.decoder.out.bias.data[:3] = torch.tensor([0.1, 0.0, 0.0])
    out = retarget(Stage1(None, net), shape_source=path, motion_source=motion, num_frames=3)
    scale = 0.9 / 7.0
    np.testing.assert_allclose(out.vertices - v, np.broadcast_to([0.1 / scale, 0, 0], out.vertices.shape), atol=1e-3)


def test_retarget_one_motion_onto_two_shapes(tmp_path, tiny_checkpoints):
    dfm = Stage1.from_checkpoints(None, tiny_checkpoints["deformation"])
    ring = trimesh.creation.annulus(r_min=0.1, r_max=0.3, height=0.2)
    motion_seq = MeshSequence(np.stack([ring.vertices + [0.05 * t, 0, 0] for t in range(6)]).astype(np.float32),
                              ring.faces)
    path, v, f = user_mesh(tmp_path)
    sphere = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    shape_seq = MeshSequence(np.asarray(sphere.vertices, np.float32)[None], sphere.faces)
    outs = [retarget(dfm, shape_source=src, motion_source=motion_seq, motion_points=64)
            for src in (path, shape_seq)]
    assert len(outs) == 2
    assert outs[0].vertices.shape == (6, len(v), 3) and np.array_equal(outs[0].faces, f)
    assert outs[1].vertices.shape == (6, len(sphere.vertices), 3) and np.array_equal(outs[1].faces, sphere.faces)
    assert all(np.isfinite(o.vertices).all() for o in outs)
    # a motion latent gives the same result as its sequence
    from fourd.pipeline.retarget import encode_sequence_motion

    m = encode_sequence_motion(dfm, motion_seq, motion_points=64)
    again = retarget(dfm, shape_source=shape_seq, motion_source=m, num_frames=6)
    np.testing.assert_allclose(again.vertices, outs[1].vertices, atol=1e-6)


def test_retarget_shape_latent_and_bad_inputs():
    stage1 = Stage1(SphereSDF(16), tiny_deformation_net())
    out = retarget(stage1, shape_source=torch.zeros(16), motion_source=torch.randn(4, 8), num_frames=2,
                   resolution=RES)
    r = 0.2 + 0.15 * 0.5
    assert abs(np.linalg.norm(out.vertices[0], axis=1).mean() - r) < 0.05
    with pytest.raises(ValueError, match="motion_source"):
        retarget(stage1, shape_source=torch.zeros(16), motion_source=torch.randn(3, 8))
    with pytest.raises(ValueError, match="shape_source"):
        retarget(stage1, shape_source=42, motion_source=torch.randn(4, 8))
    with pytest.raises(ValueError, match="shape_source"):
        retarget(stage1, shape_source=torch.zeros(5), motion_source=torch.randn(4, 8))


# ------------------------------------------------------------------------------------------ commands
def _fibonacci(n):
    i = np.arange(n) + 0.5
    phi, theta = np.arccos(1 - 2 * i / n), math.pi * (1 + 5 ** 0.5) * i
    return np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)


@pytest.fixture(scope="module")
def surface_checkpoints(tiny_checkpoints, tmp_path_factory):
    """Checkpoints in the real format and config whose SDF net has handcrafted weights: its decoder computes
    (2 / M) * sum_i |n_i . p| - 0.3 over M directions (a rounded polyhedron, about |p| = 0.3) for any latent, so
    every sample has a surface. The diffusion checkpoints are the trained ones, pointed at this SDF."""
    root = tmp_path_factory.mktemp("surface")
    sdf_module = SDFModule.load_from_checkpoint(tiny_checkpoints["sdf"])
    dec = sdf_module.net.decoder
    hidden = dec.layers[0].out_features
    dirs = torch.as_tensor(_fibonacci(hidden // 2), dtype=torch.float32)
    with torch.no_grad():
        for i, layer in enumerate(dec.layers):
            layer.weight.zero_()
            layer.bias.zero_()
            if i == 0:
                layer.weight[:, :3] = torch.cat([dirs, -dirs])  # relu(+-n . p), features ignored
            else:
                layer.weight[:, :hidden] = torch.eye(hidden) * (math.sqrt(2.0) if i == dec.skip_layer else 1.0)
        dec.out.weight.fill_(2.0 / (hidden // 2))
        dec.out.bias.fill_(-0.3)
    out = {}
    ckpt = torch.load(tiny_checkpoints["sdf"], weights_only=True)
    ckpt["state_dict"] = sdf_module.state_dict()
    out["sdf"] = root / "sdf_surface.ckpt"
    torch.save(ckpt, out["sdf"])
    for key in ("diffusion", "diffusion_conditional"):  # the stage-2 checkpoints embed their stage 1: swap its SDF
        ckpt = torch.load(tiny_checkpoints[key], weights_only=True)
        for name, value in sdf_module.net.state_dict().items():
            ckpt["state_dict"][f"stage1.sdf.{name}"] = value
        out[key] = root / f"{key}.ckpt"
        torch.save(ckpt, out[key])
    return out


def _dataset_overrides(tiny_checkpoints):
    return [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]


SMALL = ["command.resolution=20", "command.preview_frames=3", "command.preview_size=48"]


def test_sample_then_retarget_commands(compose, surface_checkpoints, tiny_checkpoints, tmp_path):
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={surface_checkpoints['diffusion']}",
                               "command.num_samples=2", "command.batch_size=1", "command.num_frames=5"] + SMALL)
    result = run_command(cfg, tmp_path / "sample")
    assert result["num_generated"] == 2 and result["num_failed"] == 0 and not result["conditional"]
    run = tmp_path / "sample"
    for name in ("sample_000", "sample_001"):
        for rel in (f"samples/{name}.glb", f"samples/{name}.npz", f"samples/{name}.anime",
                    f"samples/{name}/frame_0004.obj", f"samples/{name}_latent.npz",
                    f"previews/{name}.png", f"previews/{name}.gif"):
            assert (run / rel).is_file(), rel
        assert read_anime(run / f"samples/{name}.anime").num_frames == 5
    assert (run / "samples.png").is_file()
    assert json.loads((run / "summary.json").read_text())["num_generated"] == 2
    assert len((run / "samples.jsonl").read_text().splitlines()) == 2

    path, v, f = user_mesh(tmp_path)
    cfg = compose("evaluate", ["command=retarget", f"command.deformation={tiny_checkpoints['deformation']}",
                               f"command.sdf={surface_checkpoints['sdf']}", f"command.shape=['{path}',sphere00_move0]",
                               "command.motion=sample:1", f"command.samples_dir={run}", "command.motion_points=64",
                               "command.formats=[glb,npz]"] + SMALL + _dataset_overrides(tiny_checkpoints))
    result = run_command(cfg, tmp_path / "retarget")
    assert [r["name"] for r in result["results"]] == ["user__sample001", "sphere00_move0__sample001"]
    assert result["results"][0]["num_vertices"] == len(v) and result["results"][0]["num_frames"] == 5
    assert all(r["motion_from_latent"] for r in result["results"])
    with np.load(tmp_path / "retarget/retarget/user__sample001.npz") as data:
        np.testing.assert_array_equal(data["faces"], f)
        assert np.abs(data["vertices"][0] - v).max() < 0.5 * 7.0  # still in the user's frame, near the input
    for r in result["results"]:
        assert all(r["files"][k] for k in ("glb", "npz", "png", "gif"))
    assert (tmp_path / "retarget/summary.json").is_file()


def test_conditional_sample_command_test_split(compose, surface_checkpoints, tiny_checkpoints, tmp_path):
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={surface_checkpoints['diffusion_conditional']}",
                               "command.condition=test_split", "command.num_conditions=1", "command.num_samples=1",
                               "command.num_frames=3", "command.formats=[glb]"] + SMALL
                  + _dataset_overrides(tiny_checkpoints))
    result = run_command(cfg, tmp_path)
    assert result["conditional"] and result["num_generated"] == 1
    assert (tmp_path / "samples/sample_000.glb").is_file() and (tmp_path / "previews/sample_000.png").is_file()
    with np.load(tmp_path / "samples/sample_000_latent.npz") as data:
        assert data["condition"].ndim == 2 and data["condition"].shape[1] == 3
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={surface_checkpoints['diffusion_conditional']}"])
    with pytest.raises(ValueError, match="condition"):
        run_command(cfg, tmp_path / "nocond")


def test_condition_from_file_is_normalised(tmp_path):
    from fourd.pipeline.commands.sample import condition_from_file

    pts = np.random.default_rng(0).normal(10.0, 3.0, size=(500, 3))
    np.savetxt(tmp_path / "cloud.xyz", pts)
    c = condition_from_file(tmp_path / "cloud.xyz", num_points=256, box_size=0.9, seed=0)
    assert c.shape == (256, 3) and np.abs(c).max() <= 0.45 + 1e-5
    path, _, _ = user_mesh(tmp_path)
    c = condition_from_file(path, num_points=300, box_size=0.9, seed=0)
    assert c.shape == (300, 3) and np.isclose(c[:, 0].max() - c[:, 0].min(), 0.9, atol=0.02)


def test_missing_checkpoint_is_a_clear_error(compose, tmp_path):
    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={tmp_path / 'nope.ckpt'}"])
    with pytest.raises((FileNotFoundError, ValueError), match="nope.ckpt"):
        run_command(cfg, tmp_path / "run")
    cfg = compose("evaluate", ["command=retarget", f"command.deformation={tmp_path / 'gone'}",
                               "command.shape=x", "command.motion=y"])
    with pytest.raises((FileNotFoundError, ValueError), match="gone"):
        run_command(cfg, tmp_path / "run2")


def test_sample_command_writes_a_rigged_glb_that_skins_like_the_sequence(compose, surface_checkpoints, tmp_path):
    """command=sample's rigged_glb: the glTF skin of each sample (rest mesh, weights, centres, transforms); read back,
    it skins to the exported sequence."""
    from fourd.io.skinned import read_skinned_glb

    cfg = compose("evaluate", ["command=sample", f"command.checkpoint={surface_checkpoints['diffusion']}",
                               "command.num_samples=1", "command.num_frames=4", "command.formats=[rigged_glb,npz]"]
                  + SMALL)
    result = run_command(cfg, tmp_path)
    rec = result["samples"][0]
    assert rec["error"] is None and rec["files"]["rigged_glb"].endswith(".rigged.glb")
    with np.load(rec["files"]["npz"]) as data:
        vertices = data["vertices"]
    back, _ = read_skinned_glb(rec["files"]["rigged_glb"])
    assert back.vertices.shape == vertices.shape  # (T, N, 3)
    np.testing.assert_allclose(back.vertices, vertices, atol=1e-4)  # K = 4 parts: the top 4 drop nothing
