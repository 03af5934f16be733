"""Both dataset formats round-trip, and every malformed file raises FormatError naming the file."""

import struct
import time

import h5py
import numpy as np
import pytest
import trimesh

from fourd.data.formats import (
    FormatError,
    MeshSequence,
    atomic_path,
    list_dfaust,
    read_anime,
    read_dfaust,
    read_mesh_folder,
    read_npz_sequence,
    write_anime,
    write_dfaust,
    write_mesh_folder,
    write_npz_sequence,
)


def make_sequence(T=5, seed=0, subdivisions=2):
    rng = np.random.default_rng(seed)
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=0.3)
    v = np.asarray(mesh.vertices, np.float32)
    frames = v[None] + rng.normal(0, 0.01, (T, 1, 3)).astype(np.float32) + np.linspace(0, 0.2, T)[:, None, None]
    return MeshSequence(frames.astype(np.float32), np.asarray(mesh.faces))


def anime_bytes(nf, nv, nt, v0, faces, offsets):
    return struct.pack("<3i", nf, nv, nt) + v0.astype("<f4").tobytes() + faces.astype("<i4").tobytes() + offsets.astype("<f4").tobytes()


def test_anime_round_trip(tmp_path):
    seq = make_sequence()
    path = tmp_path / "a" / "bear_walk.anime"
    write_anime(path, seq)
    back = read_anime(path)
    np.testing.assert_allclose(back.vertices, seq.vertices, atol=1e-6)
    np.testing.assert_array_equal(back.faces, seq.faces)
    assert back.vertices.dtype == np.float32 and back.faces.dtype == np.int64
    # the layout on disk is DeformingThings4D's: header, frame 0, faces, offsets from frame 0
    raw = path.read_bytes()
    assert struct.unpack("<3i", raw[:12]) == (seq.num_frames, seq.num_vertices, len(seq.faces))
    expected = anime_bytes(seq.num_frames, seq.num_vertices, len(seq.faces), seq.vertices[0], seq.faces, seq.vertices[1:] - seq.vertices[0])
    assert raw == expected
    assert not list(path.parent.glob("*.tmp"))


def test_anime_single_frame(tmp_path):
    seq = make_sequence(T=1)
    write_anime(tmp_path / "x.anime", seq)
    assert read_anime(tmp_path / "x.anime").num_frames == 1


@pytest.fixture
def good_parts():
    seq = make_sequence(T=3)
    return seq.num_frames, seq.num_vertices, len(seq.faces), seq.vertices[0], seq.faces, seq.vertices[1:] - seq.vertices[0]


def _write(tmp_path, data, name="bad.anime"):
    path = tmp_path / name
    path.write_bytes(data)
    return path


@pytest.mark.parametrize(
    "case,match",
    [
        ("truncated", "truncated"),
        ("trailing", "trailing"),
        ("short_header", "truncated header"),
        ("zero_frames", "frame count is 0"),
        ("negative_vertices", "vertex count is -5"),
        ("zero_faces", "face count is 0"),
        ("face_out_of_range", "face indices out of range"),
        ("negative_face", "face indices out of range"),
        ("nan", "NaN or infinite"),
        ("inf_offset", "NaN or infinite"),
        ("header_mismatch", "bytes"),
    ],
)
def test_anime_malformed(tmp_path, good_parts, case, match):
    nf, nv, nt, v0, faces, offsets = good_parts
    data = anime_bytes(nf, nv, nt, v0, faces, offsets)
    if case == "truncated":
        data = data[:-7]
    elif case == "trailing":
        data = data + b"\0" * 4
    elif case == "short_header":
        data = data[:8]
    elif case == "zero_frames":
        data = struct.pack("<3i", 0, nv, nt) + data[12:]
    elif case == "negative_vertices":
        data = struct.pack("<3i", nf, -5, nt) + data[12:]
    elif case == "zero_faces":
        data = struct.pack("<3i", nf, nv, 0) + data[12:]
    elif case == "face_out_of_range":
        f = faces.copy(); f[3, 1] = nv
        data = anime_bytes(nf, nv, nt, v0, f, offsets)
    elif case == "negative_face":
        f = faces.copy(); f[0, 0] = -1
        data = anime_bytes(nf, nv, nt, v0, f, offsets)
    elif case == "nan":
        v = v0.copy(); v[2, 1] = np.nan
        data = anime_bytes(nf, nv, nt, v, faces, offsets)
    elif case == "inf_offset":
        o = offsets.copy(); o[1, 4, 0] = np.inf
        data = anime_bytes(nf, nv, nt, v0, faces, o)
    elif case == "header_mismatch":
        data = struct.pack("<3i", nf + 1, nv, nt) + data[12:]
    path = _write(tmp_path, data)
    with pytest.raises(FormatError, match=match) as info:
        read_anime(path)
    assert str(path) in str(info.value)
    assert info.value.path == str(path)


