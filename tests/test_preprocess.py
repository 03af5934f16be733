"""Preprocessing: items, cache (atomic, resumable, bad files reported), split."""

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import dataset_config, write_anime_dataset
from fourd.config import PreprocessConfig, SplitConfig
from fourd.data import preprocess as pp
from fourd.data.formats import read_anime


def test_build_item_contents(anime_dir):
    seq = read_anime(next(anime_dir.rglob("*.anime")))
    cfg = PreprocessConfig(num_frames=16, num_vertices=300, num_uniform=500, num_surface=200,
                           num_condition_points=128, num_input_points=32, num_occupancy_points=400, input_noise_std=0.0)
    frames = pp.frame_selections(seq.num_frames, cfg)[0][1]
    assert frames[0] == 0 and frames[-1] == seq.num_frames - 1 and len(frames) == 16
    item = pp.build_item(seq, frames, "x", cfg)
    T, N = 16, seq.num_vertices
    assert item["mesh_vertices"].shape == (T, N, 3)
    assert item["sdf_points"].shape == (1, 900, 3) and item["sdf_values"].shape == (1, 900)
    assert item["vertex_indices"].shape == (300,) and item["vertex_indices"].max() < N
    assert item["condition_points"].shape == (128, 3)
    assert item["input_points"].shape == (T, 32, 3)
    assert item["occupancy"].shape == (T, 400) and item["occupancy"].dtype == bool
    # one centre and scale for all frames: inside the cube, largest side = box_size, global motion kept
    v = item["mesh_vertices"]
    assert np.abs(v).max() <= 0.5
    np.testing.assert_allclose((v.reshape(-1, 3).max(0) - v.reshape(-1, 3).min(0)).max(), cfg.box_size, rtol=1e-5)
    np.testing.assert_allclose((seq.vertices[frames] - item["center"]) * item["scale"], v, atol=1e-5)
    # completion inputs are the same surface points in every frame: they move with the (rigid + scaled) mesh,
    # so their barycentric coordinates in frame 0 reproduce them in frame t; check against a least-squares fit
    # of frame t's vertices as an affine map of frame 0's
    A = np.c_[v[0], np.ones(N)]
    for t in (5, 15):
        M, *_ = np.linalg.lstsq(A, v[t], rcond=None)
        pred = np.c_[item["input_points"][0], np.ones(32)] @ M
        np.testing.assert_allclose(pred, item["input_points"][t], atol=1e-4)
    # occupancy labels agree with the SDF sign convention (negative inside)
    inside = pp.mesh_signed_distance(v[3], item["faces"], item["occupancy_points"][3]) < 0
    assert (inside == item["occupancy"][3]).mean() > 0.99
    # the same item name gives the same samples
    again = pp.build_item(seq, frames, "x", cfg)
    np.testing.assert_array_equal(again["sdf_points"], item["sdf_points"])


def test_sdf_samples_are_frame_0s_and_retired_settings_keep_the_cache_key(anime_dir):
    """Items hold frame 0's SDF samples (S = 1); a setting that no longer exists still enters the cache digest at
    the value every earlier cache had, so those caches keep their folders."""
    seq = read_anime(next(anime_dir.rglob("*.anime")))
    cfg = PreprocessConfig(num_frames=4, num_vertices=10, num_uniform=100, num_surface=50,
                           num_occupancy_points=10, num_condition_points=10, num_input_points=5)
    item = pp.build_item(seq, pp.frame_selections(seq.num_frames, cfg)[0][1], "y", cfg)
    assert item["sdf_points"].shape == (1, 200, 3) and item["sdf_values"].shape == (1, 200)
    ds = pp.as_dataset_config(dataset_config("t", "anime", anime_dir, "cache"))
    settings = pp.settings_dict(ds)["preprocess"]
    assert settings["sdf_all_frames"] is False and "sdf_all_frames" not in dataclasses.asdict(ds.preprocess)


def test_window_selection():
    cfg = PreprocessConfig(num_frames=17, frame_sampling="window", window_stride=10)
    sel = pp.frame_selections(45, cfg)
    assert [s for s, _ in sel] == ["__00000", "__00010", "__00020"]
    np.testing.assert_array_equal(sel[2][1], np.arange(20, 37))
    assert pp.frame_selections(10, cfg) == []


