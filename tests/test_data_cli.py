"""Real dataset layouts and damaged inputs through the command line a user runs (`python -m fourd.pipeline.preprocess`),
each in a subprocess with a timeout: the message names the file or key, and the other sequences are still processed."""

import json
import os
import socket
import struct
from pathlib import Path

import h5py
import numpy as np
import pytest

from conftest import moving_shape, preprocess_cli, tiny_preprocess_overrides, write_anime_dataset, write_dfaust_dataset
from fourd.data.formats import write_anime, write_mesh_folder, write_npz_sequence


def cli(tmp_path, dataset, data_dir, *extra, timeout=180):
    args = [f"dataset={dataset}", f"dataset.data_dir={data_dir}", f"dataset.cache_dir={tmp_path / 'cache'}",
            *tiny_preprocess_overrides(), *extra]
    return preprocess_cli(args, tmp_path / "run", timeout=timeout)


def report_of(tmp_path):
    (root,) = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]
    return json.loads((root / "report.json").read_text()), json.loads((root / "index.json").read_text())


def bad_reasons(report):
    return {b["sequence"]: (b["path"], b["error"]) for b in report["bad"]}


def test_dt4d_as_downloaded_yields_only_the_animals(tmp_path):
    data = write_anime_dataset(tmp_path / "DeformingThings4D", count=4)
    for i in range(2):  # the real archive also holds humanoids/, which are not the paper's set
        name = f"human{i}_dance"
        write_anime(data / "humanoids" / name / f"{name}.anime", moving_shape("box", 18, 10 + i))
    res = cli(tmp_path, "deformingthings4d", data)
    assert res.returncode == 0, res.stderr[-3000:]
    report, index = report_of(tmp_path)
    names = [s["name"] for s in index["sequences"]]
    assert len(names) == 4 and not any(n.startswith("human") for n in names)
    split = json.loads((tmp_path / "cache" / "split.json").read_text())["groups"]
    assert sorted(sum(split.values(), [])) == sorted(names)
    # the humanoids only as an explicit option
    res = cli(tmp_path / "both", "deformingthings4d", data, "dataset.subsets=[animals,humanoids]")
    assert res.returncode == 0, res.stderr[-3000:]
    _, index = report_of(tmp_path / "both")
    assert len(index["sequences"]) == 6
    # data_dir pointing into animals/ itself: one error that says what layout is expected and what to set
    res = cli(tmp_path / "inner", "deformingthings4d", data / "animals")
    assert res.returncode == 1
    assert "animals/" in res.stderr and "<id>_<action>.anime" in res.stderr and "dataset.subsets=null" in res.stderr
    assert "Traceback" not in res.stderr


@pytest.mark.parametrize("case", ["missing", "empty"])
def test_missing_or_empty_data_dir_is_one_clear_error(tmp_path, case):
    data = tmp_path / "nowhere"
    if case == "empty":
        data.mkdir()
    for dataset, layout in (("deformingthings4d", "<id>_<action>.anime"), ("dfaust", "'<subject>_<motion>' (N, 3, T)"),
                            ("npz", "vertices (T, N, 3)"), ("mesh_folder", "<sequence>/<frame>.obj")):
        res = cli(tmp_path / dataset, dataset, data)
        assert res.returncode == 1, (dataset, res.stderr[-2000:])
        assert str(data) in res.stderr and layout in res.stderr, (dataset, res.stderr[-2000:])
        assert ("does not exist" if case == "missing" else "holds no sequences") in res.stderr
        assert "Traceback" not in res.stderr
        assert not (tmp_path / dataset / "cache" / "split.json").exists()


@pytest.mark.parametrize("setting", ["dataset.preprocess.frame_sampling=evn", "dataset.preprocess.num_frames=0",
                                     "dataset.preprocess.num_vertices=-3", "dataset.preprocess.up_axis=q",
                                     "dataset.split.group_by=subject", "dataset.format=obj"])
def test_invalid_settings_are_configuration_errors(tmp_path, anime_dir, setting):
    res = cli(tmp_path, "deformingthings4d", anime_dir, setting)
    key, value = setting.split("=")
    assert res.returncode == 2, res.stderr[-2000:]
    assert f"configuration error: {key}=" in res.stderr and value in res.stderr
    assert "Traceback" not in res.stderr
    assert not (tmp_path / "cache").exists()  # nothing written: no empty split.json poisoning the next run