def test_anime_lying_header_fails_fast(tmp_path):
    # a header that claims 10^9 vertices must fail before anything that size is allocated
    path = _write(tmp_path, struct.pack("<3i", 16, 10**9, 10) + b"\0" * 1000)
    start = time.perf_counter()
    with pytest.raises(FormatError, match="header says"):
        read_anime(path)
    assert time.perf_counter() - start < 1.0  # far below the time to touch 12 GB


def test_anime_missing_file(tmp_path):
    with pytest.raises(FormatError, match="cannot read"):
        read_anime(tmp_path / "nope.anime")


def test_dfaust_round_trip(tmp_path):
    seqs = {"50002_jumping_jacks": make_sequence(T=4, seed=1), "50004_punching": make_sequence(T=6, seed=2)}
    path = tmp_path / "registrations.hdf5"
    write_dfaust(path, seqs)
    assert list_dfaust(path) == sorted(seqs)
    with h5py.File(path) as h5:  # the real layout: (N, 3, T) per sequence, shared faces (F, 3)
        assert h5["50004_punching"].shape == (seqs["50004_punching"].num_vertices, 3, 6)
        assert h5["faces"].shape == seqs["50004_punching"].faces.shape
    for key, seq in seqs.items():
        back = read_dfaust(path, key)
        np.testing.assert_array_equal(back.vertices, seq.vertices)
        np.testing.assert_array_equal(back.faces, seq.faces)


def test_dfaust_writer_refuses_different_faces(tmp_path):
    a, b = make_sequence(subdivisions=1), make_sequence(subdivisions=2)
    with pytest.raises(ValueError, match="different face list"):
        write_dfaust(tmp_path / "r.hdf5", {"a_x": a, "b_y": b})
    assert not list(tmp_path.iterdir())


def _h5(tmp_path, **datasets):
    path = tmp_path / "bad.hdf5"
    with h5py.File(path, "w") as h5:
        for k, v in datasets.items():
            h5.create_dataset(k, data=v)
    return path


@pytest.mark.parametrize(
    "case,match",
    [
        ("no_faces", "missing dataset 'faces'"),
        ("no_key", "missing dataset '50002_run'"),
        ("faces_shape", "'faces' has shape"),
        ("verts_shape", "has shape"),
        ("face_range", "face indices out of range"),
        ("nan", "NaN or infinite"),
        ("faces_float", "expected integers"),
        ("not_hdf5", "not a readable hdf5"),
    ],
)
def test_dfaust_malformed(tmp_path, case, match):
    seq = make_sequence(T=3, subdivisions=1)
    verts = np.transpose(seq.vertices, (1, 2, 0))
    faces = seq.faces.astype(np.int32)
    if case == "no_faces":
        path = _h5(tmp_path, **{"50002_run": verts})
    elif case == "no_key":
        path = _h5(tmp_path, faces=faces, **{"50002_walk": verts})
    elif case == "faces_shape":
        path = _h5(tmp_path, faces=faces[:, :2], **{"50002_run": verts})
    elif case == "verts_shape":
        path = _h5(tmp_path, faces=faces, **{"50002_run": seq.vertices})  # (T, N, 3) instead of (N, 3, T)
    elif case == "face_range":
        f = faces.copy(); f[0, 0] = seq.num_vertices + 3
        path = _h5(tmp_path, faces=f, **{"50002_run": verts})
    elif case == "nan":
        v = verts.copy(); v[0, 0, 1] = np.nan
        path = _h5(tmp_path, faces=faces, **{"50002_run": v})
    elif case == "faces_float":
        path = _h5(tmp_path, faces=faces.astype(np.float32), **{"50002_run": verts})
    elif case == "not_hdf5":
        path = tmp_path / "bad.hdf5"
        path.write_bytes(b"this is not hdf5")
    with pytest.raises(FormatError, match=match) as info:
        read_dfaust(path, "50002_run")
    assert str(path) in str(info.value)


