"""FourDDataModule yields the documented keys and shapes for every dataset x task, through the Hydra configs."""

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import TINY_PREPROCESS
from fourd.data.datamodule import FourDDataModule

DATASETS = ["synthetic", "synthetic_humans", "deformingthings4d", "dfaust", "npz", "mesh_folder"]
TASKS = ["unconditional", "pointcloud_conditional", "completion"]


@pytest.fixture(scope="module")
def synthetic_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("synthetic")


def overrides_for(dataset, tmp, anime_dir, dfaust_dir, synthetic_dir, npz_dir=None, mesh_folder_dir=None):
    data_dir = {"deformingthings4d": anime_dir, "dfaust": dfaust_dir, "npz": npz_dir,
                "mesh_folder": mesh_folder_dir}.get(dataset, synthetic_dir)
    over = [f"dataset={dataset}", f"dataset.data_dir={data_dir}", f"dataset.cache_dir={tmp / dataset}",
            "dataset.batch_size=2", "dataset.num_workers=0", "dataset.preprocess_workers=1",
            "dataset.sdf_points_per_item=300", "dataset.occupancy_points_per_item=200"]
    over += [f"dataset.preprocess.{k}={v}" for k, v in TINY_PREPROCESS.items()]
    if dataset.startswith("synthetic"):
        over += ["dataset.generate.preset=tiny"]
    if dataset == "synthetic":  # the tiny preset's animals have 8 to 12 frames
        over += ["dataset.preprocess.num_frames=8"]
    return over


@pytest.mark.parametrize("dataset", DATASETS)
def test_batches_for_every_dataset_and_task(compose, tmp_path_factory, anime_dir, dfaust_dir, synthetic_dir, npz_dir,
                                           mesh_folder_dir, dataset):
    tmp = tmp_path_factory.mktemp("cache")
    for task in TASKS:
        cfg = compose("train", overrides_for(dataset, tmp, anime_dir, dfaust_dir, synthetic_dir, npz_dir,
                                             mesh_folder_dir) + [f"task={task}"])
        dm = FourDDataModule(cfg.dataset, progress=False)
        dm.prepare_data()
        dm.setup("fit")
        sizes = {k: len(dm.dataset(k)) for k in ("train", "val", "test")}
        assert sizes["train"] > 0 and sizes["val"] > 0 and sizes["test"] > 0, sizes
        batch = next(iter(dm.train_dataloader()))
        T = cfg.dataset.preprocess.num_frames
        B = 2
        expected = {
            "sdf_points": (B, 300, 3),
            "sdf_values": (B, 300),
            "vertices": (B, T, TINY_PREPROCESS["num_vertices"], 3),
            "times": (B, T),
            "condition_points": (B, TINY_PREPROCESS["num_condition_points"], 3),
            "input_points": (B, T, TINY_PREPROCESS["num_input_points"], 3),
            "occupancy_points": (B, T, 200, 3),
            "occupancy": (B, T, 200),
        }
        for key, shape in expected.items():
            assert tuple(batch[key].shape) == shape, (dataset, task, key, tuple(batch[key].shape))
            assert batch[key].dtype == torch.float32
        assert batch["index"].shape == (B,) and len(batch["name"]) == B
        assert torch.all(batch["times"][:, 0] == 0) and torch.allclose(batch["times"][:, -1], torch.ones(B))
        assert batch["vertices"].abs().max() <= 0.5
        mesh = dm.dataset("train").get_mesh(int(batch["index"][0]))
        assert mesh.num_frames == T and mesh.faces.shape[1] == 3


def test_train_draws_change_val_draws_fixed(compose, tmp_path, anime_dir, dfaust_dir, synthetic_dir):
    cfg = compose("preprocess", overrides_for("deformingthings4d", tmp_path, anime_dir, dfaust_dir, synthetic_dir))
    dm = FourDDataModule(cfg.dataset, progress=False)
    dm.setup()
    train, val = dm.dataset("train"), dm.dataset("val")
    assert not torch.equal(train[0]["sdf_points"], train[0]["sdf_points"])
    assert torch.equal(val[0]["sdf_points"], val[0]["sdf_points"])
    # SDF subsets are consistent pairs of points and values
    full = train.get_arrays(0)
    item = train[0]
    lookup = {tuple(p): v for p, v in zip(full["sdf_points"][0].tolist(), full["sdf_values"][0].tolist())}
    for p, v in zip(item["sdf_points"].tolist()[:50], item["sdf_values"].tolist()[:50]):
        assert lookup[tuple(p)] == pytest.approx(v)
    # vertices are the sampled vertex indices of the full mesh
    np.testing.assert_array_equal(item["vertices"].numpy(), full["mesh_vertices"][:, full["vertex_indices"]])


