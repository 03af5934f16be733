"""Both dataset formats round-trip, and every malformed file raises FormatError naming the file."""

import struct
import time

import h5py
import numpy as np
import pytest
import trimesh

from fourd.data.formats import FormatError, MeshSequence, list_dfaust, read_anime, read_dfaust, write_anime, write_dfaust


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