def test_mesh_sequence_checks():
    with pytest.raises(ValueError, match="vertices"):
        MeshSequence(np.zeros((4, 3)), np.zeros((1, 3)))
    with pytest.raises(ValueError, match="faces index"):
        MeshSequence(np.zeros((2, 4, 3)), np.array([[0, 1, 4]]))
    seq = make_sequence(T=3)
    assert seq.frame(2).vertices.shape == (seq.num_vertices, 3)
    assert seq.select_frames([0, 2]).num_frames == 2


# ------------------------------------------------------------------------------------- hostile and overflowing hdf5
def test_dfaust_huge_unwritten_dataset_refused_before_reading(tmp_path):
    seq = make_sequence(T=3, subdivisions=1)
    path = tmp_path / "r.hdf5"
    with h5py.File(path, "w") as h5:
        h5.create_dataset("faces", data=seq.faces.astype(np.int32))
        h5.create_dataset("50002_huge", shape=(6890, 3, 2_000_000), dtype="f4", chunks=(6890, 3, 8))  # 154 GiB declared
        h5.create_dataset("50002_short", shape=(seq.num_vertices, 3, 30), dtype="f4", chunks=(seq.num_vertices, 3, 3))
        h5["50002_short"][:, :, :3] = 0.0  # one chunk of ten written
    start = time.perf_counter()
    with pytest.raises(FormatError, match=r"GiB, more than the limit") as info:
        read_dfaust(path, "50002_huge", max_bytes=8 * 2**30)
    assert str(path) in str(info.value)
    with pytest.raises(FormatError, match=r"only 0 chunks are written"):  # without a cap: the storage check
        read_dfaust(path, "50002_huge")
    with pytest.raises(FormatError, match=r"\(10 chunks\) but only 1"):
        read_dfaust(path, "50002_short")
    assert time.perf_counter() - start < 2.0


def test_dfaust_external_storage_and_links_outside_root_refused(tmp_path):
    seq = make_sequence(T=3, subdivisions=1)
    root = tmp_path / "data"
    root.mkdir()
    outside = tmp_path / "secret.bin"
    outside.write_bytes(np.zeros((seq.num_vertices, 3, 3), "<f4").tobytes())
    write_dfaust(tmp_path / "other.hdf5", {"50009_run": seq})
    inside_file = root / "inside.bin"
    inside_file.write_bytes(np.transpose(seq.vertices, (1, 2, 0)).astype("<f4").tobytes())
    path = root / "r.hdf5"
    with h5py.File(path, "w") as h5:
        h5.create_dataset("faces", data=seq.faces.astype(np.int32))
        h5.create_dataset("50002_ext", shape=(seq.num_vertices, 3, 3), dtype="<f4",
                          external=[(str(outside), 0, outside.stat().st_size)])
        h5["50002_link"] = h5py.ExternalLink(str(tmp_path / "other.hdf5"), "/50009_run")
        h5["50002_relative"] = h5py.ExternalLink("../other.hdf5", "/50009_run")
        h5.create_dataset("50002_ok", data=np.transpose(seq.vertices, (1, 2, 0)))
    for key, match in (("50002_ext", "external file"), ("50002_link", "external link"), ("50002_relative", "external link")):
        with pytest.raises(FormatError, match=match) as info:
            read_dfaust(path, key, root=root)
        assert str(path) in str(info.value) and "outside" in str(info.value)
    assert read_dfaust(path, "50002_ok", root=root).num_frames == 3


def test_overflowing_coordinates_say_so(tmp_path):
    seq = make_sequence(T=3, subdivisions=1)
    # .anime: finite frame 0 and finite offsets whose sum leaves float32
    v0 = seq.vertices[0].copy(); v0[0, 0] = 3e38
    offsets = np.zeros((2, seq.num_vertices, 3), np.float32); offsets[1, 0, 0] = 3e38
    path = _write(tmp_path, anime_bytes(3, seq.num_vertices, len(seq.faces), v0, seq.faces, offsets))
    with pytest.raises(FormatError, match="overflow float32"):
        read_anime(path)
    # hdf5 float64 beyond float32's range
    v = np.transpose(seq.vertices, (1, 2, 0)).astype(np.float64); v[0, 0, 0] = 1e300
    h5path = _h5(tmp_path, faces=seq.faces.astype(np.int32), **{"50002_run": v})
    with pytest.raises(FormatError, match="overflow float32"):
        read_dfaust(h5path, "50002_run")
    npz = tmp_path / "big.npz"
    np.savez(npz, vertices=np.transpose(v, (2, 0, 1)), faces=seq.faces)
    with pytest.raises(FormatError, match="overflow float32"):
        read_npz_sequence(npz)


