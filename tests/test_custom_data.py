"""Custom data read as the user meant it: OBJ frames parsed exactly as the line-by-line reference does, frames in the
order of the numbers in their names (ties refused), suffixes in any case, size caps at real element sizes, open
surfaces warned about or refused, and frame counts beyond the data refused."""

import json
import logging

import h5py
import numpy as np
import pytest
import trimesh

from conftest import dataset_config, moving_shape, preprocess_cli, tiny_preprocess_overrides, write_anime_dataset
from fourd.config import ConfigError
from fourd.data import obj
from fourd.data import preprocess as pp
from fourd.data.formats import (FormatError, MeshSequence, frame_key, mesh_frames, read_dfaust, read_mesh_folder,
                                read_npz_sequence, write_npz_sequence)
from fourd.ops.mesh_sdf import boundary_edges


# ------------------------------------------------------------------------------------------------ OBJ parsing
def reference_obj(data: bytes):
    """The line-by-line parser with Python lists (the reader before the vectorised one): slow, obviously right."""
    verts, faces = [], []
    for line in data.decode("utf-8", errors="replace").splitlines():
        parts = line.split()
        if not parts:
            continue
        if parts[0] == "v":
            verts.append([float(x) for x in parts[1:4]])
            assert len(verts[-1]) == 3
        elif parts[0] == "f":
            idx = [int(p.split("/")[0]) for p in parts[1:]]
            assert len(idx) >= 3
            idx = [i - 1 if i > 0 else len(verts) + i for i in idx]
            faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    return np.array(verts, np.float64).reshape(-1, 3), np.array(faces, np.int64).reshape(-1, 3)


def obj_text(vertices, polygons, rng=None, *, negative=False, styles=("{i}",), extra_columns=0, blanks=(" ",),
             newline="\n", interleave=False, header="# made by a test\no shape\n"):
    """OBJ text of vertices (N, 3) and polygons (lists of 0-based corners), written with the options given."""
    rng = rng or np.random.default_rng(0)
    out = [header]

    def gap():
        return str(rng.choice(list(blanks))) * int(rng.integers(1, 3))

    def vertex_line(v):
        cols = [f"{x:.17g}" for x in v] + [f"{c:.3f}" for c in rng.random(extra_columns)]
        return "v" + "".join(gap() + c for c in cols)

    def face_line(poly, defined):
        corners = []
        for c in poly:
            i = c - defined if negative and rng.random() < 0.5 else c + 1
            corners.append(str(rng.choice(list(styles))).format(i=i, t=c % 7 + 1, n=c % 5 + 1))
        return "f" + "".join(gap() + c for c in corners)

    lines, defined = [], 0
    if interleave:  # each polygon right after the vertices it is the first to need
        order = sorted(range(len(polygons)), key=lambda k: max(polygons[k]))
        for k in order:
            while defined <= max(polygons[k]):
                lines.append(vertex_line(vertices[defined]))
                defined += 1
            lines.append(face_line(polygons[k], defined))
        lines += [vertex_line(v) for v in vertices[defined:]]
    else:
        lines = [vertex_line(v) for v in vertices]
        lines += ["vt 0.5 0.5", "vn 0 0 1", "g body", "usemtl skin", "s off"]
        lines += [face_line(p, len(vertices)) for p in polygons]
    return (header + newline.join(lines) + newline).encode()


def _sphere(subdivisions):
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions)
    return np.asarray(mesh.vertices), [list(f) for f in np.asarray(mesh.faces)]


def _polygons(rng, n_vertices, count):
    """Random polygons of 3 to 7 distinct corners."""
    return [list(rng.choice(n_vertices, size=int(rng.integers(3, 8)), replace=False)) for _ in range(count)]


