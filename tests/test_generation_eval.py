"""Generation evaluation (paper Table 1): evaluate_generation with controlled samplers, and command=generation_metrics."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import dataset_config
from fourd.data.datamodule import FourDDataModule
from fourd.eval.generation import evaluate_generation, load_scored_points, reference_frames
from fourd.eval.metrics import generation_metrics
from fourd.systems.base import BaseModule
from fourd.systems.diffusion import LatentDiffusionModule

OPTS = dict(num_points=64, resolution=16, progress=False, device="cpu")


class ReplayModule(LatentDiffusionModule):
    """A LatentDiffusionModule whose 'latent' i decodes to the sequence ``sequences[i % len]`` itself.

    ``fail``: indices that decode no surface (ValueError, as ``Stage1.decode`` raises); ``crash_at``: an index at which
    decode raises RuntimeError (a simulated crash). ``decoded`` records the decoded indices.
    """

    def __init__(self, sequences, *, fail=(), crash_at=None, transform=None):
        BaseModule.__init__(self, optimizer=torch.optim.Adam)
        self.sequences = sequences
        self.fail = set(fail)
        self.crash_at = crash_at
        self.transform = transform
        self.condition_encoder = None
        self.decoded = []

    def sample(self, num, *, condition_points=None, seed=0, sampler=None):
        return torch.arange(num, dtype=torch.float32)[:, None]  # z (num, 1): the index (one batch)

    def decode(self, z, num_frames=16, *, resolution=128, **kwargs):
        i = int(z[0])
        if i == self.crash_at:
            raise RuntimeError("simulated crash")
        self.decoded.append(i)
        if i in self.fail:
            raise ValueError("the decoded SDF has no zero level set inside the cube: no surface to extract")
        seq = self.sequences[i % len(self.sequences)]
        assert seq.num_frames == num_frames
        return seq if self.transform is None else self.transform(seq)


@pytest.fixture(scope="module")
def reference(anime_dir, tmp_path_factory):
    """The train split of the small .anime data (several distinct moving shapes), 16 frames each."""
    cfg = dataset_config("gen_eval", "anime", anime_dir, tmp_path_factory.mktemp("gen_cache"))
    ds = FourDDataModule(cfg, progress=False).dataset("train")
    assert len(ds) >= 4
    return ds


@pytest.fixture(scope="module")
def meshes(reference):
    return [reference.get_mesh(j) for j in range(len(reference))]


def test_reference_frames():
    assert reference_frames(16, 16).tolist() == list(range(16))
    assert reference_frames(5, 3).tolist() == [0, 2, 4]
    with pytest.raises(ValueError, match="frame"):
        reference_frames(0, 3)


def test_replayed_references_memorise(reference, meshes, tmp_path):
    """Samples that ARE the references (new surface points only): each sample's nearest neighbour over
    refs ∪ samples is its own twin from the other set, so every leave-one-out 1-NN is wrong (1-NNA = 0, the
    memorisation end, below the ideal 0.5), every reference is covered (COV = 1), and MMD is the twins'
    point-sampling noise, far below the distance between different shapes."""
    module = ReplayModule(meshes)
    # 512 points per frame: the twins' point-sampling noise (CD ~ 1/P) is then well below the shapes' differences
    res = evaluate_generation(module, reference, out_dir=tmp_path, seed=3, **dict(OPTS, num_points=512))
    R = len(reference)
    assert res["num_samples"] == res["num_scored"] == res["num_refs"] == R
    assert res["failures"] == 0 and res["status"] == "ok"
    assert res["1nna"] == 0.0
    assert res["cov"] == 1.0
    # an obviously-right MMD: per reference, the minimum over samples of the 4D distance, from saved points
    pts = load_scored_points(tmp_path)["points"]
    refs = np.stack([np.load(tmp_path / "references" / f"ref_{j:05d}.npz")["points"] for j in range(R)])
    from fourd.eval.metrics import normalize_sequences, pairwise_chamfer

    d = pairwise_chamfer(normalize_sequences(pts), normalize_sequences(refs), progress=False).numpy()
    assert res["mmd"] == pytest.approx(d.min(axis=0).mean(), rel=1e-9)
    off_diag = d[~np.eye(R, dtype=bool)]
    assert res["mmd"] == pytest.approx(d.diagonal().mean(), rel=1e-9)  # each reference's nearest sample: its twin
    assert res["mmd"] < off_diag.min()  # sampling noise < the closest two different shapes
    # with the same points on both sides (a reference against itself), MMD is exactly 0
    same = generation_metrics(refs, refs, progress=False)
    assert same["mmd"] == pytest.approx(0.0, abs=1e-6)

    # outputs: metrics.json, the Table 1 markdown, TensorBoard scalars
    saved = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("mmd", "cov", "1nna", "time_mean", "time_std", "num_samples", "num_refs", "failures", "normalization"):
        assert key in saved
    assert saved["mmd"] == res["mmd"] and saved["normalization"] == "paper"
    table = (tmp_path / "table1.md").read_text()
    assert table.startswith("| Method | MMD") and "| Ours |" in table
    assert f"| {res['mmd'] * 1e3:.1f} | 100.0 | 0.0 |" in table
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    acc = EventAccumulator(str(tmp_path / "tensorboard"))
    acc.Reload()
    tags = acc.Tags()["scalars"]
    for tag in ("test/mmd", "test/cov", "test/1nna", "test/time_per_sample"):
        assert tag in tags
    assert acc.Scalars("test/mmd")[0].value == pytest.approx(res["mmd"], rel=1e-6)
    assert res["time_mean"] >= 0 and np.isfinite(res["time_std"])


@pytest.mark.parametrize("normalization", ["paper", "hyperdiffusion", "none"])
def test_normalization_reaches_metrics(reference, meshes, tmp_path, normalization):
    """Shifted samples: the option must change the numbers exactly as generation_metrics(normalization=...) does."""
    from fourd.data.formats import MeshSequence

    def shift(seq):  # a per-sample translation, growing over time: only 'hyperdiffusion' removes it entirely
        t = np.linspace(0, 0.3, seq.num_frames, dtype=np.float32)[:, None, None]
        return MeshSequence(seq.vertices * 1.5 + t, seq.faces)

    module = ReplayModule(meshes[::-1], transform=shift)
    res = evaluate_generation(module, reference, out_dir=tmp_path, multiple=0.75, normalization=normalization, **OPTS)
    pts = load_scored_points(tmp_path)["points"]
    refs = np.stack([np.load(tmp_path / "references" / f"ref_{j:05d}.npz")["points"] for j in range(len(reference))])
    assert len(pts) == round(0.75 * len(reference))
    direct = generation_metrics(pts, refs, normalization=normalization, progress=False)
    for key in ("mmd", "cov", "1nna"):
        assert res[key] == pytest.approx(direct[key], rel=1e-12)
    other = "none" if normalization != "none" else "paper"
    assert generation_metrics(pts, refs, normalization=other, progress=False)["mmd"] != pytest.approx(res["mmd"])
    assert res["normalization"] == normalization


def test_failures_counted_and_excluded(reference, meshes, tmp_path):
    R = len(reference)
    module = ReplayModule(meshes, fail={1})
    res = evaluate_generation(module, reference, out_dir=tmp_path / "some", **OPTS)
    assert res["failures"] == 1 and res["failed_indices"] == [1]
    assert res["num_scored"] == R - 1 and "excluded" in res["status"]
    # the metrics are those of the decoded samples only
    pts = load_scored_points(tmp_path / "some")["points"]
    refs = np.stack([np.load(tmp_path / "some" / "references" / f"ref_{j:05d}.npz")["points"] for j in range(R)])
    assert res["cov"] == generation_metrics(pts, refs, progress=False)["cov"] == (R - 1) / R
    assert "failures (no surface, excluded): 1" in (tmp_path / "some" / "table1.md").read_text()

    none = evaluate_generation(ReplayModule(meshes, fail=set(range(R))), reference, out_dir=tmp_path / "all", **OPTS)
    assert none["failures"] == R and none["num_scored"] == 0
    assert none["mmd"] is none["cov"] is none["1nna"] is None
    assert "no surface" in none["status"]
    saved = json.loads((tmp_path / "all" / "metrics.json").read_text())
    assert saved["mmd"] is None and saved["failures"] == R
    assert "| Ours | - | - | - | - |" in (tmp_path / "all" / "table1.md").read_text()


def test_resume_after_crash(reference, meshes, tmp_path):
    R = len(reference)
    crashing = ReplayModule(meshes, fail={0}, crash_at=2)
    with pytest.raises(RuntimeError, match="simulated crash"):
        evaluate_generation(crashing, reference, out_dir=tmp_path / "run", **OPTS)
    assert crashing.decoded == [0, 1]
    assert sorted(p.name for p in (tmp_path / "run" / "samples").iterdir()) == ["sample_00000.npz", "sample_00001.npz"]
    assert not (tmp_path / "run" / "metrics.json").exists()

    resumed = ReplayModule(meshes, fail={0})
    res = evaluate_generation(resumed, reference, out_dir=tmp_path / "run", **OPTS)
    assert resumed.decoded == list(range(2, R))  # finished samples (and the failure) are reused
    fresh = evaluate_generation(ReplayModule(meshes, fail={0}), reference, out_dir=tmp_path / "fresh", **OPTS)
    for key in ("mmd", "cov", "1nna", "failures", "num_scored"):
        assert res[key] == fresh[key]
    # other settings into the same folder are refused, not mixed
    with pytest.raises(ValueError, match="other settings"):
        evaluate_generation(ReplayModule(meshes), reference, out_dir=tmp_path / "run", **dict(OPTS, num_points=32))


def test_memorisation_check_names_copied_training_items(reference, meshes, tmp_path):
    """Samples that decode to training sequences (here the split doubles as the training set, reversed): each
    sample's nearest training sequence is the one it copies, by name, at the twins' point-sampling distance, far
    below the distance to any other training sequence; a preview row is written per sample."""
    R = len(reference)
    module = ReplayModule(meshes[::-1])  # sample i copies training item R-1-i
    res = evaluate_generation(module, reference, out_dir=tmp_path, train=reference, memorisation_previews=2,
                              **dict(OPTS, num_points=256))
    report = json.loads((tmp_path / "memorisation.json").read_text())
    names = [str(n) for n in reference.names]
    assert [r["nearest_train"] for r in report["samples"]] == names[::-1]
    assert [r["sample"] for r in report["samples"]] == list(range(R))
    # the test split's own nearest-training distances: the reference here IS the training set, so each is nearest to
    # its own twin (other surface points: sampling noise, as the samples')
    assert report["reference_nearest_train_name"] == names
    # distances: the obviously-right matrix from the saved points, under the same normalisation
    from fourd.eval.metrics import normalize_sequences, pairwise_chamfer

    pts = load_scored_points(tmp_path)["points"]
    train_pts = np.stack([np.load(tmp_path / "train" / f"train_{j:05d}.npz")["points"] for j in range(R)])
    d = pairwise_chamfer(normalize_sequences(pts), normalize_sequences(train_pts), progress=False).numpy()
    np.testing.assert_allclose(report["nearest_train_distance"], d.min(axis=1), rtol=1e-9)
    twin = d[np.arange(R), np.arange(R)[::-1]]
    off = d.copy()
    off[np.arange(R), np.arange(R)[::-1]] = np.inf
    assert np.all(twin < off.min(axis=1))
    saved = json.loads((tmp_path / "metrics.json").read_text())
    assert saved["memorisation"]["fraction_below_reference_min"] == res["memorisation"]["fraction_below_reference_min"]
    pngs = sorted(p.name for p in (tmp_path / "memorisation").glob("*.png"))
    assert pngs == ["sample_00000.png", "sample_00001.png"]
    import imageio.v3 as iio

    img = iio.imread(tmp_path / "memorisation" / "sample_00000.png")
    assert img.ndim == 3 and img.shape[0] > img.shape[1] / 6 * 2 * 0.9  # two rows of frames
    with pytest.raises(ValueError, match="training split is empty"):
        evaluate_generation(module, reference, out_dir=tmp_path / "x", train=[], **OPTS)


def test_bad_arguments(reference, meshes, tmp_path):
    with pytest.raises(ValueError, match="normalization"):
        evaluate_generation(ReplayModule(meshes), reference, out_dir=tmp_path, normalization="pointflow", **OPTS)
    with pytest.raises(ValueError, match="multiple"):
        evaluate_generation(ReplayModule(meshes), reference, out_dir=tmp_path, multiple=0, **OPTS)


def test_command_on_tiny_checkpoint(tiny_checkpoints, compose, tmp_path):
    """command=generation_metrics on the one-epoch diffusion checkpoint, through compose + run_command. A one-epoch
    model may decode no surface: then every failure must be counted and the metrics be null, never invented."""
    from fourd.pipeline.commands import run_command

    cfg = compose("evaluate", [
        "command=generation_metrics", f"command.checkpoint={tiny_checkpoints['diffusion']}", "command.num_points=64",
        "command.resolution=16", "command.multiple=3.0", "command.sample_batch_size=2", "command.progress=false",
        "command.sampler.steps=2",
        f"output_dir={tmp_path}",
    ] + [o for o in tiny_checkpoints["base"] if o.startswith("dataset")])  # the cache the checkpoint was trained on
    res = run_command(cfg, tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["num_samples"] == res["num_samples"] >= 1
    assert res["failures"] + res["num_scored"] == res["num_samples"]
    assert len(list((tmp_path / "run" / "samples").glob("sample_*.npz"))) == res["num_samples"]
    if res["num_scored"]:
        pts = load_scored_points(tmp_path / "run")["points"]
        refs = np.stack([np.load(f)["points"] for f in sorted((tmp_path / "run" / "references").glob("*.npz"))])
        direct = generation_metrics(pts, refs, progress=False)
        assert res["mmd"] == pytest.approx(direct["mmd"], rel=1e-12) and np.isfinite(res["time_mean"])
    else:
        assert res["mmd"] is None and "no surface" in res["status"]
    assert (tmp_path / "run" / "table1.md").is_file() and (tmp_path / "run" / "metrics.json").is_file()
