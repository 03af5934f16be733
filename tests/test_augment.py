"""Mirror / turn augmentation (`fourd.ops.augment`, ``model.augment_mirror`` / ``model.augment_yaw``): the maps are
what they say, the SDF samples stay exact under them, and the stages move each item's inputs by one map, in training
only."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from fourd.nn import DeformationNet
from fourd.nn.shape import SDFNet
from fourd.ops.augment import apply_linear, random_mirror_yaw
from fourd.ops.mesh_sdf import mesh_signed_distance
from fourd.systems.deformation import DeformationModule
from fourd.systems.sdf import SDFModule

SDF_TINY = dict(latent_dim=8, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                encoder_unet=False, ae_channels=[8], decoder_layers=2, decoder_hidden=16)
DEF_TINY = dict(num_parts=4, latent_dim=8, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                encoder_unet=False, classifier_hidden=[16], decoder_layers=2, decoder_hidden=16)


def _naive_map(mirror: bool, theta: float) -> np.ndarray:
    """R_y(theta) @ diag(+-1, 1, 1), written out."""
    rot = np.array([[math.cos(theta), 0, math.sin(theta)], [0, 1, 0], [-math.sin(theta), 0, math.cos(theta)]])
    return rot @ np.diag([-1.0 if mirror else 1.0, 1.0, 1.0])


def test_maps_are_mirrors_and_turns_about_y_in_range():
    g = torch.Generator().manual_seed(0)
    m = random_mirror_yaw(4000, mirror_prob=0.3, yaw_degrees=20.0, generator=g, dtype=torch.float64)
    assert torch.allclose(m @ m.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(4000, 3, 3), atol=1e-12)
    det = torch.linalg.det(m)
    assert torch.allclose(det.abs(), torch.ones_like(det))
    assert abs(float((det < 0).double().mean()) - 0.3) < 0.03  # mirrored share
    assert torch.equal(m[:, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64).expand(4000, 3))  # y stays
    assert torch.equal(m[:, :, 1], torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64).expand(4000, 3))
    theta = torch.atan2(m[:, 0, 2], m[:, 2, 2])  # the turn, read back from the z column
    assert float(theta.abs().max()) <= math.radians(20.0) + 1e-12 and float(theta.abs().max()) > math.radians(19.0)
    for b in range(5):  # each map is the written-out product
        mirrored = bool(det[b] < 0)
        assert np.allclose(m[b].numpy(), _naive_map(mirrored, float(theta[b])), atol=1e-12)
    assert torch.equal(random_mirror_yaw(3), torch.eye(3).expand(3, 3, 3))  # both off: identities
    with pytest.raises(ValueError, match="mirror_prob"):
        random_mirror_yaw(2, mirror_prob=1.5)
    with pytest.raises(ValueError, match="yaw_degrees"):
        random_mirror_yaw(2, yaw_degrees=-1)


def test_apply_linear_matches_a_loop():
    g = torch.Generator().manual_seed(1)
    maps = random_mirror_yaw(3, mirror_prob=0.5, yaw_degrees=90, generator=g)
    pts = torch.randn(3, 2, 5, 3, generator=g)
    ref = torch.stack([torch.stack([torch.stack([maps[b] @ pts[b, t, n] for n in range(5)]) for t in range(2)])
                       for b in range(3)])
    assert torch.allclose(apply_linear(maps, pts), ref, atol=1e-6)
    with pytest.raises(ValueError, match="points"):
        apply_linear(maps, torch.randn(2, 5, 3))


def test_signed_distances_are_unchanged_under_the_maps():
    """A sample (p, d) of a mesh is the sample (M p, d) of the mesh moved by M (a mirror reverses the faces' winding,
    which the moved shape's mesh must undo): what makes the augmentation exact."""
    mesh = trimesh.creation.box(extents=(0.3, 0.2, 0.1))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 1, 0]))
    mesh.apply_translation([0.1, 0.05, -0.02])  # no symmetry left for the check to hide behind
    rng = np.random.default_rng(2)
    pts = np.concatenate([rng.uniform(-0.4, 0.4, (300, 3)), trimesh.sample.sample_surface(mesh, 200, seed=3)[0] + rng.normal(0, 0.02, (200, 3))])
    d = mesh_signed_distance(mesh.vertices, mesh.faces, pts)
    assert (d < 0).sum() > 50  # many points are inside
    for mirrored, theta in ((True, 0.0), (False, 0.7), (True, -0.3)):
        m = _naive_map(mirrored, theta)
        faces = mesh.faces[:, ::-1] if mirrored else mesh.faces
        moved = mesh_signed_distance(mesh.vertices @ m.T, faces, pts @ m.T)
        assert np.allclose(moved, d, atol=1e-5)


