"""The pieces of benchmarks/stage1_quality.py that decide what a number means: the budget's clock, the items, the
in-memory identity split; the screen's bottleneck bypass; what a surface offset costs in IoU."""

from __future__ import annotations

import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from conftest import load_script

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "stage1_quality.py"


@pytest.fixture(scope="module")
def bench():
    return load_script(SCRIPT)


def test_budget_stops_on_cpu_time_per_thread(bench):
    budget = bench.Budget(0.05, "cpu")
    trainer = SimpleNamespace(should_stop=False)
    budget.on_train_start(trainer, None)
    time.sleep(0.2)  # wall time passes, CPU time does not
    budget.on_train_batch_end(trainer, None, None, None, 0)
    assert not trainer.should_stop
    t0 = time.process_time()
    while time.process_time() - t0 < 0.06 * torch.get_num_threads():
        pass
    budget.on_train_batch_end(trainer, None, None, None, 1)
    assert trainer.should_stop
    with pytest.raises(ValueError, match="clock"):
        bench.Budget(1, "gpu")


def test_pick_items(bench):
    split = list(range(29))
    assert bench.pick_items(split, 4, "first") == [0, 1, 2, 3]
    assert bench.pick_items(split, 4, "spread") == [0, 9, 19, 28]
    assert bench.pick_items(split[:2], 5, "spread") == [0, 1]


def test_identity_split_keeps_identities_apart(bench, tmp_path):
    from omegaconf import OmegaConf

    from conftest import dataset_config, moving_shape
    from fourd.data.formats import write_anime

    for i, kind in enumerate(["sphere", "box", "ring", "sphere"]):  # 4 identities, 2 motions each
        for m in range(2):
            name = f"{kind}{i}_move{m}"
            write_anime(tmp_path / "raw" / "animals" / name / f"{name}.anime", moving_shape(kind, 16, 2 * i + m))
    split = {"train": 0.5, "val": 0.25, "test": 0.25, "seed": 0, "group_by": "sequence"}
    data = dataset_config("t", "anime", tmp_path / "raw", tmp_path / "cache")
    cfg = OmegaConf.create({"dataset": dict(data, split=split)})
    dm = bench.datamodule(cfg, "identity", 0)
    assert (tmp_path / "cache" / "split.json").read_text().count('"group_by": "sequence"') == 1  # the file stays
    seen = {}
    for part in ("train", "val", "test"):
        for name in dm.dataset(part).names:
            seen.setdefault(name.split("_")[0], set()).add(part)
    assert len(seen) == 4 and all(len(parts) == 1 for parts in seen.values()), seen
    assert sum(len(dm.dataset(p)) for p in ("train", "val", "test")) == 8


SCREEN = Path(__file__).resolve().parents[1] / "benchmarks" / "stage1_screen.py"


class _Items:
    """A stand-in split: items with a sphere of radius 0.2 (mesh and SDF samples) at frame 0."""

    def __init__(self, n=3):
        import numpy as np
        import trimesh

        sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.2)
        rng = np.random.default_rng(0)
        uniform = rng.uniform(-0.5, 0.5, size=(40, 3))
        surface = sphere.sample(60) * 1.01
        pts = np.concatenate([uniform, surface]).astype(np.float32)
        self.items = [{"mesh_vertices": np.asarray(sphere.vertices, np.float32)[None].repeat(2, 0),
                       "faces": np.asarray(sphere.faces), "vertex_indices": np.arange(50),
                       "sdf_points": pts[None], "sdf_values": (np.linalg.norm(pts, axis=1) - 0.2)[None],
                       "times": np.array([0.0, 1.0], np.float32)} for _ in range(n)]

    def __len__(self):
        return len(self.items)

    def get_arrays(self, i):
        return self.items[i]


def test_screen_sdf_batches_draw_the_asked_share_of_uniform_points():
    screen = load_script(SCREEN)
    cfg = SimpleNamespace(dataset=SimpleNamespace(preprocess=SimpleNamespace(num_uniform=40), batch_size=2,
                                                  sdf_points_per_item=20))
    items = _Items()
    batch = next(screen.sdf_batches(items, cfg, 0.25, torch.Generator().manual_seed(0)))
    assert batch["vertices"].shape == (2, 1, 50, 3) and batch["sdf_points"].shape == (2, 20, 3)
    uniform = torch.as_tensor(items.items[0]["sdf_points"][0, :40])
    is_uniform = (batch["sdf_points"][..., None, :] == uniform).all(-1).any(-1)  # (2, 20)
    assert is_uniform.sum(1).tolist() == [5, 5]
    torch.testing.assert_close(batch["sdf_values"], batch["sdf_points"].norm(dim=-1) - 0.2)


def test_screen_field_iou_of_the_true_field_is_one_and_of_an_empty_field_zero():
    screen = load_script(SCREEN)

    class Field(torch.nn.Module):
        def __init__(self, radius):
            super().__init__()
            self.radius = radius

        def encode(self, v):
            return torch.zeros(1, 1)

        def sdf_from_latent(self, latent, q):
            return q.norm(dim=-1) - self.radius

    items = _Items(2)
    assert screen.field_iou(Field(0.2), items, [0, 1], 20_000) == pytest.approx([1.0, 1.0], abs=0.03)
    assert screen.field_iou(Field(-1.0), items, [0], 2_000) == [0.0]


def test_screen_bypass_bottleneck_reads_the_encoder_planes():
    from fourd.nn.shape import SDFNet

    screen = load_script(SCREEN)
    net = SDFNet(latent_dim=8, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=2,
                 encoder_unet=False, ae_channels=[8], decoder_layers=2, decoder_hidden=16)
    net.autoencoder = screen.PlanesPassThrough()
    assert not any(name.startswith("autoencoder") for name, _ in net.named_parameters())
    v, q = torch.rand(2, 30, 3) - 0.5, torch.rand(2, 7, 3) - 0.5
    torch.testing.assert_close(net(v, q)["sdf"], net.sdf(net.encoder(v), q))
    torch.testing.assert_close(net.sdf_from_latent(net.encode(v), q), net.sdf(net.encoder(v), q))


IOU_OFFSET = Path(__file__).resolve().parents[1] / "benchmarks" / "iou_offset.py"


def test_iou_offset_of_a_sphere_is_the_ratio_of_the_balls():
    import trimesh

    bench = load_script(IOU_OFFSET)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.2)
    v, f = np.asarray(sphere.vertices), np.asarray(sphere.faces)
    p = np.array([[0.0, 0.0, 0.23], [0.0, 0.26, 0.0], [0.12, 0.0, 0.0], [0.0, 0.0, 0.0]])
    assert bench.inside_offset(v, f, 0.05)(p).tolist() == [True, False, True, True]
    assert bench.inside_offset(v, f, -0.05)(p).tolist() == [False, False, True, True]
    (grown, shrunk), = bench.offset_ious(v, f, [0.05], 40_000).values()
    assert grown == pytest.approx((0.2 / 0.25) ** 3, abs=0.02)
    assert shrunk == pytest.approx((0.15 / 0.2) ** 3, abs=0.02)
