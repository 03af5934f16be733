"""The gallery page of a run folder (fourd.gallery, evaluate.py command=gallery): what each card holds, checked
against the run's own files, and the page itself in headless Chromium (skipped where /usr/bin/chromium is absent).

The run folders are real: evaluate.py's commands on the tiny checkpoints (with the handcrafted-surface SDF of
test_generate, so every sample has a surface), the quickstart's own sampling code, and evaluate_completion with a
stand-in model (its files are the real writer's)."""

from __future__ import annotations

import base64
import io
import json
import re
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from conftest import CONF_DIR, REPO
from fourd.data.formats import MeshSequence
from fourd.gallery import GalleryOptions, write_gallery
from fourd.gallery.browser import CHROMIUM, find_chromium
from fourd.io.export import export_sequence
from fourd.io.gltf import read_animated_glb
from fourd.pipeline.commands import run_command
from test_generate import surface_checkpoints, user_mesh  # noqa: F401  (a fixture, and a helper)

SMALL = ["command.resolution=20", "command.preview_frames=3", "command.preview_size=48"]


def _compose(overrides):
    from hydra import compose, initialize_config_dir

    import fourd.config  # noqa: F401

    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        return compose("evaluate", list(overrides))


def _data(tiny_checkpoints):
    return [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]


def _dataset_cfg(tiny_checkpoints):
    from omegaconf import OmegaConf

    return OmegaConf.to_container(_compose(_data(tiny_checkpoints)).dataset, resolve=True)


@pytest.fixture(scope="module")
def runs(tiny_checkpoints, surface_checkpoints, tmp_path_factory):  # noqa: F811
    """Run folders of command=sample (conditional and unconditional), retarget and generation_metrics."""
    root = tmp_path_factory.mktemp("gallery_runs")
    data = _data(tiny_checkpoints)
    out = {}
    run_command(_compose(["command=sample", f"command.checkpoint={surface_checkpoints['diffusion_conditional']}",
                          "command.condition=test_split", "command.num_conditions=1", "command.num_samples=2", "command.batch_size=2",
                          "command.num_frames=5", "command.formats=[glb,npz]"] + SMALL + data), root / "conditional")
    out["conditional"] = root / "conditional"
    run_command(_compose(["command=sample", f"command.checkpoint={surface_checkpoints['diffusion']}",
                          "command.num_samples=2", "command.batch_size=2", "command.num_frames=5",
                          "command.formats=[glb,rigged_glb,npz]"] + SMALL + data), root / "sample")
    out["sample"] = root / "sample"
    mesh, _, _ = user_mesh(root)
    # through evaluate.py itself, as a user runs it: the run folder then records its config (.hydra/config.yaml),
    # where the gallery finds the dataset and the samples folder of the retargeting sources
    proc = subprocess.run([sys.executable, "evaluate.py", "command=retarget",
                           f"command.deformation={tiny_checkpoints['deformation']}",
                           f"command.sdf={surface_checkpoints['sdf']}", f"command.shape=[sample:1,'{mesh}']",
                           "command.motion=box00_move1", f"command.samples_dir={root / 'sample'}",
                           "command.motion_points=64", "command.formats=[glb,npz]", f"hydra.run.dir={root / 'retarget'}",
                           *SMALL, *data], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr[-2000:]
    out["retarget"] = root / "retarget"
    run_command(_compose(["command=generation_metrics", f"command.checkpoint={surface_checkpoints['diffusion']}",
                          "command.num_points=64", "command.resolution=16", "command.multiple=3.0",
                          "command.sample_batch_size=3", "command.progress=false", "command.sampler.steps=2",
                          "command.memorisation_previews=1"] + data), root / "generation")
    out["generation"] = root / "generation"
    return out


def _payloads(index: Path) -> dict:
    """{model id: (kind, bytes, meta)} of a written gallery, read from its model scripts."""
    out = {}
    for script in sorted((index.parent / "gallery" / "models").glob("*.js")):
        m = re.fullmatch(r'fourdGallery\.register\("(\w+)","(\w+)","([A-Za-z0-9+/=]*)",(\{.*\})\);\n',
                         script.read_text())
        assert m, f"{script} is not one register() call"
        out[m.group(1)] = (m.group(2), base64.b64decode(m.group(3)), json.loads(m.group(4)))
    return out


def _views(index: Path) -> list:
    """(model id or None, role, caption, status text) of every view on the page, in order."""
    html = index.read_text()
    pattern = (r'<figure class="fd-view"(?: data-state="missing")?(?: data-model="(\w+)")? data-role="(\w+)">'
               r'<div class="fd-stage"><div class="fd-status">(.*?)</div></div><figcaption>(.*?)</figcaption>')
    return [(m.group(1), m.group(2), m.group(4), m.group(3)) for m in re.finditer(pattern, html)]


def _points(payload) -> np.ndarray:
    kind, data, meta = payload
    assert kind == "points"
    return np.frombuffer(data, "<f4").reshape(meta["frames"], meta["count"], 3)


# ------------------------------------------------------------------------------------------ options and errors
def test_options_defaults_are_the_config():
    from omegaconf import OmegaConf

    conf = OmegaConf.to_container(OmegaConf.load(Path(CONF_DIR) / "command" / "gallery.yaml"))
    opts = GalleryOptions()
    for key in GalleryOptions.__dataclass_fields__:
        assert conf[key] == getattr(opts, key), key
    with pytest.raises(ValueError, match="live_models"):
        GalleryOptions(live_models=0).check()
    with pytest.raises(ValueError, match="colors"):
        GalleryOptions(colors={"default": "#fff"}).check()


def test_not_a_run_folder_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match=str(tmp_path / "nope")):
        write_gallery(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="not a run of the quickstart"):
        write_gallery(tmp_path / "empty")
    assert not (tmp_path / "empty" / "index.html").exists()