def test_cache_resume_and_report(tmp_path, anime_dir):
    data = tmp_path / "data"
    write_anime_dataset(data, count=5, T=20)
    bad = data / "animals" / "broken_walk" / "broken_walk.anime"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(np.array([20, 10**9, 5], "<i4").tobytes())
    cfg = dataset_config("t", "anime", data, tmp_path / "cache")
    root = pp.preprocess_dataset(cfg, progress=False)
    report = json.loads((root / "report.json").read_text())
    assert report["summary"]["sequences"] == 5 and report["summary"]["bad"] == 1
    assert report["bad"][0]["sequence"] == "broken_walk" and "header says" in report["bad"][0]["error"]
    items = sorted(p.name for p in (root / "items").glob("*.npz"))
    assert len(items) == 5
    mtimes = {p: p.stat().st_mtime_ns for p in (root / "items").glob("*.npz")}
    root2 = pp.preprocess_dataset(cfg, progress=False)  # rerun: nothing redone
    assert root2 == root
    assert {p: p.stat().st_mtime_ns for p in (root / "items").glob("*.npz")} == mtimes
    assert json.loads((root / "report.json").read_text())["summary"]["already_done"] == 5
    # different settings go to a different folder
    cfg["preprocess"]["num_uniform"] = 1234
    assert pp.cache_root(pp.as_dataset_config(cfg)) != root


def test_crash_mid_write_keeps_finished_items(tmp_path, monkeypatch):
    data = write_anime_dataset(tmp_path / "data", count=5, T=20)
    cfg = dataset_config("t", "anime", data, tmp_path / "cache")
    real_save = pp.save_item
    calls = {"n": 0}

    def flaky(path, arrays):
        calls["n"] += 1
        if calls["n"] == 3:  # die in the middle of writing the third item
            with pp.atomic_path(path) as tmp:
                tmp.write_bytes(b"half an npz")
                raise KeyboardInterrupt
        return real_save(path, arrays)

    monkeypatch.setattr(pp, "save_item", flaky)
    with pytest.raises(KeyboardInterrupt):
        pp.preprocess_dataset(cfg, progress=False)
    items_dir = pp.cache_root(pp.as_dataset_config(cfg)) / "items"
    assert len(list(items_dir.glob("*.npz"))) == 2 and not list(items_dir.glob(".*.tmp"))
    monkeypatch.setattr(pp, "save_item", real_save)
    root = pp.preprocess_dataset(cfg, progress=False)
    assert json.loads((root / "report.json").read_text())["summary"] == {
        **json.loads((root / "report.json").read_text())["summary"], "sequences": 5, "already_done": 2, "bad": 0}
    for p in (root / "items").glob("*.npz"):
        pp.load_item(p)


def test_killed_process_then_rerun(tmp_path):
    """SIGKILL a real preprocessing run midway; the rerun ends with a complete cache and no partial files."""
    data = write_anime_dataset(tmp_path / "data", count=8, T=20)
    cfg = dataset_config("t", "anime", data, tmp_path / "cache", num_uniform=40000, num_surface=20000)
    items_dir = pp.cache_root(pp.as_dataset_config(cfg)) / "items"
    code = f"from fourd.data.preprocess import preprocess_dataset; preprocess_dataset({cfg!r}, progress=False)"
    proc = subprocess.Popen([sys.executable, "-c", code], env={**os.environ, "OMP_NUM_THREADS": "1"})
    deadline = time.time() + 60
    while time.time() < deadline and not list(items_dir.glob("*.json")):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = len(list(items_dir.glob("*.json")))
    assert 1 <= done_before < 8, "the run should have been killed midway"
    root = pp.preprocess_dataset(cfg, progress=False)
    summary = json.loads((root / "report.json").read_text())["summary"]
    assert summary["sequences"] == 8 and summary["already_done"] >= done_before
    assert len(list((root / "items").glob("*.npz"))) == 8
    assert not list((root / "items").glob(".*"))
    for p in (root / "items").glob("*.npz"):
        assert pp.load_item(p)["sdf_values"].shape == (1, 80000)


def test_parallel_equals_serial(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=4, T=18)
    a = dataset_config("a", "anime", data, tmp_path / "ca")
    b = dict(dataset_config("b", "anime", data, tmp_path / "cb"), preprocess_workers=2)
    ra, rb = pp.preprocess_dataset(a, progress=False), pp.preprocess_dataset(b, progress=False)
    for p in (ra / "items").glob("*.npz"):
        x, y = pp.load_item(p), pp.load_item(rb / "items" / p.name)
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])


