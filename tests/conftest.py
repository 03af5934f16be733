"""Shared fixtures: small raw datasets in both real formats, tiny dataset configs, Hydra composition."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from fourd.data.formats import MeshSequence, write_anime, write_dfaust, write_mesh_folder, write_npz_sequence

CONF_DIR = str(Path(__file__).resolve().parents[1] / "conf")

#: the tiny sizes are stated once, in the smoke group (conf/smoke/: smoke=tiny); the tests read them from there
SMOKE_DIR = Path(__file__).resolve().parents[1] / "conf" / "smoke"


def _smoke_node(file: str, *keys: str) -> dict:
    import yaml

    node = yaml.safe_load((SMOKE_DIR / file).read_text())
    for key in keys:
        node = node[key]
    return node


def _override_value(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(map(_override_value, value)) + "]"
    return str(value)


def smoke_overrides(file: str, *keys: str, leave_out=()) -> list:
    """``<keys>.<name>=<value>`` overrides of the plain values of one section of a conf/smoke/ file."""
    prefix = ".".join(keys)
    return [f"{prefix}.{k}={_override_value(v)}" for k, v in _smoke_node(file, *keys).items()
            if not isinstance(v, dict) and k not in leave_out]


TINY_PREPROCESS = dict(_smoke_node("common/tiny_common.yaml", "dataset", "preprocess"))


def moving_shape(kind: str, T: int, seed: int) -> MeshSequence:
    """A closed mesh that translates, spins and breathes over T frames."""
    rng = np.random.default_rng(seed)
    if kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.3 + 0.1 * rng.random())
    elif kind == "box":
        mesh = trimesh.creation.box(extents=rng.uniform(0.2, 0.6, 3)).subdivide().subdivide()
    else:
        mesh = trimesh.creation.annulus(r_min=0.1, r_max=0.3, height=0.2)
    v0 = np.asarray(mesh.vertices, np.float64)
    frames = []
    for t in np.linspace(0, 1, T):
        a = 0.8 * t
        rot = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
        frames.append((v0 * (1 + 0.1 * np.sin(4 * t))) @ rot.T + np.array([t, 0.2 * t, 0]))
    return MeshSequence(np.stack(frames).astype(np.float32), np.asarray(mesh.faces))


def write_anime_dataset(root: Path, count: int = 8, T: int = 20) -> Path:
    kinds = ["sphere", "box", "ring"]
    for i in range(count):
        name = f"{kinds[i % 3]}{i // 3:02d}_move{i % 2}"
        write_anime(root / "animals" / name / f"{name}.anime", moving_shape(kinds[i % 3], T + i, i))
    return root


def write_dfaust_dataset(root: Path, subjects=(50002, 50004, 50007), motions=("walk", "jump"), T: int = 40) -> Path:
    seqs = {}
    for s, subject in enumerate(subjects):
        for m, motion in enumerate(motions):
            seqs[f"{subject}_{motion}"] = moving_shape("sphere", T, 0)  # one face list, as in D-FAUST
            seqs[f"{subject}_{motion}"].vertices *= 1 + 0.05 * (s + m)
    write_dfaust(root / "registrations.hdf5", seqs)
    return root


def write_npz_dataset(root: Path, count: int = 6, T: int = 20) -> Path:
    kinds = ["sphere", "box", "ring"]
    for i in range(count):
        write_npz_sequence(root / f"{kinds[i % 3]}{i:02d}_move.npz", moving_shape(kinds[i % 3], T + i, i))
    return root


def write_mesh_folder_dataset(root: Path, count: int = 6, T: int = 18) -> Path:
    kinds = ["sphere", "box", "ring"]
    for i in range(count):
        write_mesh_folder(root / f"{kinds[i % 3]}{i:02d}_move", moving_shape(kinds[i % 3], T + i, i),
                          file_type="obj" if i % 2 == 0 else "ply")
    return root


def preprocess_cli(args, cwd_run: Path, timeout: float = 180):
    """``python -m fourd.pipeline.preprocess <args>`` in a subprocess (the user's path), run folder under ``cwd_run``."""
    import os
    import subprocess
    import sys

    cmd = [sys.executable, "-m", "fourd.pipeline.preprocess", *map(str, args), "preview_sequences=0",
           f"hydra.run.dir={cwd_run}"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "0"}
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout, env=env)


def tiny_preprocess_overrides(**extra) -> list:
    return [f"dataset.preprocess.{k}={v}" for k, v in dict(TINY_PREPROCESS, **extra).items()] + [
        "dataset.preprocess_workers=1"]


REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def npz_dir(tmp_path_factory) -> Path:
    return write_npz_dataset(tmp_path_factory.mktemp("npz"))


@pytest.fixture(scope="session")
def mesh_folder_dir(tmp_path_factory) -> Path:
    return write_mesh_folder_dataset(tmp_path_factory.mktemp("meshes"))