# ------------------------------------------------------------------------------------------ what the cards hold
def test_conditional_sample_cards_play_the_run_glbs_beside_their_condition_points(runs):
    run = runs["conditional"]
    index = write_gallery(run)
    assert index == run / "index.html"
    payloads, views = _payloads(index), _views(index)
    records = [json.loads(x) for x in (run / "samples.jsonl").read_text().splitlines()]
    assert len(records) == 2 and [v[1] for v in views] == ["sample", "condition"] * 2
    for rec, (sample, condition) in zip(records, zip(views[::2], views[1::2])):
        kind, data, _ = payloads[sample[0]]
        assert kind == "glb" and data == Path(rec["files"]["glb"]).read_bytes()  # the run's GLB, byte for byte
        with np.load(rec["latent_file"]) as latent:
            np.testing.assert_array_equal(_points(payloads[condition[0]])[0], latent["condition"])
        assert rec["condition"] in condition[2]
    html = index.read_text()
    assert 'src="previews/sample_000.png"' in html and "gallery/three.min.js" in html
    assert "No TensorBoard event files" in html and "summary.json" in html
    for name in ("three.min.js", "THREE-LICENSE", "gallery.js", "gallery.css"):
        assert (run / "gallery" / name).is_file()


def test_unconditional_samples_play_from_glb_else_npz_and_say_when_neither_is_there(runs, tmp_path):
    from fourd.data.formats import read_npz_sequence

    run = tmp_path / "sample"
    shutil.copytree(runs["sample"], run)  # a moved run folder: its recorded paths point at the old place
    (run / "samples" / "sample_001.glb").unlink()
    index = write_gallery(run)
    payloads, views = _payloads(index), _views(index)
    assert [v[1] for v in views] == ["sample", "sample"] and all(v[0] for v in views)
    assert payloads[views[0][0]][1] == (run / "samples" / "sample_000.glb").read_bytes()
    glb = tmp_path / "from_npz.glb"
    glb.write_bytes(payloads[views[1][0]][1])
    np.testing.assert_allclose(read_animated_glb(glb)[0].vertices,
                               read_npz_sequence(run / "samples" / "sample_001.npz").vertices, atol=1e-6)
    assert 'href="samples/sample_000.rigged.glb"' in index.read_text()
    (run / "samples" / "sample_001.npz").unlink()
    views = _views(write_gallery(run))
    assert views[0][0] is not None and views[1][0] is None and "no animated GLB or npz" in views[1][3]