def test_dfaust_windows(tmp_path, dfaust_dir):
    cfg = dataset_config("h", "dfaust", dfaust_dir, tmp_path / "cache", window_stride=10)
    root = pp.preprocess_dataset(cfg, progress=False)
    index = json.loads((root / "index.json").read_text())
    assert len(index["sequences"]) == 6
    assert index["sequences"][0]["items"] == ["50002_jump__00000", "50002_jump__00010", "50002_jump__00020"]
    item = pp.load_item(root / "items" / "50002_jump__00010.npz")
    np.testing.assert_array_equal(item["frame_indices"], np.arange(10, 27))
    assert item["input_points"].shape == (17, 64, 3)


def test_split_fractions_and_reuse(tmp_path):
    groups = [f"s{i:03d}" for i in range(200)]
    split = pp.make_split(groups, SplitConfig())
    assert [len(split[k]) for k in ("train", "val", "test")] == [160, 10, 30]
    assert sorted(sum(split.values(), [])) == groups
    assert pp.make_split(groups, SplitConfig()) == split
    assert pp.make_split(groups, SplitConfig(seed=1)) != split
    tiny = pp.make_split(["a", "b", "c"], SplitConfig())
    assert all(len(v) == 1 for v in tiny.values())
    with pytest.raises(ValueError, match="sum to 1"):
        pp.make_split(groups, SplitConfig(train=0.9))


def test_split_file_reused_and_grouped_by_identity(tmp_path):
    ds = pp.as_dataset_config(dict(dataset_config("t", "anime", tmp_path, tmp_path / "cache"), split={"group_by": "identity"}))
    index = {"sequences": [{"name": f"id{i}_m{j}", "identity": f"id{i}"} for i in range(10) for j in range(3)]}
    split = pp.load_or_make_split(ds, index)
    for part in split.values():  # every motion of an identity lands in the same split
        ids = {n.split("_")[0] for n in part}
        assert all(f"{i}_m{j}" in part for i in ids for j in range(3))
    path = tmp_path / "cache" / "split.json"
    stored = json.loads(path.read_text())
    stored["groups"]["train"], stored["groups"]["test"] = stored["groups"]["test"], stored["groups"]["train"]
    path.write_text(json.dumps(stored))
    assert pp.load_or_make_split(ds, index)["test"] == split["train"]  # the file is what counts
    # a group found later (a file added or fixed) joins without moving any assigned group
    index["sequences"].append({"name": "new_m0", "identity": "new"})
    extended = pp.load_or_make_split(ds, index)
    assert "new_m0" in sum(extended.values(), [])
    for part in ("train", "val", "test"):
        assert set(extended[part]) - {"new_m0"} == set(split["train" if part == "test" else "test" if part == "train" else part])


def test_missing_data_is_a_clear_error(tmp_path):
    cfg = dataset_config("t", "anime", tmp_path / "empty", tmp_path / "cache")
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match=r"holds no sequences.*expected <data_dir>/<subset>/<id>_<action>"):
        pp.preprocess_dataset(cfg, progress=False)
    with pytest.raises(Exception, match="num_frame"):
        pp.as_dataset_config(dict(cfg, preprocess={"num_frame": 3}))


def test_up_and_forward_axes_are_applied_and_keyed(tmp_path):
    """A z-up, (-y)-forward copy of a y-up sequence preprocesses to the same item as the original."""
    from conftest import moving_shape
    from fourd.data.formats import write_anime

    seq = moving_shape("box", 18, 3)
    turn = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)  # y -> z, z -> -y
    for folder, vertices in (("yup", seq.vertices), ("zup", seq.vertices.astype(np.float64) @ turn.T)):
        write_anime(tmp_path / folder / "animals" / "box_move" / "box_move.anime", pp.MeshSequence(vertices, seq.faces))
    a = dataset_config("a", "anime", tmp_path / "yup", tmp_path / "ca")
    b = dataset_config("b", "anime", tmp_path / "zup", tmp_path / "cb", up_axis="z", forward_axis="-y")
    ra, rb = pp.preprocess_dataset(a, progress=False), pp.preprocess_dataset(b, progress=False)
    x, y = pp.load_item(ra / "items" / "box_move.npz"), pp.load_item(rb / "items" / "box_move.npz")
    np.testing.assert_allclose(y["mesh_vertices"], x["mesh_vertices"], atol=1e-6)
    np.testing.assert_allclose(y["rotation"] @ turn, np.eye(3), atol=1e-7)
    assert ra.name != rb.name  # the axes are part of the cache key
    raw = read_anime(tmp_path / "zup" / "animals" / "box_move" / "box_move.anime").vertices[y["frame_indices"]]
    np.testing.assert_allclose((raw @ y["rotation"].T - y["center"]) * y["scale"], y["mesh_vertices"], atol=1e-5)
    with pytest.raises(pp.ConfigError, match="forward_axis='-z': must differ from up_axis='z'"):
        pp.as_dataset_config(dataset_config("c", "anime", tmp_path, tmp_path, up_axis="z", forward_axis="-z"))