def test_typo_in_dataset_key_is_an_error(compose):
    from hydra.errors import ConfigCompositionException

    for root, typo in (("preprocess", "dataset.batchsize=3"), ("preprocess", "dataset.preprocess.num_frame=3"),
                       ("train", "task.conditon=none")):
        with pytest.raises(ConfigCompositionException, match=typo.split("=")[0]):
            compose(root, [typo])
    with pytest.raises(ConfigCompositionException, match="task"):  # preprocessing is the same for every task
        compose("preprocess", ["task=completion"])


def test_training_meets_a_damaged_item_and_names_the_file(compose, tmp_path, anime_dir, dfaust_dir, synthetic_dir):
    from fourd.data.formats import FormatError

    cfg = compose("preprocess", overrides_for("deformingthings4d", tmp_path, anime_dir, dfaust_dir, synthetic_dir)
                  + ["dataset.num_workers=1"])
    dm = FourDDataModule(cfg.dataset, progress=False)
    dm.setup("fit")
    train = dm.dataset("train")
    path = train.path(0)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(path, **dict(arrays, vertex_indices=arrays["vertex_indices"][:7]))  # after the run's own checks
    with pytest.raises(Exception, match="damaged cache item") as info:  # raised in a DataLoader worker, re-raised here
        for _ in dm.train_dataloader():
            pass
    assert str(path) in str(info.value) and "vertex_indices" in str(info.value)
    path.write_bytes(b"PK\x03\x04")
    with pytest.raises(FormatError, match="damaged cache item") as info:
        train[0]
    assert str(path) in str(info.value)


def test_split_lists_are_honoured(compose, tmp_path, dfaust_dir, anime_dir, synthetic_dir):
    """Occupancy Flow / CaDeX style lists: sequence names or whole subjects per line; the rest is left out."""
    from fourd.config import ConfigError

    lists = tmp_path / "lists"
    lists.mkdir()
    (lists / "train.lst").write_text("50002_walk\n50002_jump\n50004_walk\n")
    (lists / "val.lst").write_text("# a comment\n50004_jump\n")
    (lists / "test.lst").write_text("50007\n50099_unknown\n")  # a subject, and a name not in the data
    over = overrides_for("dfaust", tmp_path, anime_dir, dfaust_dir, synthetic_dir) + [f"dataset.split.lists={lists}"]
    dm = FourDDataModule(compose("preprocess", over).dataset, progress=False)
    dm.setup()
    seqs = {part: sorted({n.split("__")[0] for n in dm.dataset(part).names}) for part in ("train", "val", "test")}
    assert seqs == {"train": ["50002_jump", "50002_walk", "50004_walk"], "val": ["50004_jump"],
                    "test": ["50007_jump", "50007_walk"]}
    assert dm.dataset("test").names[0] == "50007_jump__00000"  # 17-frame windows of the listed sequences
    (lists / "val.lst").unlink()
    with pytest.raises(ConfigError, match="dataset.split.lists=.*has no val.lst"):
        dm2 = FourDDataModule(compose("preprocess", over).dataset, progress=False)
        dm2.setup()
    # without lists: the seeded split by subject
    dm3 = FourDDataModule(compose("preprocess", overrides_for("dfaust", tmp_path / "s", anime_dir, dfaust_dir,
                                                              synthetic_dir)).dataset, progress=False)
    dm3.setup()
    subjects = [{n[:5] for n in dm3.dataset(p).names} for p in ("train", "val", "test")]
    assert all(subjects) and not (subjects[0] & subjects[2])


def test_in_memory_items_match_the_files_and_read_each_file_once(compose, tmp_path, anime_dir, dfaust_dir,
                                                                 synthetic_dir, monkeypatch):
    import fourd.data.datamodule as dmod

    over = overrides_for("deformingthings4d", tmp_path, anime_dir, dfaust_dir, synthetic_dir)
    plain = FourDDataModule(compose("preprocess", over).dataset, progress=False)
    kept = FourDDataModule(compose("preprocess", over + ["dataset.in_memory=true"]).dataset, progress=False)
    reads = []
    real = dmod.load_item
    monkeypatch.setattr(dmod, "load_item", lambda path, *a, **k: reads.append(path) or real(path, *a, **k))
    a, b = plain.dataset("val"), kept.dataset("val")  # val draws are fixed: the same item twice is the same
    assert not a.in_memory and b.in_memory
    for _ in range(3):
        x, y = a[0], b[0]
        for key in ("sdf_points", "sdf_values", "vertices", "times", "occupancy_points", "occupancy"):
            assert torch.equal(x[key], y[key]), key
    assert sum(p == b.path(0) for p in reads) == 3 + 1  # the plain dataset three times, the kept one once
    full = b.get_arrays(0)
    assert full is not b.get_arrays(0) and set(full) == set(a.get_arrays(0))