def test_retarget_cards_show_the_source_motion_and_the_target_shape(runs, tmp_path):
    from fourd.data.datamodule import FourDDataModule
    from fourd.data.formats import read_npz_sequence
    from fourd.io.export import load_mesh
    from omegaconf import OmegaConf

    run = runs["retarget"]
    index = write_gallery(run)  # the dataset and samples folder the run recorded (.hydra/config.yaml)
    payloads, views = _payloads(index), _views(index)
    assert [v[1] for v in views] == ["result", "motion", "shape"] * 2
    assert all(v[0] is not None for v in views), views
    records = [json.loads(x) for x in (run / "retarget.jsonl").read_text().splitlines()]
    dm = FourDDataModule(OmegaConf.load(run / ".hydra" / "config.yaml").dataset, progress=False)
    split = next(dm.dataset(s) for s in ("train", "val", "test") if "box00_move1" in dm.dataset(s).names)
    motion = split.get_mesh(split.names.index("box00_move1"))
    shapes = [read_npz_sequence(runs["sample"] / "samples" / "sample_001.npz").vertices[0],
              load_mesh(records[1]["shape"])[0]]
    for k, rec in enumerate(records):
        result, shown_motion, shape = views[3 * k: 3 * k + 3]
        assert payloads[result[0]][1] == (run / "retarget" / f"{rec['name']}.glb").read_bytes()
        # the motion (a dataset item) and the shapes' frame 0 (a sample's npz, the user's mesh file), written by
        # fourd's GLB writer: read back, they are those sequences
        for model_id, expected in ((shown_motion[0], motion.vertices), (shape[0], shapes[k][None])):
            glb = tmp_path / f"{model_id}.glb"
            glb.write_bytes(payloads[model_id][1])
            np.testing.assert_allclose(read_animated_glb(glb)[0].vertices, expected, atol=1e-5)
    # a copy without its recorded config: the dataset item and the samples folder are unknown, the cards say so
    bare = tmp_path / "bare"
    shutil.copytree(run, bare, ignore=shutil.ignore_patterns(".hydra", "gallery", "index.html"))
    views = _views(write_gallery(bare))
    assert views[0][0] is not None and views[1][0] is None and "no dataset config" in views[1][3]
    assert views[2][0] is None and "samples_dir is unknown" in views[2][3]


def test_generation_cards_put_each_sample_beside_its_nearest_training_sequence(runs):
    run = runs["generation"]
    index = write_gallery(run)
    payloads, views = _payloads(index), _views(index)
    mem = json.loads((run / "memorisation.json").read_text())
    assert len(views) == 2 * len(mem["samples"]) >= 2
    html = index.read_text()
    for k, row in enumerate(mem["samples"]):
        sample, train = views[2 * k], views[2 * k + 1]
        i, j = row["sample"], mem["nearest_train_index"][k]
        with np.load(run / "samples" / f"sample_{i:05d}.npz") as d:
            np.testing.assert_array_equal(_points(payloads[sample[0]]), d["points"])
        with np.load(run / "train" / f"train_{j:05d}.npz") as d:
            np.testing.assert_array_equal(_points(payloads[train[0]]), d["points"])
        assert row["nearest_train"] in train[2]
        assert f"{row['distance']:.4g}" in html
    # memorisation_previews=1: sample 0 shows the run's picture, the others a strip the gallery rendered
    assert 'src="memorisation/sample_00000.png"' in html
    assert len(list((run / "gallery" / "strips").glob("*.png"))) == len(mem["samples"]) - 1
    assert "tensorboard --logdir" in html