OBJ_CASES = {
    "large_sphere": lambda rng: obj_text(*_sphere(5), rng),  # 10,242 vertices, 20,480 triangles
    "quads_with_uv_and_normals": lambda rng: obj_text(
        rng.normal(size=(300, 3)), [[4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3] for k in range(75)], rng,
        styles=("{i}/{t}/{n}", "{i}//{n}", "{i}/{t}")),
    "polygons_negative_interleaved": lambda rng: obj_text(
        rng.normal(size=(400, 3)) * 1e3, _polygons(rng, 400, 300), rng, negative=True, interleave=True),
    "messy_whitespace_crlf_extra_columns": lambda rng: obj_text(
        rng.normal(size=(200, 3)), _polygons(rng, 200, 150), rng, blanks=(" ", "\t"), newline="\r\n",
        extra_columns=3, header="  # indented comment\r\n\r\n"),
    "old_mac_line_ends_no_final_break": lambda rng: obj_text(
        rng.normal(size=(50, 3)), _polygons(rng, 50, 40), rng, newline="\r")[:-1],
}


@pytest.mark.parametrize("chunk", [None, 37, 4096])  # the reader's chunk of text: its own, and chunks cutting lines
@pytest.mark.parametrize("case", sorted(OBJ_CASES))
def test_vectorised_obj_parser_matches_the_line_by_line_reference(case, chunk, monkeypatch):
    if chunk is not None:
        monkeypatch.setattr(obj, "_CHUNK", chunk)
    data = OBJ_CASES[case](np.random.default_rng(len(case)))
    want_v, want_f = reference_obj(data)
    assert len(want_v) and len(want_f)
    fast = obj._parse_vectorised(np.frombuffer(data, np.uint8))
    assert fast is not None, "the vectorised reader handed this file on instead of reading it"
    for got in (fast, obj.parse_obj(data), obj.parse_obj_lines(data)):
        np.testing.assert_array_equal(got[0], want_v)  # bit-exact: both parse the same decimal text
        np.testing.assert_array_equal(got[1], want_f)
        assert got[0].dtype == np.float64 and got[1].dtype == np.int64


@pytest.mark.parametrize("seed", range(6))
def test_random_obj_files_match_the_reference(seed, monkeypatch):
    monkeypatch.setattr(obj, "_CHUNK", [64, 1 << 20][seed % 2])
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 300))
    data = obj_text(rng.normal(size=(n, 3)) * 10.0 ** rng.integers(-3, 4), _polygons(rng, n, int(rng.integers(1, 200))),
                    rng, negative=bool(seed % 2), styles=("{i}", "{i}/{t}", "{i}//{n}", "{i}/{t}/{n}"),
                    blanks=(" ", "\t"), extra_columns=int(seed % 3 == 0), interleave=seed % 3 == 1,
                    newline=("\n", "\r\n")[seed % 2])
    want = reference_obj(data)
    for got in (obj.parse_obj(data), obj.parse_obj_lines(data)):
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_unusual_lines_go_to_the_line_reader_with_the_same_result():
    # a comment after a vertex's numbers: the vectorised reader cannot vouch for it, the line reader reads it
    data = b"v 0 0 0 # origin\nv 1 0 0\nv 0 1 0\nvt 1 1\nf 1 2 3\n"
    assert obj._parse_vectorised(np.frombuffer(data, np.uint8)) is None
    v, f = obj.parse_obj(data)
    np.testing.assert_array_equal(v, reference_obj(data)[0])
    np.testing.assert_array_equal(f, [[0, 1, 2]])
    # a UTF-8 byte-order mark is skipped (the line reader of old took "\ufeffv" for an unknown command)
    v, _ = obj.parse_obj(b"\xef\xbb\xbf" + data)
    assert len(v) == 3


