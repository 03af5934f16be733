"""Whether conditional samples follow their condition (fourd.eval.condition, command=sample's condition_fidelity):
the frame-0 Chamfer-L1 against a brute-force reference, the unconditional output drawn at guidance scale 0, and the
figures of a real command=sample run recomputed from its exported files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from fourd.eval.condition import condition_references, summarise, surface_chamfer
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface
from fourd.pipeline.commands import run_command
from fourd.systems.diffusion import LatentDiffusionModule
from test_gallery import SMALL, _compose, _data
from test_generate import surface_checkpoints  # noqa: F401  (a fixture)


def _cube():
    v = np.array([[x, y, z] for x in (-0.3, 0.3) for y in (-0.3, 0.3) for z in (-0.3, 0.3)], np.float64)
    f = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                  [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return v, f


def brute_chamfer(a, b):
    d = np.linalg.norm(a[:, None] - b[None], axis=-1)
    return 0.5 * (d.min(1).mean() + d.min(0).mean())


def test_surface_chamfer_is_the_chamfer_of_the_surface_samples():
    v, f = _cube()
    g = np.random.default_rng(3)
    cond = g.normal(size=(300, 3)) * 0.2
    got = surface_chamfer(v, f, cond, num_points=500, seed=7)
    fi, bary = sample_surface(v, f, 500, np.random.default_rng(7))
    want = brute_chamfer(interpolate_surface(v, f, fi, bary), cond)
    assert got == pytest.approx(want, rel=1e-9)
    # points on the surface itself score near zero, a shifted copy scores the shift
    fi, bary = sample_surface(v, f, 4000, np.random.default_rng(1))
    on = interpolate_surface(v, f, fi, bary)
    near = surface_chamfer(v, f, on, num_points=4000, seed=2)
    assert near < 0.02  # about the samples' spacing, sqrt(area / 4000) = 0.023
    assert surface_chamfer(v, f, on + [0.0, 0.0, 1.0], num_points=4000, seed=2) > 0.4 > 20 * near


def test_summary_means_and_ratios():
    refs = [{"unconditional": 0.4, "reconstruction": 0.02}, {"unconditional": 0.2, "reconstruction": None}]
    out = summarise([0.05, None], refs)
    assert out["conditional"] == pytest.approx(0.05) and out["unconditional"] == pytest.approx(0.3)
    assert out["reconstruction"] == pytest.approx(0.02)
    assert out["counts"] == {"conditional": 1, "unconditional": 2, "reconstruction": 1}
    assert out["conditional_over_reconstruction"] == pytest.approx(2.5)
    assert summarise([None], [])["conditional"] is None


def test_references_draw_the_unconditional_output_at_guidance_zero(surface_checkpoints, monkeypatch):  # noqa: F811
    module = LatentDiffusionModule.load_from_checkpoint(surface_checkpoints["diffusion_conditional"])
    seen = []
    real = module.sample

    def spy(num, **kwargs):
        seen.append(kwargs)
        return real(num, **kwargs)

    monkeypatch.setattr(module, "sample", spy)
    g = np.random.default_rng(0)
    cond = (g.normal(size=(2, 64, 3)) * 0.2).astype(np.float32)
    items = [g.normal(size=(40, 3)).astype(np.float32) * 0.2 for _ in range(2)]
    refs = condition_references(module, cond, seed=5, sampler={"name": "ddim", "steps": 2, "guidance_scale": 3.0},
                                resolution=20, num_points=300, items=items)
    assert len(seen) == 1 and seen[0]["sampler"]["guidance_scale"] == 0.0 and seen[0]["seed"] == 5
    assert seen[0]["sampler"]["steps"] == 2
    # the handcrafted SDF gives one surface for every latent: each figure is that surface's against the condition
    v, f, _ = module.stage1.extract(module.split_latent(torch.zeros(1, module.latent_dim))[0][0], resolution=20)
    for i, row in enumerate(refs):
        want = surface_chamfer(v.numpy(), f, cond[i], num_points=300, seed=5 + i)
        assert row["unconditional"] == pytest.approx(want, rel=1e-6)
        assert row["reconstruction"] == pytest.approx(want, rel=1e-6)
    assert all(r["reconstruction"] is None for r in condition_references(
        module, cond, seed=5, sampler={"steps": 2}, resolution=20, num_points=300))


def test_sample_command_records_each_samples_figure_and_the_references(tiny_checkpoints, surface_checkpoints,
                                                                         tmp_path):  # noqa: F811
    from fourd.data.formats import read_npz_sequence

    run = tmp_path / "conditional"
    out = run_command(_compose(["command=sample", f"command.checkpoint={surface_checkpoints['diffusion_conditional']}",
                                "command.condition=test_split", "command.num_conditions=2", "command.num_samples=1",
                                "command.batch_size=2", "command.num_frames=3", "command.formats=[npz]",
                                "command.condition_metric_points=256", "command.sampler.steps=2"]
                               + SMALL + _data(tiny_checkpoints)), run)
    records = [json.loads(line) for line in (run / "samples.jsonl").read_text().splitlines()]
    latents = [np.load(r["latent_file"]) for r in records]
    for r, z in zip(records, latents):  # each figure, recomputed from the exported sequence and its condition
        seq = read_npz_sequence(r["files"]["npz"])
        want = surface_chamfer(seq.vertices[0], seq.faces, z["condition"], num_points=256, seed=0)
        assert r["condition_chamfer_l1"] == pytest.approx(want, rel=1e-6)
    fid = out["condition_fidelity"]
    assert fid["conditional"] == pytest.approx(np.mean([r["condition_chamfer_l1"] for r in records]))
    assert [p["condition"] for p in fid["per_condition"]] == [r["condition"] for r in records]
    n = len(records)  # the tiny data's test split may hold fewer items than asked for
    assert n >= 1 and fid["counts"] == {"conditional": n, "unconditional": n, "reconstruction": n}
    assert json.loads((run / "summary.json").read_text())["condition_fidelity"]["conditional"] == fid["conditional"]
    # without references only the samples' own figure
    run2 = tmp_path / "plain"
    out2 = run_command(_compose(["command=sample", f"command.checkpoint={surface_checkpoints['diffusion_conditional']}",
                                 "command.condition=test_split", "command.num_conditions=1", "command.num_samples=1",
                                 "command.num_frames=3", "command.formats=[npz]", "command.condition_references=false",
                                 "command.sampler.steps=2"] + SMALL + _data(tiny_checkpoints)), run2)
    assert out2["condition_fidelity"]["unconditional"] is None and "per_condition" not in out2["condition_fidelity"]