def load_script(path):
    """A script outside the package (benchmarks/, docs/) imported as a module, for testing its functions."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(Path(path).stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def anime_dir(tmp_path_factory) -> Path:
    return write_anime_dataset(tmp_path_factory.mktemp("anime"))


@pytest.fixture(scope="session")
def dfaust_dir(tmp_path_factory) -> Path:
    return write_dfaust_dataset(tmp_path_factory.mktemp("dfaust"))


def dataset_config(name: str, fmt: str, data_dir, cache_dir, **preprocess) -> dict:
    pre = dict(TINY_PREPROCESS, **preprocess)
    if fmt == "dfaust":
        pre = dict(dict(num_frames=17, frame_sampling="window", window_stride=17), **pre)
    return dict(
        name=name, format=fmt, data_dir=str(data_dir), cache_dir=str(cache_dir), preprocess=pre,
        preprocess_workers=1, batch_size=2, sdf_points_per_item=512, occupancy_points_per_item=256,
    )


@pytest.fixture
def compose():
    """compose(config_name, overrides) -> DictConfig through Hydra's compose API (the command-line code path)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    import fourd.config  # noqa: F401

    def _compose(config_name: str, overrides=()):
        with initialize_config_dir(CONF_DIR, version_base="1.3"):
            return hydra_compose(config_name, overrides=list(overrides))

    return _compose


# ------------------------------------------------------------------------------------------ trained tiny stages
# the smoke group's network sizes (conf/smoke/model/, conf/smoke/motion/); the tests draw their pictures at every
# validation (every_n_epochs=1), the smoke run at its first only
TINY_SDF = smoke_overrides("model/tiny_sdf.yaml", "model", "net") + [
    "callbacks.sdf_meshes.resolution=16", "callbacks.sdf_meshes.every_n_epochs=1",
    "callbacks.sdf_meshes.chamfer_points=500"]
_TINY_RIG = smoke_overrides("model/tiny_deformation.yaml", "model", "net")
TINY_DEFORMATION = _TINY_RIG + smoke_overrides("motion/tiny_learned.yaml", "model", "net", "motion") + [
    "callbacks.deformation_pictures.every_n_epochs=1"]
#: the closed-form keyframe code at tiny size, in place of the learned code's settings of TINY_DEFORMATION
TINY_KEYFRAMES = _TINY_RIG + ["motion=keyframes"] + smoke_overrides("motion/tiny_keyframes.yaml", "model", "net",
                                                                    "motion") + [
    "callbacks.deformation_pictures.every_n_epochs=1"]
TINY_DIFFUSION = (smoke_overrides("model/tiny_diffusion.yaml", "model", "prior")
                  + smoke_overrides("model/tiny_diffusion.yaml", "model", "condition_encoder")
                  + smoke_overrides("model/tiny_diffusion.yaml", "model", "sampler")
                  + ["callbacks.diffusion_samples.every_n_epochs=1", "callbacks.diffusion_samples.resolution=16"])


def tiny_train_overrides(data_dir, cache_dir, output_dir, dataset="deformingthings4d") -> list:
    """Overrides that train any stage in seconds on a small raw dataset (tests only)."""
    return [f"dataset={dataset}", f"dataset.data_dir={data_dir}", f"dataset.cache_dir={cache_dir}",
            "dataset.preprocess_workers=1", "dataset.num_workers=0", "dataset.batch_size=2",
            "dataset.sdf_points_per_item=256", "dataset.occupancy_points_per_item=256", f"output_dir={output_dir}",
            "trainer.max_epochs=1", "trainer.progress_bar=false", "trainer.log_every_n_steps=1"] + \
        [f"dataset.preprocess.{k}={v}" for k, v in TINY_PREPROCESS.items()]


@pytest.fixture(scope="session")
def tiny_checkpoints(tmp_path_factory, anime_dir):
    """Stage-1 (SDF, deformation) and stage-2 (unconditional and point-cloud-conditional diffusion) checkpoints,
    each trained for one epoch at tiny sizes on the small .anime dataset. Returns a dict of paths and the
    overrides used, so tests can compose matching configs."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    import fourd.config  # noqa: F401
    from fourd.pipeline.training import train

    root = tmp_path_factory.mktemp("stages")
    base = tiny_train_overrides(anime_dir, root / "cache", root / "outputs")
    out = {"base": base, "root": root}
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        out["sdf"] = train(hydra_compose("train", base + ["model=sdf"] + TINY_SDF), root / "sdf")["last"]
        out["deformation"] = train(hydra_compose("train", base + ["model=deformation"] + TINY_DEFORMATION),
                                   root / "deformation")["last"]
        stage1 = [f"model.stage1.sdf={out['sdf']}", f"model.stage1.deformation={out['deformation']}"]
        out["diffusion"] = train(hydra_compose("train", base + ["model=diffusion"] + TINY_DIFFUSION + stage1),
                                 root / "diffusion")["last"]
        out["diffusion_conditional"] = train(
            hydra_compose("train", base + ["model=diffusion", "task=pointcloud_conditional"] + TINY_DIFFUSION + stage1),
            root / "diffusion_conditional")["last"]
    return out