def test_fifo_and_devices_are_refused_without_blocking(tmp_path):
    import os

    fifo = tmp_path / "pipe.anime"
    os.mkfifo(fifo)
    dev = tmp_path / "zero.anime"
    dev.symlink_to("/dev/zero")
    dangling = tmp_path / "gone.anime"
    dangling.symlink_to(tmp_path / "nowhere.anime")
    for path, kind in ((fifo, r"not a regular file \(a FIFO\)$"),
                       (dev, r"not a regular file \(a character device\) \(a symbolic link to '/dev/zero'\)"),
                       (dangling, r"cannot read: No such file or directory \(a symbolic link to '.*nowhere.anime'\)")):
        start = time.perf_counter()
        with pytest.raises(FormatError, match=kind):
            read_anime(path)
        assert time.perf_counter() - start < 1.0


# -------------------------------------------------------------------------------------------------- umask
@pytest.mark.parametrize("umask,mode", [(0o022, 0o644), (0o002, 0o664), (0o077, 0o600)])
def test_written_files_honour_the_umask(tmp_path, umask, mode):
    import os

    old = os.umask(umask)
    try:
        write_anime(tmp_path / "a.anime", make_sequence(T=2))
        write_npz_sequence(tmp_path / "a.npz", make_sequence(T=2))
        with atomic_path(tmp_path / "x.txt") as tmp:
            tmp.write_text("x")
    finally:
        os.umask(old)
    for name in ("a.anime", "a.npz", "x.txt"):
        assert (tmp_path / name).stat().st_mode & 0o777 == mode, name


# ------------------------------------------------------------------------------------------ custom data formats
def test_npz_sequence_round_trip(tmp_path):
    seq = make_sequence(T=4)
    write_npz_sequence(tmp_path / "s" / "bear_walk.npz", seq)
    back = read_npz_sequence(tmp_path / "s" / "bear_walk.npz")
    np.testing.assert_array_equal(back.vertices, seq.vertices)
    np.testing.assert_array_equal(back.faces, seq.faces)
    # a user's own float64 / int32 arrays read the same
    np.savez(tmp_path / "mine.npz", vertices=seq.vertices.astype(np.float64), faces=seq.faces.astype(np.int32))
    np.testing.assert_array_equal(read_npz_sequence(tmp_path / "mine.npz").vertices, seq.vertices)


@pytest.mark.parametrize("file_type", ["obj", "ply"])
def test_mesh_folder_round_trip(tmp_path, file_type):
    seq = make_sequence(T=12)
    paths = write_mesh_folder(tmp_path / "bear_walk", seq, file_type=file_type)
    assert [p.name for p in paths][:3] == [f"0000.{file_type}", f"0001.{file_type}", f"0002.{file_type}"]
    back = read_mesh_folder(tmp_path / "bear_walk")
    np.testing.assert_array_equal(back.vertices, seq.vertices)  # exact: OBJ writes 9 significant digits
    np.testing.assert_array_equal(back.faces, seq.faces)


def test_mesh_folder_natural_order_and_polygons(tmp_path):
    folder = tmp_path / "quad_move"
    folder.mkdir()
    for t in (1, 2, 10):  # "10" sorts after "2"
        (folder / f"frame_{t}.obj").write_text(
            f"# a quad\nv 0 0 {t}\nv 1 0 {t}\nv 1 1 {t}\nv 0 1 {t}\nvt 0 0\nf 1/1 2/1 3/1 4/1\n")
    seq = read_mesh_folder(folder)
    np.testing.assert_array_equal(seq.vertices[:, 0, 2], [1, 2, 10])
    np.testing.assert_array_equal(seq.faces, [[0, 1, 2], [0, 2, 3]])