def test_completion_cards_show_metrics_inputs_and_ground_truth(tiny_checkpoints, tmp_path, monkeypatch):
    """evaluate_completion's own files, with a stand-in model that 'completes' each item as its ground truth moved
    a little (the metrics are then real numbers of a known sequence)."""
    from fourd.data.datamodule import FourDDataModule
    from fourd.pipeline import complete as complete_mod

    ds = FourDDataModule(_dataset_cfg(tiny_checkpoints), progress=False).dataset("train")
    truths = {tuple(ds.get_arrays(i)["input_points"][0, 0]): ds.get_mesh(i) for i in range(2)}

    def stand_in(stage1, inputs, **kwargs):
        gt = truths[tuple(inputs[0, 0].cpu().numpy())]
        return {"sequence": MeshSequence(gt.vertices + 0.01, gt.faces)}

    monkeypatch.setattr(complete_mod, "complete", stand_in)
    stage1 = SimpleNamespace(fingerprint=lambda: "stand-in", device=torch.device("cpu"), sources={})
    complete_mod.evaluate_completion(stage1, ds, out_dir=tmp_path / "run", max_items=2, save_previews=1,
                                     num_surface_points=200)
    index = write_gallery(tmp_path / "run", dataset=_dataset_cfg(tiny_checkpoints))
    payloads, views = _payloads(index), _views(index)
    assert [v[1] for v in views] == ["result", "input", "truth"] * 2
    rows = [json.loads(x) for x in (tmp_path / "run" / "items.jsonl").read_text().splitlines()]
    html = index.read_text()
    for k, row in enumerate(rows):
        result, inputs, truth = views[3 * k: 3 * k + 3]
        i = ds.names.index(row["name"])
        assert result[0] is None and "keeps no completed meshes" in result[3]
        np.testing.assert_array_equal(_points(payloads[inputs[0]]), ds.get_arrays(i)["input_points"])
        glb = tmp_path / "truth.glb"
        glb.write_bytes(payloads[truth[0]][1])
        np.testing.assert_allclose(read_animated_glb(glb)[0].vertices, ds.get_mesh(i).vertices, atol=1e-6)
        for key in ("iou", "chamfer_l1", "correspondence"):
            assert f"{row[key]:.4g}" in html
    assert f'src="previews/{rows[0]["name"]}.png"' in html


def test_quickstart_gallery(tiny_checkpoints, surface_checkpoints, tmp_path):  # noqa: F811
    """A quickstart run folder made by the quickstart's own sampling, conditional and export code on the tiny
    stages (their folders copied in as the quickstart's stage folders); the page the quickstart writes at its end."""
    from fourd.data.datamodule import FourDDataModule
    from fourd.pipeline import quickstart
    from fourd.pipeline.commands.gallery import write_run_gallery
    from fourd.pipeline.generate import generate
    from fourd.systems.diffusion import LatentDiffusionModule

    root = tmp_path / "quickstart"
    root.mkdir()
    stages = {}
    for name in ("sdf", "deformation", "diffusion", "diffusion_conditional"):
        shutil.copytree(Path(tiny_checkpoints[name]).parent.parent, root / name)
        stages[name] = {"run_dir": str(root / name), "use": tiny_checkpoints[name], "seconds": 1.5}
    module = LatentDiffusionModule.load_from_checkpoint(surface_checkpoints["diffusion"])
    for i, sample in enumerate(generate(module, 2, num_frames=4, resolution=20, seed=0)):
        export_sequence(sample.sequence, root / "samples", f"sample_{i:03d}", formats=["glb", "rigged_glb", "npz"],
                        rig=sample.rig)
    test = FourDDataModule(_dataset_cfg(tiny_checkpoints), progress=False).dataset("test")
    cond = quickstart._conditional_samples(
        SimpleNamespace(num_conditions=1, num_frames=4, resolution=20, seed=0, metric_points=256),
        {"use": surface_checkpoints["diffusion_conditional"]}, test, root / "conditional")
    fidelity = cond["condition_fidelity"]  # the quickstart's figure of each sample, and its two references
    assert fidelity["counts"] == {"conditional": 1, "unconditional": 1, "reconstruction": 1}
    assert fidelity["per_condition"][0]["condition"] == test.names[0] and fidelity["conditional"] > 0
    motion = test.get_mesh(0)
    export_sequence(motion, root / "retarget", f"{test.names[0]}__with__{test.names[0]}", formats=["glb"])
    (root / "summary.json").write_text(json.dumps({"run_dir": str(root), "stages": stages, "seconds": 9.0}))

    index = write_run_gallery(root)
    payloads, views = _payloads(index), _views(index)
    html = index.read_text()
    assert [v[1] for v in views] == ["sample", "sample", "sample", "condition", "truth", "result", "motion", "shape"]
    assert all(v[0] is not None for v in views), views
    name = test.names[0]
    np.testing.assert_array_equal(_points(payloads[views[3][0]])[0], test.get_arrays(0)["condition_points"])
    assert payloads[views[2][0]][1] == (root / "conditional" / f"{name}__sample.glb").read_bytes()
    for stage in stages:
        assert f"{stage}/config.yaml" in html
    assert "tensorboard --logdir" in html and "whole quickstart" in html
    assert len(list((root / "gallery" / "strips").glob("*.png"))) == 4  # 2 samples, 1 conditional, 1 retarget