def test_train_refuses_an_invalid_setting_at_start_up(tmp_path, anime_dir):
    import subprocess
    import sys

    from conftest import REPO, tiny_train_overrides

    over = tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + [
        "model=sdf", "dataset.preprocess.frame_sampling=evn", f"hydra.run.dir={tmp_path / 'run'}"]
    res = subprocess.run([sys.executable, "train.py", *over], cwd=REPO, capture_output=True, text=True, timeout=180,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode != 0
    assert "dataset.preprocess.frame_sampling='evn'" in res.stderr
    assert not (tmp_path / "cache").exists() and not list(tmp_path.glob("run/checkpoints/*"))


def _anime_parts(seq):
    v = seq.vertices
    return struct.pack("<3i", seq.num_frames, seq.num_vertices, len(seq.faces)), v, seq.faces


def test_damaged_anime_files_are_skipped_with_reasons(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=3)
    animals = data / "animals"

    def place(name):
        (animals / name).mkdir(parents=True)
        return animals / name / f"{name}.anime"

    os.mkfifo(place("fifo_walk"))  # today's hang
    sock_path = place("sock_walk")
    cwd = os.getcwd()
    os.chdir(sock_path.parent)  # AF_UNIX paths are limited to ~100 characters
    try:
        s = socket.socket(socket.AF_UNIX)
        s.bind(sock_path.name)
        s.close()
    finally:
        os.chdir(cwd)
    place("dev_walk").symlink_to("/dev/zero")
    place("dangling_walk").symlink_to(tmp_path / "gone.anime")
    place("lying_walk").write_bytes(struct.pack("<3i", 16, 10**9, 10) + b"\0" * 100)
    seq = moving_shape("sphere", 4, 0)
    header, v, f = _anime_parts(seq)
    off = np.zeros((3, seq.num_vertices, 3), "<f4"); off[2, 0, 0] = 3e38
    v0 = v[0].copy(); v0[0, 0] = 3e38
    place("overflow_walk").write_bytes(header + v0.astype("<f4").tobytes() + f.astype("<i4").tobytes() + off.tobytes())
    (animals / "dir_walk" / "dir_walk.anime").mkdir(parents=True)  # a folder named like a file

    res = cli(tmp_path, "deformingthings4d", data, timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    report, index = report_of(tmp_path)
    assert [s["name"] for s in index["sequences"]] == sorted(p.name for p in animals.iterdir()
                                                             if p.name.startswith(("sphere", "box", "ring")))
    bad = bad_reasons(report)
    expect = {"fifo_walk": "not a regular file (a FIFO)", "sock_walk": "not a regular file (a socket)",
              "dev_walk": "not a regular file (a character device) (a symbolic link to '/dev/zero')",
              "dangling_walk": "cannot stat: No such file or directory (a symbolic link to "
                               f"'{tmp_path / 'gone.anime'}')",
              "lying_walk": "header says 16 frames, 1000000000 vertices", "overflow_walk": "overflow float32",
              "dir_walk": "not a regular file (a directory)"}
    assert set(bad) == set(expect), bad
    for name, reason in expect.items():
        assert reason in bad[name][1] and name in bad[name][0], (name, bad[name])
    assert "skipped fifo_walk" in res.stdout + res.stderr  # also said on the console


def test_hostile_dfaust_files_are_refused_and_the_rest_processed(tmp_path):
    data = write_dfaust_dataset(tmp_path / "D-FAUST", subjects=(50002, 50004, 50007), motions=("walk",))
    seq = moving_shape("sphere", 20, 0)
    outside = tmp_path / "outside.bin"
    outside.write_bytes(np.zeros((seq.num_vertices, 3, 20), "<f4").tobytes())
    write_dfaust_dataset(tmp_path / "elsewhere", subjects=(50009,), motions=("run",))
    with h5py.File(data / "hostile.hdf5", "w") as h5:
        h5.create_dataset("faces", data=seq.faces.astype(np.int32))
        h5.create_dataset("50020_huge", shape=(6890, 3, 2_000_000), dtype="f4", chunks=(6890, 3, 8))
        h5.create_dataset("50021_external", shape=(seq.num_vertices, 3, 20), dtype="<f4",
                          external=[(str(outside), 0, outside.stat().st_size)])
        h5["50022_link"] = h5py.ExternalLink(str(tmp_path / "elsewhere" / "registrations.hdf5"), "/50009_run")
        big = np.transpose(seq.vertices, (1, 2, 0)).astype(np.float64); big[0, 0, 0] = 1e300
        h5.create_dataset("50023_overflow", data=big)
    (data / "not_hdf5.hdf5").write_bytes(b"garbage")
    os.mkfifo(data / "pipe.hdf5")
    res = cli(tmp_path, "dfaust", data, "dataset.preprocess.window_stride=17", timeout=120)
    assert res.returncode == 0, res.stderr[-3000:]
    report, index = report_of(tmp_path)
    assert [s["name"] for s in index["sequences"]] == ["50002_walk", "50004_walk", "50007_walk"]
    bad = bad_reasons(report)
    expect = {"50020_huge": "154.0 GiB, more than the limit", "50021_external": "external file",
              "50022_link": "external link", "50023_overflow": "overflow float32",
              "not_hdf5": "not a readable hdf5", "pipe": "not a regular file (a FIFO)"}
    assert set(bad) == set(expect), bad
    for name, reason in expect.items():
        assert reason in bad[name][1], (name, bad[name])


def test_custom_formats_through_the_command_line(tmp_path):
    npz = tmp_path / "npz"
    meshes = tmp_path / "meshes"
    for i in range(3):
        write_npz_sequence(npz / "group" / f"s{i}_move.npz", moving_shape("sphere", 18, i))
        write_mesh_folder(meshes / f"m{i}_move", moving_shape("box", 17, i), file_type=("obj", "ply")[i % 2])
    np.savez(npz / "bad_move.npz", vertices=np.zeros((4, 3)), faces=np.zeros((1, 3), int))
    write_mesh_folder(meshes / "bad_move", moving_shape("box", 17, 0))
    (meshes / "bad_move" / "0005.obj").write_text("v 0 0 0\nf 1 1 1\n")
    for dataset, data, bad_path, reason in (("npz", npz, npz / "bad_move.npz", "'vertices' has shape (4, 3)"),
                                            ("mesh_folder", meshes, meshes / "bad_move" / "0005.obj", "same vertices")):
        res = cli(tmp_path / dataset, dataset, data)
        assert res.returncode == 0, res.stderr[-3000:]
        report, index = report_of(tmp_path / dataset)
        assert len(index["sequences"]) == 3
        (b,) = report["bad"]
        assert b["sequence"] == "bad_move" and reason in b["error"] and str(bad_path) in b["error"] + b["path"], b


def test_damaged_cache_items_are_rebuilt_on_the_next_run(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=5)
    assert cli(tmp_path, "deformingthings4d", data).returncode == 0
    (root,) = [p for p in (tmp_path / "cache").iterdir() if p.is_dir()]
    items = sorted((root / "items").glob("*.npz"))
    before = {p.name: p.read_bytes() for p in items}
    items[0].write_bytes(before[items[0].name][:-100])  # truncated
    flipped = bytearray(before[items[1].name]); flipped[len(flipped) // 2] ^= 0xFF
    items[1].write_bytes(bytes(flipped))  # CRC-damaged, same size
    with np.load(items[2]) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(items[2], **{k: v for k, v in arrays.items() if k != "occupancy"})  # a key missing
    arrays["sdf_values"] = arrays["sdf_values"][:, :10]
    np.savez(items[3], **arrays)  # a wrong shape
    res = cli(tmp_path, "deformingthings4d", data)
    assert res.returncode == 0, res.stderr[-3000:]
    report, _ = report_of(tmp_path)
    assert sorted(report["rebuilt"]) == sorted(p.name for p in items[:4])
    assert report["summary"]["rebuilt"] == 4 and report["summary"]["already_done"] == 1
    for p in items:  # rebuilt byte for byte (items are seeded by name)
        assert p.read_bytes() == before[p.name], p.name
    assert items[0].name in res.stdout + res.stderr  # the console names each rebuilt file


def test_split_grows_without_reshuffling(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=20, T=17)
    broken = data / "animals" / "box09_move1" / "box09_move1.anime"
    good_bytes = None
    write_anime(broken, moving_shape("box", 17, 99))
    good_bytes = broken.read_bytes()
    broken.write_bytes(good_bytes[:-8])  # truncated at first
    assert cli(tmp_path, "deformingthings4d", data).returncode == 0
    split_path = tmp_path / "cache" / "split.json"
    first = json.loads(split_path.read_text())["groups"]
    assert "box09_move1" not in sum(first.values(), [])
    broken.write_bytes(good_bytes)  # fixed, and one sequence added
    write_anime(data / "animals" / "ring99_move0" / "ring99_move0.anime", moving_shape("ring", 17, 5))
    assert cli(tmp_path, "deformingthings4d", data).returncode == 0
    second = json.loads(split_path.read_text())["groups"]
    for part in ("train", "val", "test"):
        assert set(first[part]) <= set(second[part]), part  # nothing moved, the test set only grows
    assert sorted(set(sum(second.values(), [])) - set(sum(first.values(), []))) == ["box09_move1", "ring99_move0"]


def test_all_sequences_bad_exits_non_zero_without_a_split(tmp_path):
    data = tmp_path / "data"
    for i in range(2):
        p = data / "animals" / f"b{i}_x" / f"b{i}_x.anime"
        p.parent.mkdir(parents=True)
        p.write_bytes(b"\1\0\0\0")
    res = cli(tmp_path, "deformingthings4d", data)
    assert res.returncode == 1
    assert "no usable sequence" in res.stderr and "truncated header" in res.stderr and "report.json" in res.stderr
    assert not (tmp_path / "cache" / "split.json").exists()


def test_duplicate_sequence_names_are_one_clear_error(tmp_path):
    for group in ("a", "b"):
        write_mesh_folder(tmp_path / "meshes" / group / "walk", moving_shape("box", 17, 0))
    res = cli(tmp_path, "mesh_folder", tmp_path / "meshes")
    assert res.returncode == 1 and "not unique" in res.stderr and str(tmp_path / "meshes" / "a" / "walk") in res.stderr
    assert "Traceback" not in res.stderr


def _fifo_lists(tmp_path):
    lists = tmp_path / "lists"
    lists.mkdir()
    os.mkfifo(lists / "train.lst")  # a reader that opened it would wait for a writer forever
    (lists / "val.lst").write_text("x\n")
    (lists / "test.lst").symlink_to("/dev/zero")
    return [f"dataset.split.lists={lists}"]


def _damaged_split(tmp_path):
    (tmp_path / "cache").mkdir()
    (tmp_path / "cache" / "split.json").write_text('{"settings": {}, "groups": ')
    return []


@pytest.mark.parametrize("case,rc,message", [
    ("unset_data_dir", 2, "configuration error: dataset.data_dir='???': is not set"),
    ("unresolved_env", 2, "configuration error: dataset.data_dir='${oc.env:FOURD_TEST_UNSET_VARIABLE}': "),
    ("cache_under_a_file", 1, "error: [Errno 20] Not a directory: '{tmp}/a_file/cache"),
    ("damaged_split_file", 1, "error: {tmp}/cache/split.json is not a readable split file"),
    ("fifo_split_list", 2, "configuration error: dataset.split.lists='{tmp}/lists': {tmp}/lists/train.lst: not a "
                           "regular file (a FIFO)"),
])
def test_input_errors_are_one_line(tmp_path, anime_dir, case, rc, message):
    os.environ.pop("FOURD_TEST_UNSET_VARIABLE", None)
    cache = tmp_path / "cache"
    if case == "unset_data_dir":
        args = ["dataset=npz", f"dataset.cache_dir={cache}"]
    else:
        data = "${oc.env:FOURD_TEST_UNSET_VARIABLE}" if case == "unresolved_env" else anime_dir
        if case == "cache_under_a_file":
            (tmp_path / "a_file").write_text("not a folder")
            cache = tmp_path / "a_file" / "cache"
        args = ["dataset=deformingthings4d", f"dataset.data_dir={data}", f"dataset.cache_dir={cache}"]
        args += {"damaged_split_file": _damaged_split, "fifo_split_list": _fifo_lists}.get(case, lambda _: [])(tmp_path)
    res = preprocess_cli(args + tiny_preprocess_overrides(), tmp_path / "run", timeout=120)
    assert res.returncode == rc, res.stderr[-2000:]
    assert res.stderr.strip().splitlines()[-1].startswith(message.replace("{tmp}", str(tmp_path))), res.stderr[-2000:]
    assert "Traceback" not in res.stderr and "HYDRA_FULL_ERROR" not in res.stderr