def _mesh_folder(tmp_path, case):
    seq = make_sequence(T=3, subdivisions=1)
    folder = tmp_path / "s"
    write_mesh_folder(folder, seq)
    if case == "faces_differ":
        other = make_sequence(T=1, subdivisions=1)
        text = (folder / "0002.obj").read_text().splitlines()
        faces = [l for l in text if l.startswith("f")]
        faces[0], faces[1] = faces[1], faces[0]
        (folder / "0002.obj").write_text("\n".join([l for l in text if l.startswith("v")] + faces))
    elif case == "vertex_count":
        lines = (folder / "0001.obj").read_text().splitlines()
        (folder / "0001.obj").write_text("\n".join(lines + ["v 0 0 0"]))
    elif case == "mixed":
        write_mesh_folder(tmp_path / "p", seq, file_type="ply")
        (tmp_path / "p" / "0000.ply").rename(folder / "0003.ply")
    elif case == "bad_line":
        (folder / "0001.obj").write_text("v 0 0 zero\n")
    elif case == "empty":
        for p in folder.iterdir():
            p.unlink()
    elif case == "bad_index":
        lines = (folder / "0000.obj").read_text().splitlines()
        (folder / "0000.obj").write_text("\n".join(lines + [f"f 1 2 {seq.num_vertices + 5}"]))
    elif case == "bad_ply":
        for p in folder.iterdir():
            p.unlink()
        (folder / "0000.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99\nend_header\n")
    return folder


@pytest.mark.parametrize("case,match", [
    ("faces_differ", "different face list"), ("vertex_count", "same vertices"), ("mixed", "mixes frame formats"),
    ("bad_line", "line 1"), ("empty", "no .obj or .ply"), ("bad_index", "face indices out of range"),
    ("bad_ply", "not a readable PLY|vertices and 0 faces"),
])
def test_mesh_folder_malformed(tmp_path, case, match):
    folder = _mesh_folder(tmp_path, case)
    with pytest.raises(FormatError, match=match) as info:
        read_mesh_folder(folder)
    assert str(folder) in str(info.value)


@pytest.mark.parametrize("case,match", [
    ("no_faces", "missing array 'faces'"), ("shape", r"'vertices' has shape \(3, 7\)"), ("objects", "dtype object"),
    ("face_range", "face indices out of range"), ("nan", "NaN or infinite"), ("not_zip", "not a readable .npz"),
    ("faces_float", "expected integers"), ("huge", "more than the limit"),
])
def test_npz_sequence_malformed(tmp_path, case, match):
    seq = make_sequence(T=3, subdivisions=1)
    path = tmp_path / "bad.npz"
    v, f = seq.vertices, seq.faces
    if case == "no_faces":
        np.savez(path, vertices=v)
    elif case == "shape":
        np.savez(path, vertices=np.zeros((3, 7)), faces=f)
    elif case == "objects":
        np.savez(path, vertices=np.array([object()] * 3, dtype=object).reshape(1, 1, 3), faces=f)
    elif case == "face_range":
        np.savez(path, vertices=v, faces=f + seq.num_vertices)
    elif case == "nan":
        v = v.copy(); v[1, 2, 0] = np.nan
        np.savez(path, vertices=v, faces=f)
    elif case == "not_zip":
        path.write_bytes(b"PK\x03\x04 not really")
    elif case == "faces_float":
        np.savez(path, vertices=v, faces=f.astype(np.float32))
    elif case == "huge":
        np.savez(path, vertices=v, faces=f)
    with pytest.raises(FormatError, match=match) as info:
        read_npz_sequence(path, max_bytes=1000 if case == "huge" else None)
    assert str(path) in str(info.value)


def test_dfaust_virtual_dataset_outside_root_refused(tmp_path):
    seq = make_sequence(T=3, subdivisions=1)
    write_dfaust(tmp_path / "outside.hdf5", {"50009_run": seq})
    root = tmp_path / "data"
    root.mkdir()
    shape = (seq.num_vertices, 3, 3)
    layout = h5py.VirtualLayout(shape=shape, dtype="f4")
    layout[:] = h5py.VirtualSource(str(tmp_path / "outside.hdf5"), "50009_run", shape=shape)
    with h5py.File(root / "r.hdf5", "w") as h5:
        h5.create_dataset("faces", data=seq.faces.astype(np.int32))
        h5.create_virtual_dataset("50002_virtual", layout)
    with pytest.raises(FormatError, match="is virtual, mapped from .*outside"):
        read_dfaust(root / "r.hdf5", "50002_virtual", root=root)
    # the same mapping inside root reads
    assert read_dfaust(root / "r.hdf5", "50002_virtual", root=tmp_path).num_frames == 3