def test_gallery_command_and_a_rebuild_leave_one_gallery(runs, tmp_path):
    run = tmp_path / "generation"
    shutil.copytree(runs["generation"], run)
    result = run_command(_compose(["command=gallery", f"command.run={run}", "command.live_models=5"]), tmp_path / "g")
    assert Path(result["index"]) == run / "index.html" and result["url"].startswith("file://")
    assert '"liveModels": 5' in (run / "index.html").read_text()
    first = len(list((run / "gallery" / "models").glob("*.js")))
    for f in (run / "samples").glob("sample_00001.npz"):
        f.unlink()
    write_gallery(run)
    assert len(list((run / "gallery" / "models").glob("*.js"))) == first - 2  # no stale model scripts
    assert not [p for p in run.iterdir() if p.name.startswith(".gallery-")]
    with pytest.raises(ValueError, match="not a gallery option"):
        run_command(_compose(["command=gallery", f"command.run={run}", "+command.colour=red"]), tmp_path / "g2")
    with pytest.raises(ValueError, match="dataset_source"):
        run_command(_compose(["command=gallery", f"command.run={run}", "command.dataset_source=x"]), tmp_path / "g3")


# ------------------------------------------------------------------------------------------ in a real browser
needs_chromium = pytest.mark.skipif(
    find_chromium() is None, reason=f"no Chromium at {CHROMIUM}: the page is tested in a real browser only where one "
                                    "is installed (Debian: apt-get install -y chromium)")


@pytest.fixture(scope="module")
def browser():
    from fourd.gallery.browser import Chromium

    with Chromium() as b:
        yield b


def _png(data: bytes) -> np.ndarray:
    import imageio.v3 as iio

    return iio.imread(io.BytesIO(data))[..., :3].astype(np.int16)


def _crop(image: np.ndarray, rect) -> np.ndarray:
    x, y, w, h = (int(round(v)) for v in rect)
    return image[max(y, 0): y + h, max(x, 0): x + w]