@pytest.mark.parametrize("text,match", [
    (b"v 0 0 0\nv 1 0 0\nv 0 zero 1\n", r"line 3: could not convert string to float"),
    (b"v 0 0 0\nv 1 0\n", r"line 2: a vertex needs 3 coordinates"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\n\nf 1 2\n", r"line 5: a face needs 3 or more vertices"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\r\nf 1 2 x/1\n", r"line 4: invalid literal for int"),
    (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 /2 3\n", r"line 4: invalid literal for int"),
])
def test_bad_obj_lines_are_named(text, match):
    with pytest.raises(obj.ObjError, match=match):
        obj.parse_obj(text)


def _frame_folder(tmp_path, names, make=lambda t: f"v 0 0 {t}\nv 1 0 {t}\nv 0 1 {t}\nf 1 2 3\n"):
    folder = tmp_path / "seq"
    folder.mkdir(parents=True, exist_ok=True)
    for i, name in enumerate(names):
        text = make(i)
        (folder / name).write_bytes(text.encode() if isinstance(text, str) else text)
    return folder


@pytest.mark.parametrize("encoding,match", [("utf-16", "UTF-16 or UTF-32 text"), ("utf-16-le", "NUL byte"),
                                            ("utf-32", "UTF-16 or UTF-32 text")])
def test_utf16_obj_is_a_clear_error(tmp_path, encoding, match):
    folder = _frame_folder(tmp_path, ["0.obj"], make=lambda t: "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n".encode(encoding))
    with pytest.raises(FormatError, match=match) as info:
        read_mesh_folder(folder)
    assert info.value.path == str(folder / "0.obj") and "0 vertices" not in str(info.value)


def test_obj_mesh_folder_reads_what_the_reference_reads(tmp_path):
    folder = tmp_path / "seq"
    folder.mkdir()
    rng = np.random.default_rng(3)
    v0, polygons = rng.normal(size=(500, 3)), _polygons(rng, 500, 400)
    for t in range(3):
        (folder / f"{t}.obj").write_bytes(obj_text(v0 + t, polygons, np.random.default_rng(0), styles=("{i}/{t}",)))
    seq = read_mesh_folder(folder)
    want_v, want_f = reference_obj((folder / "2.obj").read_bytes())
    np.testing.assert_array_equal(seq.vertices[2], want_v.astype(np.float32))
    np.testing.assert_array_equal(seq.faces, want_f)


# ------------------------------------------------------------------------------------------------ frame order
def test_frames_are_ordered_by_decimal_numbers(tmp_path):
    times = ["t0.0", "t0.5", "t0.25", "t1.0", "t0.75", "t0.125"]
    folder = _frame_folder(tmp_path, [f"{t}.obj" for t in times],
                           make=lambda i: f"v 0 0 {times[i][1:]}\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    seq = read_mesh_folder(folder)
    np.testing.assert_array_equal(seq.vertices[:, 0, 2], sorted(float(t[1:]) for t in times))
    assert [p.name for p in mesh_frames(folder)] == ["t0.0.obj", "t0.125.obj", "t0.25.obj", "t0.5.obj", "t0.75.obj",
                                                     "t1.0.obj"]


def test_frame_key_orders_numbers_by_value():
    names = ["frame_10", "frame_2.5", "frame_2", "frame_1.5", "frame_0010.5", "a", "frame_9", "frame_2.25"]
    assert sorted(names, key=frame_key) == ["a", "frame_1.5", "frame_2", "frame_2.25", "frame_2.5", "frame_9",
                                            "frame_10", "frame_0010.5"]


@pytest.mark.parametrize("names", [["1.obj", "01.obj", "001.obj", "2.obj"], ["t0.5.obj", "t0.50.obj", "t1.obj"]])
def test_tied_frame_names_are_an_error_naming_them(tmp_path, names):
    folder = _frame_folder(tmp_path, names)
    with pytest.raises(FormatError, match="same numbers") as info:
        read_mesh_folder(folder)
    tied = [n for n in names if frame_key(n[:-4]) == frame_key(names[0][:-4])]
    assert len(tied) >= 2 and all(n in str(info.value) for n in tied) and info.value.path == str(folder)
    assert names[-1] not in str(info.value)


# ------------------------------------------------------------------------------------------------ suffixes
def test_suffixes_match_in_any_case(tmp_path):
    for name in ("seq.Npz", "other.NPZ", "third.npz"):
        write_npz_sequence(tmp_path / "npz" / name, moving_shape("sphere", 3, 0))
    ds = pp.as_dataset_config(dataset_config("n", "npz", tmp_path / "npz", tmp_path / "cache"))
    refs, bad = pp.discover_sequences(ds)
    assert sorted(r.name for r in refs) == ["other", "seq", "third"] and not bad
    assert read_npz_sequence(tmp_path / "npz" / "seq.Npz").num_frames == 3
    seq = read_mesh_folder(_frame_folder(tmp_path / "meshes", ["0.OBJ", "1.Obj"]))
    np.testing.assert_array_equal(seq.vertices[:, 0, 2], [0, 1])
    ds = pp.as_dataset_config(dataset_config("m", "mesh_folder", tmp_path / "meshes", tmp_path / "cache"))
    assert [r.name for r in pp.discover_sequences(ds)[0]] == ["seq"]


# ------------------------------------------------------------------------------------------------ size caps
def test_size_cap_counts_the_bytes_of_float64(tmp_path):
    seq = moving_shape("sphere", 4, 0)
    n = seq.vertices.size
    cap = 6 * n  # above float32's 4 bytes per element, below float64's 8
    np.savez(tmp_path / "f64.npz", vertices=seq.vertices.astype(np.float64), faces=seq.faces.astype(np.int32))
    np.savez(tmp_path / "f32.npz", vertices=seq.vertices, faces=seq.faces.astype(np.int32))
    with pytest.raises(FormatError, match=r"'vertices' of shape .*float64.* more than the limit"):
        read_npz_sequence(tmp_path / "f64.npz", max_bytes=cap)
    assert read_npz_sequence(tmp_path / "f32.npz", max_bytes=cap).num_frames == 4
    with h5py.File(tmp_path / "r.hdf5", "w") as h5:
        h5.create_dataset("faces", data=seq.faces.astype(np.int32))
        h5.create_dataset("50002_f64", data=np.transpose(seq.vertices, (1, 2, 0)).astype(np.float64))
        h5.create_dataset("50002_f32", data=np.transpose(seq.vertices, (1, 2, 0)))
    with pytest.raises(FormatError, match=r"'50002_f64' of shape .*float64.* more than the limit"):
        read_dfaust(tmp_path / "r.hdf5", "50002_f64", max_bytes=cap)
    assert read_dfaust(tmp_path / "r.hdf5", "50002_f32", max_bytes=cap).num_frames == 4


def test_mesh_folder_is_refused_before_its_other_frames_are_read(tmp_path, monkeypatch):
    import fourd.data.formats as formats

    folder = _frame_folder(tmp_path, [f"{t}.obj" for t in range(5)])
    reads = []
    real = formats._read_frame
    monkeypatch.setattr(formats, "_read_frame", lambda path, cap: reads.append(path.name) or real(path, cap))
    with pytest.raises(FormatError, match="5 frames x 3 vertices would decode"):
        read_mesh_folder(folder, max_bytes=5 * 3 * 12 - 1)
    assert reads == ["0.obj"]


# ------------------------------------------------------------------------------------------------ open surfaces
def slow_boundary_edges(faces) -> int:
    uses = {}
    for tri in np.asarray(faces).tolist():
        for a, b in ((tri[0], tri[1]), (tri[1], tri[2]), (tri[2], tri[0])):
            if a != b:
                uses[frozenset((a, b))] = uses.get(frozenset((a, b)), 0) + 1
    return sum(1 for n in uses.values() if n == 1)


def test_boundary_edges_match_a_slow_count():
    rng = np.random.default_rng(0)
    sphere = trimesh.creation.icosphere(subdivisions=2)
    box = trimesh.creation.box()
    grid = trimesh.creation.box().subdivide().faces[:20]
    cases = {"sphere": sphere.faces, "box": box.faces, "box_less_one": box.faces[1:], "grid": grid,
             "triangle": [[0, 1, 2]], "degenerate": [[0, 0, 1], [0, 1, 2]], "random": rng.integers(0, 30, (200, 3))}
    for name, faces in cases.items():
        assert boundary_edges(np.asarray(faces)) == slow_boundary_edges(faces), name
    assert boundary_edges(sphere.faces) == 0 and boundary_edges(box.faces[1:]) == 3
    with pytest.raises(ValueError, match=r"faces must be \(F, 3\) integers"):
        boundary_edges(np.zeros((4, 3)))


def _open_and_closed(root):
    closed = moving_shape("box", 18, 0)
    write_npz_sequence(root / "closed_box.npz", closed)
    write_npz_sequence(root / "open_box.npz", MeshSequence(closed.vertices, closed.faces[1:]))
    return slow_boundary_edges(closed.faces[1:])


def test_open_surface_is_warned_about_with_its_boundary_edges(tmp_path, caplog):
    edges = _open_and_closed(tmp_path / "data")
    cfg = dataset_config("o", "npz", tmp_path / "data", tmp_path / "cache")
    with caplog.at_level(logging.WARNING, logger="fourd.data.preprocess"):
        root = pp.preprocess_dataset(cfg, progress=False)
    report = json.loads((root / "report.json").read_text())
    (warning,) = report["warnings"]
    assert warning["sequence"] == "open_box" and f"not watertight: {edges} boundary edges" in warning["warning"]
    assert report["summary"]["warnings"] == 1
    assert f"open_box ({tmp_path / 'data' / 'open_box.npz'}): not watertight: {edges} boundary edges" in caplog.text
    assert "closed_box" not in caplog.text
    names = [s["name"] for s in json.loads((root / "index.json").read_text())["sequences"]]
    assert names == ["closed_box", "open_box"]  # kept under "warn"

    # "refuse" skips it, also when it is already cached (the setting is not part of the cache key)
    refused = pp.preprocess_dataset(dict(cfg, non_watertight="refuse"), progress=False)
    assert refused == root
    report = json.loads((root / "report.json").read_text())
    (bad,) = report["bad"]
    assert bad["sequence"] == "open_box" and f"is not watertight: {edges} boundary edges" in bad["error"]
    assert "dataset.non_watertight=refuse" in bad["error"] and not report["warnings"]
    assert [s["name"] for s in json.loads((root / "index.json").read_text())["sequences"]] == ["closed_box"]
    assert report["summary"]["already_done"] == 1 and report["summary"]["processed"] == 0
    # and in a fresh cache
    fresh = pp.preprocess_dataset(dict(cfg, non_watertight="refuse", cache_dir=str(tmp_path / "fresh")), progress=False)
    assert [b["sequence"] for b in json.loads((fresh / "report.json").read_text())["bad"]] == ["open_box"]
    with pytest.raises(ConfigError, match="dataset.non_watertight='ignore': must be one of 'warn', 'refuse'"):
        pp.as_dataset_config(dict(cfg, non_watertight="ignore"))


# ------------------------------------------------------------------------------------------------ frame counts
def test_num_frames_beyond_a_sequence_skips_it(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=3, T=20)  # 20, 21 and 22 frames
    root = pp.preprocess_dataset(dataset_config("f", "anime", data, tmp_path / "cache", num_frames=21), progress=False)
    report = json.loads((root / "report.json").read_text())
    (bad,) = report["bad"]
    assert bad["sequence"] == "sphere00_move0"
    assert "has 20 frames, fewer than dataset.preprocess.num_frames=21" in bad["error"]
    assert len(json.loads((root / "index.json").read_text())["sequences"]) == 2


def test_num_frames_beyond_every_sequence_is_a_setting_error(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=3, T=20)
    with pytest.raises(ConfigError, match=r"dataset.preprocess.num_frames=50: needs 50 frames per sequence, more than "
                                          r"any sequence has \(the longest of 3 has 22\)"):
        pp.preprocess_dataset(dataset_config("f", "anime", data, tmp_path / "cache", num_frames=50), progress=False)
    with pytest.raises(ConfigError, match=r"num_frames=30: needs 59 frames per sequence"):  # a window's span
        pp.preprocess_dataset(dataset_config("f", "anime", data, tmp_path / "cache", num_frames=30,
                                             frame_sampling="window", frame_step=2), progress=False)


def test_num_frames_of_100000_on_20_frames_is_one_line_not_a_hang(tmp_path):
    data = write_anime_dataset(tmp_path / "data", count=2, T=20)
    res = preprocess_cli(["dataset=deformingthings4d", f"dataset.data_dir={data}", f"dataset.cache_dir={tmp_path / 'c'}",
                          *tiny_preprocess_overrides(num_frames=100000)], tmp_path / "run", timeout=120)
    assert res.returncode == 2, res.stderr[-2000:]
    assert "configuration error: dataset.preprocess.num_frames=100000: needs 100000 frames" in res.stderr
    assert "Traceback" not in res.stderr
