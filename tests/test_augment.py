"""Mirror augmentation (`fourd.ops.augment`, ``model.augment_mirror`` of the deformation stage): the maps are what
they say, a mirrored shape's SDF samples stay exact, and the stage mirrors each sequence by its own draw, in training
only."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import torch
import trimesh

from fourd.nn import DeformationNet, LearnedMotion
from fourd.ops.augment import apply_linear, random_mirror
from fourd.ops.mesh_sdf import mesh_signed_distance
from fourd.systems.deformation import DeformationModule

DEF_TINY = dict(num_parts=4, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                encoder_unet=False, classifier_hidden=[16],
                motion=partial(LearnedMotion, latent_dim=8, decoder_layers=2, decoder_hidden=16))


def test_maps_are_mirrors_of_x_in_the_drawn_share():
    g = torch.Generator().manual_seed(0)
    m = random_mirror(4000, 0.3, generator=g, dtype=torch.float64)
    sign = m[:, 0, 0]
    assert torch.equal(m, torch.diag_embed(torch.stack([sign, torch.ones_like(sign), torch.ones_like(sign)], -1)))
    assert set(sign.tolist()) == {-1.0, 1.0} and abs(float((sign < 0).double().mean()) - 0.3) < 0.03
    # each item's mirror is decided by the first of two uniform numbers it draws
    u = torch.rand(4000, 2, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    assert torch.equal(sign < 0, u[:, 0] < 0.3)
    assert torch.equal(random_mirror(3, 0.0), torch.eye(3).expand(3, 3, 3))  # off: identities
    with pytest.raises(ValueError, match="probability"):
        random_mirror(2, 1.5)


def test_apply_linear_matches_a_loop():
    g = torch.Generator().manual_seed(1)
    maps = torch.randn(3, 3, 3, generator=g)
    pts = torch.randn(3, 2, 5, 3, generator=g)
    ref = torch.stack([torch.stack([torch.stack([maps[b] @ pts[b, t, n] for n in range(5)]) for t in range(2)])
                       for b in range(3)])
    assert torch.allclose(apply_linear(maps, pts), ref, atol=1e-6)
    with pytest.raises(ValueError, match="points"):
        apply_linear(maps, torch.randn(2, 5, 3))


def test_signed_distances_are_unchanged_under_a_mirror():
    """A sample (p, d) of a mesh is the sample (M p, d) of the mirrored mesh (a mirror reverses the faces' winding,
    which the mirrored shape's mesh must undo): a mirrored sequence is another valid shape."""
    mesh = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 1, 0]))
    mesh.apply_translation([0.1, 0.05, -0.02])  # no symmetry left for the check to hide behind
    rng = np.random.default_rng(2)
    pts = np.concatenate([rng.uniform(-0.4, 0.4, (300, 3)),
                          trimesh.sample.sample_surface(mesh, 200, seed=3)[0] + rng.normal(0, 0.02, (200, 3))])
    d = mesh_signed_distance(mesh.vertices, mesh.faces, pts)
    assert (d < 0).sum() > 50  # many points are inside
    m = np.diag([-1.0, 1.0, 1.0])
    moved = mesh_signed_distance(mesh.vertices @ m.T, mesh.faces[:, ::-1], pts @ m.T)
    assert np.allclose(moved, d, atol=1e-5)


def test_deformation_module_mirrors_every_frame_and_scores_against_the_moved_tracks():
    torch.manual_seed(0)
    net = DeformationNet(**DEF_TINY)
    module = DeformationModule(net, optimizer=torch.optim.Adam, augment_mirror=1.0).train()
    v = torch.rand(2, 3, 16, 3) - 0.5
    batch = {"vertices": v, "times": torch.linspace(0, 1, 3).expand(2, 3)}
    parts, out = module.losses(batch)
    flipped = v * torch.tensor([-1.0, 1.0, 1.0])
    plain = DeformationModule(net, optimizer=torch.optim.Adam).train()
    ref, ref_out = plain.losses({**batch, "vertices": flipped})
    assert torch.allclose(out["vertices"], ref_out["vertices"], atol=1e-6)  # the net saw the mirrored sequences
    assert float(parts["correspondence"]) == pytest.approx(float(ref["correspondence"]), rel=1e-6)
    assert torch.equal(batch["vertices"], v)  # the caller's batch is untouched
    _, eval_out = module.eval().losses(batch)
    _, plain_eval = plain.eval().losses(batch)
    assert torch.allclose(eval_out["vertices"], plain_eval["vertices"])
    with pytest.raises(ValueError, match="augment_mirror"):
        DeformationModule(net, optimizer=torch.optim.Adam, augment_mirror=-0.5)


def test_paper_config_has_no_augmentation_and_the_quickstart_mirrors(compose):
    import hydra

    assert compose("train", ["model=deformation"]).model.augment_mirror == 0.0
    module = hydra.utils.instantiate(compose("train", ["experiment=quickstart_deformation"]).model)
    assert module.augment_mirror == 0.5 and module.net.skinning_predictor.temperature == 0.5