def _check_screen(page, checked: list, must_move=(), label: str = "") -> None:
    """The four checks on what is on screen now: no console errors, every model on screen loaded and drawn, none
    blank (its pixels are not all background), and the animation advances: two screenshots 0.7 s apart differ
    inside each view of a role in ``must_move`` (sequences that move by construction; a tiny model's samples may
    barely move)."""
    state = page.evaluate("fourdGallery.settled(60000)", timeout=90)
    assert state["errors"] == [] and not state["notLoaded"], state
    on_screen = [v for v in state["screen"] if v["state"] == "loaded"]
    assert on_screen, "no model on screen"
    first = _png(page.screenshot())
    page.sleep(0.7)
    second = _png(page.screenshot())
    background = np.array([0xE9, 0xEC, 0xF1])
    whole = [v for v in on_screen if v["whole"]]  # a view cut by the window's edge may show none of its model
    assert whole, "no model wholly on screen"
    for v in whole:
        a, b = _crop(first, v["rect"]), _crop(second, v["rect"])
        drawn = int((np.abs(a - background).max(axis=-1) > 24).sum())
        # a blank view draws nothing; the sparsest here, 64 points, draws a few hundred pixels
        assert drawn >= 20, f"view {v['id']} ({v['role']}) looks blank: {drawn} of its pixels drawn"
        if v["role"] in must_move:
            assert v["moves"] and np.abs(a - b).max() > 24, f"view {v['id']} ({v['role']}) did not move in 0.7 s"
    assert any(v["role"] in must_move for v in whole) or not must_move, "no view that must move on screen"
    assert page.errors == [], page.errors
    checked += [f"{label}:{v['id']}" for v in on_screen]


@needs_chromium
def test_pages_in_headless_chromium(browser, runs, tmp_path):
    checked = []
    # retarget: the source motion is a dataset item that slides and turns; generation: the training sequences'
    # points are dataset items too
    for kind, must_move in (("conditional", ()), ("retarget", ("motion",)), ("generation", ("train",))):
        run = tmp_path / kind
        shutil.copytree(runs[kind], run, ignore=shutil.ignore_patterns("gallery", "index.html"))
        index = write_gallery(run)
        page = browser.open(index.as_uri(), width=1200, height=900)
        page.evaluate("document.getElementById('sec-0').scrollIntoView()", await_promise=False)
        _check_screen(page, checked, must_move, kind)
        # lazy loading: scrolled to the last card, its models load and play too
        page.evaluate("[...document.querySelectorAll('.fd-card')].pop().scrollIntoView()", await_promise=False)
        _check_screen(page, checked, must_move, kind)
        page.close()
    print(f"headless Chromium ({browser.version}): {len(checked)} models checked on screen, "
          f"{len(set(checked))} distinct")
    assert len(set(checked)) >= 8


@needs_chromium
def test_far_cards_load_only_when_near_and_are_freed_beyond_the_cap(browser, runs, tmp_path):
    run = tmp_path / "generation"
    shutil.copytree(runs["generation"], run, ignore=shutil.ignore_patterns("gallery", "index.html"))
    index = write_gallery(run, options=GalleryOptions(preload_margin=0, live_models=2))
    states = "[...document.querySelectorAll('#card-{} .fd-view[data-model]')].map(v => v.dataset.state)"
    with browser.open(index.as_uri(), width=1200, height=420) as page:  # about one card high
        state = page.evaluate("fourdGallery.settled(60000)", timeout=90)
        assert state["loadedOnScreen"] == state["onScreen"] > 0 and state["errors"] == [], state
        assert page.evaluate(states.format(2), await_promise=False) == ["idle", "idle"]  # far: not loaded
        page.evaluate("document.getElementById('card-2').scrollIntoView()", await_promise=False)
        state = page.evaluate("fourdGallery.settled(60000)", timeout=90)
        assert state["loadedOnScreen"] == state["onScreen"] > 0, state
        assert page.evaluate(states.format(2), await_promise=False) == ["loaded", "loaded"]
        assert page.evaluate(states.format(0), await_promise=False) == ["idle", "idle"]  # freed for card 2's
        assert state["loaded"] <= max(2, state["onScreen"]), state
        page.evaluate("document.getElementById('card-0').scrollIntoView()", await_promise=False)
        state = page.evaluate("fourdGallery.settled(60000)", timeout=90)
        assert page.evaluate(states.format(0), await_promise=False) == ["loaded", "loaded"]  # loaded again
        assert state["errors"] == [] and page.errors == [], (state, page.errors)