def test_axis_rotation_is_proper():
    from itertools import product

    for up, fwd in product(["x", "-x", "y", "-y", "z", "-z"], repeat=2):
        if up[-1] == fwd[-1]:
            continue
        r = pp.axis_rotation(up, fwd)
        np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(r) == pytest.approx(1.0)
        np.testing.assert_allclose(r @ pp.axis_vector(up), [0, 1, 0])
        np.testing.assert_allclose(r @ pp.axis_vector(fwd), [0, 0, 1])


@pytest.mark.parametrize("key,value", [("frame_sampling", "evn"), ("num_frames", 0), ("num_vertices", -3),
                                       ("window_stride", 0), ("box_size", 0.0), ("up_axis", "up")])
def test_invalid_preprocess_setting_names_the_key(tmp_path, key, value):
    cfg = dataset_config("t", "anime", tmp_path, tmp_path / "cache", **{key: value})
    with pytest.raises(pp.ConfigError, match=f"dataset.preprocess.{key}={value!r}") as info:
        pp.preprocess_dataset(cfg, progress=False)
    assert info.value.key == f"dataset.preprocess.{key}"
    assert not (tmp_path / "cache").exists()


def test_second_run_waits_and_keeps_the_first_runs_files(tmp_path):
    """Two preprocessing runs on one cache: the second waits on the lock instead of deleting in-flight files."""
    data = write_anime_dataset(tmp_path / "data", count=3, T=18)
    cfg = dataset_config("t", "anime", data, tmp_path / "cache")
    root = pp.cache_root(pp.as_dataset_config(cfg))
    (root / "items").mkdir(parents=True)
    in_flight = root / "items" / ".sphere00_move0.npz.abc.tmp"
    with pp._CacheLock(root):  # the first run, mid-write
        in_flight.write_bytes(b"half an item")
        code = f"from fourd.data.preprocess import preprocess_dataset; preprocess_dataset({cfg!r}, progress=False)"
        proc = subprocess.Popen([sys.executable, "-c", code], stderr=subprocess.PIPE, text=True,
                                env={**os.environ, "OMP_NUM_THREADS": "1"})
        time.sleep(4.0)
        assert proc.poll() is None, "the second run should wait for the lock"
        assert in_flight.read_bytes() == b"half an item"
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "waiting for it to finish" in err
    assert not in_flight.exists()  # stale once its writer is gone: cleaned by the run that holds the lock
    assert len(list((root / "items").glob("*.npz"))) == 3


def test_cache_items_honour_the_umask(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=2, T=18)
    old = os.umask(0o002)
    try:
        root = pp.preprocess_dataset(dataset_config("t", "anime", data, tmp_path / "cache"), progress=False)
    finally:
        os.umask(old)
    for p in list((root / "items").iterdir()) + [root / "index.json", root / "report.json"]:
        if p.name != ".lock":
            assert p.stat().st_mode & 0o777 == 0o664, p


def test_damaged_item_is_a_format_error_naming_the_file(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=1, T=18)
    ds = pp.as_dataset_config(dataset_config("t", "anime", data, tmp_path / "cache"))
    root = pp.preprocess_dataset(ds, progress=False)
    (path,) = (root / "items").glob("*.npz")
    good = path.read_bytes()
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    flipped = bytearray(good); flipped[len(good) // 3] ^= 0x55
    cases = {"truncated": lambda: path.write_bytes(good[: len(good) // 2]),
             "crc": lambda: path.write_bytes(bytes(flipped)),
             "missing_key": lambda: np.savez(path, **{k: v for k, v in arrays.items() if k != "times"}),
             "wrong_shape": lambda: np.savez(path, **dict(arrays, input_points=arrays["input_points"][:, :3]))}
    for case, damage in cases.items():
        damage()
        with pytest.raises(pp.FormatError, match="damaged cache item") as info:
            pp.load_item(path, check=ds.preprocess)
        assert str(path) in str(info.value), case
    path.write_bytes(good)
    pp.load_item(path, check=ds.preprocess)