def test_training_items_of_some_keys_equal_those_of_every_key(compose, tmp_path, anime_dir, dfaust_dir,
                                                              synthetic_dir):
    """``train_keys`` (a system's `train_batch_keys`): the training items carry only those keys (with index and
    name), each equal to the full item's under the same draw; validation items keep every key."""
    from fourd.data.datamodule import KEYS

    over = overrides_for("deformingthings4d", tmp_path, anime_dir, dfaust_dir, synthetic_dir)
    full = FourDDataModule(compose("preprocess", over).dataset, progress=False)
    for keys in (("vertices", "sdf_points", "sdf_values"), ("vertices", "times"), ("occupancy", "input_points")):
        some = FourDDataModule(compose("preprocess", over).dataset, progress=False, train_keys=keys)
        torch.manual_seed(3)
        x = full.dataset("train")[1]
        torch.manual_seed(3)
        y = some.dataset("train")[1]
        assert set(y) == set(keys) | {"index", "name"}, keys
        for key in keys:
            assert torch.equal(x[key], y[key]), (keys, key)
        assert set(KEYS) <= set(some.dataset("val")[0])
    torch.manual_seed(3)
    bare = FourDDataModule(compose("preprocess", over).dataset, progress=False, train_keys=()).dataset("train")[1]
    assert set(bare) == {"index", "name"}
    with pytest.raises(ValueError, match="train_keys.*'sdf'"):
        FourDDataModule(compose("preprocess", over).dataset, progress=False, train_keys=("sdf",))


def test_each_system_trains_on_the_keys_it_names(compose, tmp_path, anime_dir, dfaust_dir, synthetic_dir):
    """A training step of the SDF and the deformation systems on a batch of only their `train_batch_keys` runs."""
    from fourd.pipeline.training import build_datamodule, build_module

    base = overrides_for("deformingthings4d", tmp_path, anime_dir, dfaust_dir, synthetic_dir) + ["smoke=tiny"]
    for model, keys in (("sdf", {"vertices", "sdf_points", "sdf_values"}), ("deformation", {"vertices", "times"})):
        cfg = compose("train", base + [f"model={model}"])
        module = build_module(cfg)
        dm = build_datamodule(cfg, module)
        batch = next(iter(dm.train_dataloader()))
        assert set(batch) == keys | {"index", "name"}, model
        parts = module.losses(batch)
        parts = parts[0] if isinstance(parts, tuple) else parts  # the deformation's: (parts, its outputs)
        assert torch.isfinite(parts["loss"]), model


def test_preprocessing_workers_that_cannot_start_are_an_error_not_a_hang(compose, tmp_path, anime_dir, dfaust_dir,
                                                                         synthetic_dir):
    """A script read from stdin cannot be imported again by a spawned worker, so every worker dies at start-up: the
    run stops with one error naming dataset.preprocess_workers (a multiprocessing.Pool would start new workers for
    ever), and the same run with one worker preprocesses."""
    import json
    import subprocess
    import sys

    over = overrides_for("deformingthings4d", tmp_path, anime_dir, dfaust_dir, synthetic_dir)
    script = (
        "import json, sys\n"
        "from hydra import compose, initialize_config_dir\n"
        "from fourd.data.preprocess import preprocess_dataset\n"
        f"over = json.loads({json.dumps(json.dumps(over))})\n"
        "with initialize_config_dir(sys.argv[1], version_base='1.3'):\n"
        "    cfg = compose('preprocess', over + sys.argv[2:])\n"
        "preprocess_dataset(cfg.dataset, progress=False)\n"
    )
    conf = str(Path(__file__).resolve().parents[1] / "conf")
    run = subprocess.run([sys.executable, "-", conf, "dataset.preprocess_workers=2"], input=script, text=True,
                         capture_output=True, timeout=300)
    assert run.returncode != 0 and "dataset.preprocess_workers=2" in run.stderr, run.stderr[-2000:]
    assert "preprocessing worker process died" in run.stderr
    run = subprocess.run([sys.executable, "-", conf, "dataset.preprocess_workers=1"], input=script, text=True,
                         capture_output=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
