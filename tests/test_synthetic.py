"""Synthetic 4D dataset generator: determinism, watertight fixed-topology meshes, real file formats, rigs."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

from fourd.data import synthetic as syn
from fourd.data.formats import list_dfaust, read_anime, read_dfaust


@pytest.fixture(scope="module")
def tiny_cfg():
    return syn.SyntheticConfig.preset("tiny")


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory, tiny_cfg):
    root = tmp_path_factory.mktemp("syn_a")
    summary = syn.generate_dataset(root, tiny_cfg)
    return root, summary


def _animes(root: Path):
    return sorted((root / "animals").glob("*/*.anime"))


def test_layout_and_summary(tiny_root, tiny_cfg):
    root, summary = tiny_root
    files = _animes(root)
    assert len(files) == tiny_cfg.num_identities * tiny_cfg.motions_per_identity == summary["animal_sequences"]
    for f in files:
        assert f.parent.name == f.stem  # animals/<id>_<motion>/<id>_<motion>.anime
        ident, motion = f.stem.split("_", 1)
        assert ident[:-3] in syn.BODY_PLANS and ident[-3:].isdigit()
        assert motion.rstrip("0123456789") in syn.PLAN_MOTIONS[ident[:-3]]
        assert (f.parent / f"{f.stem}.rig.npz").exists()
    # every body plan is produced
    assert {f.stem.split("_")[0][:-3] for f in files} == set(syn.BODY_PLANS)
    assert set(summary["body_plans"]) == set(syn.BODY_PLANS)
    assert (root / "humans" / "registrations.hdf5").exists()
    assert (root / "synthetic.json").exists()


def test_animals_watertight_sizes_and_motion(tiny_root, tiny_cfg):
    root, _ = tiny_root
    for f in _animes(root):
        seq = read_anime(f)
        assert tiny_cfg.min_frames <= seq.num_frames <= tiny_cfg.max_frames
        assert tiny_cfg.min_vertices <= seq.num_vertices <= tiny_cfg.max_vertices, (f.name, seq.num_vertices)
        for t in (0, seq.num_frames - 1):
            mesh = seq.frame(t)
            assert mesh.is_watertight, (f.name, t)
            assert mesh.is_winding_consistent
        assert seq.frame(0).volume > 0  # outward normals
        v = seq.vertices
        # rest frame stands on the ground, roughly: lowest vertex at y ~ 0 (fish/birds fly above it)
        assert np.isfinite(v).all()
        size = np.ptp(v[0], axis=0).max()
        disp = np.linalg.norm(v - v[:1], axis=-1).max()
        assert disp > 0.02 * size, f"{f.name} does not move"
        # not exploding: the shape's own extent (path removed) stays comparable to the rest extent
        centred = v - v.mean(axis=1, keepdims=True)
        ext = np.ptp(centred, axis=1).max(axis=-1)
        assert ext.max() < 2.5 * size and ext.min() > 0.3 * size, (f.name, ext.min(), ext.max(), size)
        # a global path that stays within a few body sizes over the clip
        assert np.abs(v.mean(axis=1) - v[0].mean(axis=0)).max() < 10 * size


def test_rig_sidecar_reproduces_vertices(tiny_root):
    root, _ = tiny_root
    for f in _animes(root):
        seq = read_anime(f)
        rig = np.load(f.parent / f"{f.stem}.rig.npz")
        assert all(rig[k].dtype != object for k in rig.files)
        J = len(rig["joints"])
        w = rig["weights"]
        assert rig["joints"].shape == (J, 3) and rig["parents"].shape == (J,)
        assert w.shape == (seq.num_vertices, J) and w.dtype == np.float32
        np.testing.assert_allclose(w.sum(axis=1), 1.0, atol=1e-5)
        assert (w >= 0).all()
        assert rig["parents"][0] == -1 and all(rig["parents"][j] < j for j in range(1, J))
        q = rig["joint_rotations"]
        assert q.shape == (seq.num_frames, J, 4)
        np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-5)
        assert rig["root_translation"].shape == (seq.num_frames, 3)
        # FK from the stored local rotations + root translation, then LBS, gives the stored frames
        R, p = syn.forward_kinematics(rig["joints"], rig["parents"], q, rig["root_translation"])
        assert rig["rest_vertices"].shape == (seq.num_vertices, 3)
        posed = syn.skin_vertices(rig["rest_vertices"], w, rig["joints"], R, p)
        np.testing.assert_allclose(posed, seq.vertices, atol=2e-4)
        # the global part transforms [t, q] (paper Eq. 3 with c_j = joints_j) give the same frames
        pt = rig["part_transforms"]
        Rq = syn._quat_to_matrix(pt[..., 3:].astype(np.float64))
        np.testing.assert_allclose(Rq, R, atol=1e-4)
        np.testing.assert_allclose(pt[..., :3], p, atol=1e-4)


def test_humans_share_topology(tiny_root, tiny_cfg):
    root, summary = tiny_root
    path = root / "humans" / "registrations.hdf5"
    keys = list_dfaust(path)
    assert len(keys) == tiny_cfg.num_subjects * len(tiny_cfg.human_motions) == summary["human_sequences"]
    for k in keys:
        subject, motion = k.split("_", 1)
        assert subject in syn.HUMAN_SUBJECTS and motion in tiny_cfg.human_motions
    seqs = [read_dfaust(path, k) for k in keys]
    n = seqs[0].num_vertices
    tol = tiny_cfg.human_vertex_tolerance
    assert (1 - tol) * tiny_cfg.human_vertices <= n <= (1 + tol) * tiny_cfg.human_vertices
    for s in seqs:
        assert s.num_vertices == n
        np.testing.assert_array_equal(s.faces, seqs[0].faces)
        assert tiny_cfg.human_min_frames <= s.num_frames <= tiny_cfg.human_max_frames
        assert s.frame(0).is_watertight
        assert np.linalg.norm(s.vertices - s.vertices[:1], axis=-1).max() > 0.02
        height = np.ptp(s.vertices[0, :, 1])
        assert 1.3 < height < 2.2  # metres
    # subjects differ in shape (same motion, different bodies)
    by_motion = {}
    for k, s in zip(keys, seqs):
        by_motion.setdefault(k.split("_", 1)[1], []).append(s.vertices[0])
    for frames in by_motion.values():
        assert np.abs(frames[0] - frames[1]).max() > 0.01


def test_deterministic_and_seed_dependent(tmp_path, tiny_root):
    root_a, _ = tiny_root
    small = syn.SyntheticConfig.preset("tiny", num_identities=2, motions_per_identity=1, num_subjects=1,
                                       human_motions=["jumping_jacks"])
    root_b = tmp_path / "b"
    syn.generate_dataset(root_b, small)
    # a subset of the tiny dataset (fewer identities, motions, subjects) is byte-identical to it
    names_b = [f.relative_to(root_b) for f in _animes(root_b)]
    assert len(names_b) == 2
    for rel in names_b:
        assert (root_a / rel).read_bytes() == (root_b / rel).read_bytes()
        npz = rel.with_name(rel.name.replace(".anime", ".rig.npz"))
        assert (root_a / npz).read_bytes() == (root_b / npz).read_bytes()
    ha = read_dfaust(root_a / "humans" / "registrations.hdf5", "50002_jumping_jacks")
    hb = read_dfaust(root_b / "humans" / "registrations.hdf5", "50002_jumping_jacks")
    np.testing.assert_array_equal(ha.vertices, hb.vertices)
    # another seed changes the data
    root_c = tmp_path / "c"
    syn.generate_dataset(root_c, syn.SyntheticConfig.preset("tiny", num_identities=2, motions_per_identity=1,
                                                             humans=False, seed=1))
    names_c = [f.relative_to(root_c) for f in _animes(root_c)]
    for rel_c in names_c:
        seq_c = read_anime(root_c / rel_c)
        others = [read_anime(f) for f in _animes(root_a) if f.stem.split("_")[0] == rel_c.stem.split("_")[0]]
        assert all(o.vertices.shape != seq_c.vertices.shape or not np.allclose(o.vertices, seq_c.vertices)
                   for o in others)


def test_two_runs_identical(tmp_path):
    cfg = syn.SyntheticConfig.preset("tiny", num_identities=5, motions_per_identity=1, num_subjects=1,
                                     human_motions=["squats"])
    syn.generate_dataset(tmp_path / "x", cfg)
    syn.generate_dataset(tmp_path / "y", cfg)
    files_x = sorted(p.relative_to(tmp_path / "x") for p in (tmp_path / "x").rglob("*") if p.is_file())
    files_y = sorted(p.relative_to(tmp_path / "y") for p in (tmp_path / "y").rglob("*") if p.is_file())
    assert files_x == files_y and len(files_x) == 5 * 2 + 2
    for rel in files_x:
        if rel.suffix in (".anime", ".npz", ".json"):
            assert (tmp_path / "x" / rel).read_bytes() == (tmp_path / "y" / rel).read_bytes(), rel
    hx = read_dfaust(tmp_path / "x" / "humans" / "registrations.hdf5", "50002_squats")
    hy = read_dfaust(tmp_path / "y" / "humans" / "registrations.hdf5", "50002_squats")
    np.testing.assert_array_equal(hx.vertices, hy.vertices)
    np.testing.assert_array_equal(hx.faces, hy.faces)


def test_skips_existing_files(tmp_path):
    cfg = syn.SyntheticConfig.preset("tiny", num_identities=1, motions_per_identity=1, humans=False)
    first = syn.generate_dataset(tmp_path, cfg)
    f = _animes(tmp_path)[0]
    mtime = f.stat().st_mtime_ns
    second = syn.generate_dataset(tmp_path, cfg)
    assert first["animal_sequences"] == 1 and second["animal_sequences"] == 0 and second["animal_skipped"] == 1
    assert f.stat().st_mtime_ns == mtime
    assert not list(tmp_path.rglob("*.tmp"))


def _fk_naive(joints, parents, quats, trans):
    """Obviously-right FK: compose 4x4 homogeneous matrices joint by joint."""
    T, J = quats.shape[:2]
    Rg = np.zeros((T, J, 3, 3))
    pg = np.zeros((T, J, 3))
    for t in range(T):
        G = [None] * J
        for j in range(J):
            w, x, y, z = quats[t, j] / np.linalg.norm(quats[t, j])
            Rl = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                           [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                           [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
            L = np.eye(4)
            L[:3, :3] = Rl
            if parents[j] < 0:
                L[:3, 3] = joints[j] + trans[t]
                G[j] = L
            else:
                L[:3, 3] = joints[j] - joints[parents[j]]
                G[j] = G[parents[j]] @ L
            Rg[t, j], pg[t, j] = G[j][:3, :3], G[j][:3, 3]
    return Rg, pg


@pytest.mark.parametrize("J,T,N", [(1, 1, 4), (5, 3, 20), (12, 4, 50)])
def test_fk_and_lbs_match_naive(J, T, N):
    rng = np.random.default_rng(J * 100 + T)
    joints = rng.normal(size=(J, 3))
    parents = np.array([-1] + [int(rng.integers(0, j)) for j in range(1, J)])
    quats = rng.normal(size=(T, J, 4))
    trans = rng.normal(size=(T, 3))
    R, p = syn.forward_kinematics(joints, parents, quats, trans)
    Rn, pn = _fk_naive(joints, parents, quats, trans)
    np.testing.assert_allclose(R, Rn, atol=1e-10)
    np.testing.assert_allclose(p, pn, atol=1e-10)
    v = rng.normal(size=(N, 3))
    w = rng.random((N, J))
    w /= w.sum(1, keepdims=True)
    out = syn.skin_vertices(v, w, joints, R, p)
    naive = np.zeros((T, N, 3))
    for t in range(T):
        for n in range(N):
            for j in range(J):
                naive[t, n] += w[n, j] * (Rn[t, j] @ (v[n] - joints[j]) + pn[t, j])
    np.testing.assert_allclose(out, naive, atol=1e-5)
    # matrix -> quaternion round trip
    q = syn._matrix_to_quat(R)
    np.testing.assert_allclose(syn._quat_to_matrix(q), R, atol=1e-9)


def test_shape_checks_and_config_errors():
    with pytest.raises(ValueError, match="joints"):
        syn.forward_kinematics(np.zeros((3, 2)), np.array([-1, 0, 1]), np.zeros((1, 3, 4)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="rotations"):
        syn.forward_kinematics(np.zeros((3, 3)), np.array([-1, 0, 1]), np.ones((1, 2, 4)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="parents"):
        syn.forward_kinematics(np.zeros((3, 3)), np.array([-1, 2, 0]), np.ones((1, 3, 4)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="unknown preset"):
        syn.SyntheticConfig.preset("nope")
    with pytest.raises(ValueError, match="num_identitys"):
        syn.SyntheticConfig.preset("tiny", num_identitys=3)
    with pytest.raises(ValueError, match="body_plans"):
        syn.SyntheticConfig(body_plans=["dragon"])
    with pytest.raises(ValueError, match="min_frames"):
        syn.SyntheticConfig(min_frames=10, max_frames=5)
    for name in ("tiny", "quickstart", "dt4d"):
        cfg = syn.SyntheticConfig.preset(name)
        assert cfg.min_vertices <= cfg.max_vertices


def test_every_motion_family_runs():
    cfg = syn.SyntheticConfig.preset("tiny", min_vertices=300, max_vertices=700)
    for plan in syn.BODY_PLANS:
        c = syn.build_creature(plan, [7, syn.BODY_PLANS.index(plan)], cfg=cfg)
        m = trimesh.Trimesh(c.vertices, c.faces, process=False)
        assert m.is_watertight and abs(c.vertices[:, 1].min()) < 1e-6
        size = np.ptp(c.vertices, axis=0).max()
        for motion in syn.PLAN_MOTIONS[plan]:
            a = syn.animate(c, motion, 10, 3, cfg=cfg)
            assert a.vertices.shape == (10,) + c.vertices.shape
            assert np.isfinite(a.vertices).all()
            assert np.linalg.norm(a.vertices - a.vertices[:1], axis=-1).max() > 0.01 * size, (plan, motion)
    with pytest.raises(ValueError, match="motion"):
        syn.animate(c, "moonwalk", 5, 0, cfg=cfg)


def test_cli(tmp_path, capsys):
    summary = syn.main(["--out", str(tmp_path), "--preset", "tiny", "--no-humans", "--seed", "3",
                        "--set", "num_identities=1", "motions_per_identity=1", "body_plans=['fish']"])
    assert summary["animal_sequences"] == 1 and summary["human_sequences"] == 0
    assert '"animal_sequences": 1' in capsys.readouterr().out
    (f,) = _animes(tmp_path)
    assert f.stem.startswith("fish000_")