class _Recorder(torch.nn.Module):
    """Stands in for a network: records what it is given."""

    def __init__(self, net):
        super().__init__()
        self.net, self.seen = net, []

    def __getattr__(self, name):
        try:
            return super().__getattr__(name)
        except AttributeError:
            return getattr(self.net, name)

    def forward(self, *args, **kwargs):
        self.seen.append([a.detach().clone() for a in args if torch.is_tensor(a)])
        return self.net(*args, **kwargs)


def test_sdf_module_moves_each_item_and_its_samples_by_one_map_in_training_only():
    torch.manual_seed(0)
    rec = _Recorder(SDFNet(**SDF_TINY))
    module = SDFModule(rec, optimizer=torch.optim.Adam, augment_mirror=0.5, augment_yaw=30.0)
    v = torch.rand(6, 1, 20, 3) - 0.5
    q = torch.rand(6, 12, 3) - 0.5
    batch = {"vertices": v, "sdf_points": q, "sdf_values": torch.rand(6, 12) - 0.5}
    module.train().losses(batch)
    v_seen, q_seen = rec.seen[-1]
    dets = []
    for b in range(6):  # one orthogonal map per item, fitted from its vertices, carries its samples too
        sol = torch.linalg.lstsq(v[b, 0].double(), v_seen[b].double()).solution.T  # v_seen = v @ M^T
        assert torch.allclose(sol @ sol.T, torch.eye(3, dtype=torch.float64), atol=1e-5)
        assert torch.allclose(q_seen[b].double(), q[b].double() @ sol.T, atol=1e-5)
        assert torch.allclose(sol[1].float(), torch.tensor([0.0, 1.0, 0.0]), atol=1e-5)
        dets.append(float(torch.linalg.det(sol)))
    assert any(d < 0 for d in dets) and any(d > 0 for d in dets)  # seed 0 draws both kinds in six items
    assert not torch.allclose(v_seen, v[:, 0])
    module.eval().losses(batch)
    assert torch.equal(rec.seen[-1][0], v[:, 0]) and torch.equal(rec.seen[-1][1], q)  # validation sees the data
    off = SDFModule(rec, optimizer=torch.optim.Adam).train()
    off.losses(batch)
    assert torch.equal(rec.seen[-1][0], v[:, 0])
    with pytest.raises(ValueError, match="augment_mirror"):
        SDFModule(rec, optimizer=torch.optim.Adam, augment_mirror=2.0)
    with pytest.raises(ValueError, match="augment_yaw"):
        SDFModule(rec, optimizer=torch.optim.Adam, augment_yaw=200.0)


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
    with pytest.raises(ValueError, match="augment_yaw"):
        DeformationModule(net, optimizer=torch.optim.Adam, augment_yaw=-5.0)


def test_paper_configs_have_no_augmentation(compose):
    for model in ("sdf", "deformation"):
        cfg = compose("train", [f"model={model}"])
        assert (cfg.model.augment_mirror, cfg.model.augment_yaw) == (0.0, 0.0)


def test_quickstart_deformation_mirrors_its_training_sequences(compose):
    import hydra

    cfg = compose("train", ["experiment=quickstart_deformation"])
    module = hydra.utils.instantiate(cfg.model)
    assert (module.augment_mirror, module.augment_yaw) == (0.5, 0.0)
    assert module.net.skinning_temperature == 0.5
