"""4D completion: `fourd.pipeline.complete` and ``evaluate.py command=completion``, on tiny stage-1 checkpoints
trained with ``task=completion`` on the small D-FAUST-format fixture."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from conftest import CONF_DIR, TINY_DEFORMATION, TINY_SDF, tiny_train_overrides
from fourd.eval.reconstruction import completion_metrics
from fourd.ops.lbs import linear_blend_skinning
from fourd.pipeline import complete as complete_mod
from fourd.pipeline.complete import EmptySurfaceError, complete, evaluate_completion, summarize_rows
from fourd.stage1 import Stage1
from fourd.systems.deformation import DeformationModule
from fourd.systems.sdf import SDFModule

RES = 24
# enough steps at a higher learning rate that the tiny SDF has a zero level set (one epoch often has none)
SDF_TRAIN = ["trainer.max_epochs=12", "model.optimizer.lr=3e-3", "callbacks.sdf_meshes.every_n_epochs=0"]
DEFORMATION_TRAIN = ["trainer.max_epochs=2", "model.optimizer.lr=1e-3", "callbacks.deformation_pictures.every_n_epochs=0"]


@pytest.fixture(scope="module")
def completion_stage1(tmp_path_factory, dfaust_dir):
    """SDF + deformation checkpoints trained with task=completion, their loaded modules and the data overrides."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    import fourd.config  # noqa: F401
    from fourd.data.datamodule import FourDDataModule
    from fourd.pipeline.training import train

    root = tmp_path_factory.mktemp("completion")
    base = tiny_train_overrides(dfaust_dir, root / "cache", root / "outputs", dataset="dfaust") + ["task=completion"]
    with initialize_config_dir(CONF_DIR, version_base="1.3"):
        sdf_cfg = hydra_compose("train", base + ["model=sdf"] + TINY_SDF + SDF_TRAIN)
        sdf_path = train(sdf_cfg, root / "sdf")["last"]
        dfm_path = train(hydra_compose("train", base + ["model=deformation"] + TINY_DEFORMATION + DEFORMATION_TRAIN),
                         root / "deformation")["last"]
    sdf = SDFModule.load_from_checkpoint(sdf_path)
    dfm = DeformationModule.load_from_checkpoint(dfm_path)
    assert sdf.input_key == "input_points" and dfm.input_key == "input_points"
    stage1 = Stage1.from_checkpoints(sdf_path, dfm_path)
    dm = FourDDataModule(sdf_cfg.dataset, progress=False)
    return {"sdf_path": sdf_path, "dfm_path": dfm_path, "stage1": stage1, "dm": dm,
            "data": [o for o in base if o.startswith(("dataset", "task"))]}


def _surface_or_skip_reason(stage1, split="train"):
    """The first item of ``split`` whose completion has a surface, or None (no surface anywhere: asserted clear)."""
    ds = stage1["dm"].dataset(split)
    for i in range(len(ds)):
        pts = torch.as_tensor(ds.get_arrays(i)["input_points"])
        try:
            complete(stage1["stage1"], pts, resolution=RES)
            return i
        except EmptySurfaceError as exc:
            assert "no zero level set" in str(exc)
    return None


def test_complete_one_mesh_skinned_over_time(completion_stage1):
    s = completion_stage1
    ds = s["dm"].dataset("train")
    i = _surface_or_skip_reason(s)
    assert i is not None, "the tiny completion SDF trained for SDF_TRAIN has no surface on any training item"
    arrays = ds.get_arrays(i)
    pts = torch.as_tensor(arrays["input_points"])  # (T, I, 3)
    T = pts.shape[0]
    out = complete(s["stage1"], pts, resolution=RES)
    seq = out["sequence"]
    assert seq.vertices.shape[0] == T and seq.vertices.dtype == np.float32
    assert seq.faces.ndim == 2 and seq.faces.shape[1] == 3 and len(seq.faces) > 0  # one face list for all frames
    # the faces are those of ONE extraction of the SDF encoded from the frame-0 input points
    shape = s["stage1"].sdf.encode(pts[0][None])[0]
    v_ref, f_ref = s["stage1"].sdf.extract_mesh(shape, resolution=RES)
    np.testing.assert_array_equal(seq.faces, f_ref)
    K = s["stage1"].deformation.num_parts
    assert out["weights"].shape == (seq.num_vertices, K)
    np.testing.assert_allclose(out["weights"].sum(1), 1.0, atol=1e-5)
    # the frames are the LBS (Eq. 3) of the extracted frame-0 mesh with the returned weights, centres, transforms
    v0 = torch.as_tensor(v_ref, dtype=torch.float32)[None]  # (1, N, 3)
    lbs = linear_blend_skinning(v0, torch.as_tensor(out["weights"])[None], torch.as_tensor(out["centers"])[None],
                                torch.as_tensor(out["transforms"])[None])[0]
    np.testing.assert_allclose(seq.vertices, lbs.numpy(), atol=1e-5)
    # the motion is encoded as in training (DeformationModule.forward_batch): centres of the frame-0 mesh
    net = s["stage1"].deformation
    rig = net.rig(v0)
    np.testing.assert_allclose(out["motion"], net.encode(pts[None], rig, same_points=False)[0].numpy(), atol=1e-5)
    # frames at chosen times are the matching frames of the full sequence (per-time decoding)
    times = torch.linspace(0, 1, T)
    sub = complete(s["stage1"], pts, resolution=RES, times=times[[0, T - 1]])
    np.testing.assert_allclose(sub["sequence"].vertices, seq.vertices[[0, T - 1]], atol=1e-5)
    # the motion comes from the tracks: reversing them in time changes the completed motion
    rev = complete(s["stage1"], pts.flip(0), resolution=RES)
    assert not np.allclose(rev["motion"], out["motion"])
    # centres from the input points instead: the same mesh, a different motion feature
    alt = complete(s["stage1"], pts, resolution=RES, motion_centers="input")
    np.testing.assert_array_equal(alt["sequence"].faces, seq.faces)


def test_complete_rejects_bad_input(completion_stage1):
    s = completion_stage1
    with pytest.raises(ValueError, match="input_points"):
        complete(s["stage1"], torch.zeros(300, 3), resolution=RES)
    with pytest.raises(ValueError, match="input_points"):
        complete(s["stage1"], np.zeros((17, 300, 3), np.float32), resolution=RES)
    with pytest.raises(ValueError, match="motion_centers"):
        complete(s["stage1"], torch.zeros(17, 30, 3), resolution=RES, motion_centers="gt")
    with pytest.raises(ValueError, match="times"):
        complete(s["stage1"], torch.zeros(17, 30, 3), resolution=RES, times=torch.zeros(2, 3))


def test_evaluate_writes_items_metrics_table_previews(completion_stage1, tmp_path):
    s = completion_stage1
    ds = s["dm"].dataset("train")
    result = evaluate_completion(s["stage1"], ds, resolution=RES, num_surface_points=400, max_items=3,
                                 out_dir=tmp_path, save_previews=1, seed=3)
    rows = [json.loads(line) for line in (tmp_path / "items.jsonl").read_text().splitlines()]
    assert [r["name"] for r in rows] == ds.names[:3]
    done = [r for r in rows if "error" not in r]
    assert done, "no item completed"
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert metrics["num_items"] == 3 and metrics["num_completed"] == len(done)
    for key in ("iou", "chamfer_l1", "correspondence"):
        assert metrics[key] == pytest.approx(np.mean([r[key] for r in done]))
        assert len(metrics[f"{key}_per_frame"]) == 17
        assert metrics[f"{key}_per_frame"] == pytest.approx(np.mean([r[f"{key}_per_frame"] for r in done], 0))
    assert 0.0 <= metrics["iou"] <= 1.0 and metrics["chamfer_l1"] > 0 and metrics["correspondence"] > 0
    table = (tmp_path / "table2.md").read_text()
    assert "IoU (%)" in table and f"{100 * metrics['iou']:.1f}" in table
    # a row equals the metrics recomputed by hand from complete() on that item (same sampling seed)
    i = ds.names.index(done[0]["name"])
    arrays = ds.get_arrays(i)
    seq = complete(s["stage1"], torch.as_tensor(arrays["input_points"]), resolution=RES,
                   times=torch.as_tensor(arrays["times"]))["sequence"]
    ref = completion_metrics(seq, ds.get_mesh(i), arrays["occupancy_points"], arrays["occupancy"] > 0.5,
                             num_surface_points=400, rng=np.random.default_rng([3, i]))
    for key in ("iou", "chamfer_l1", "correspondence"):
        assert done[0][key] == pytest.approx(ref[key])
    assert done[0]["num_faces"] == len(seq.faces)
    import imageio.v3 as iio

    assert len(result["previews"]) == 1
    img = iio.imread(result["previews"][0])
    assert img.ndim == 3 and img.shape[0] > 3 * 160  # three rows: input points, completed, ground truth


def test_finished_items_survive_a_crash(completion_stage1, tmp_path, monkeypatch):
    s = completion_stage1
    ds = s["dm"].dataset("train")
    real = ds.get_mesh

    def get_mesh(index):
        if index == 2:
            raise RuntimeError("simulated crash on item 2")
        return real(index)

    monkeypatch.setattr(ds, "get_mesh", get_mesh)
    with pytest.raises(RuntimeError, match="simulated"):
        evaluate_completion(s["stage1"], ds, resolution=RES, num_surface_points=200, max_items=4,
                            out_dir=tmp_path, save_previews=0)
    rows = [json.loads(line) for line in (tmp_path / "items.jsonl").read_text().splitlines()]
    assert [r["name"] for r in rows] == ds.names[:2]
    assert not (tmp_path / "metrics.json").exists()


def test_rerun_resumes_from_items_jsonl(completion_stage1, tmp_path, monkeypatch):
    """A rerun into the same folder computes only the items not in items.jsonl; a half-written last line is
    dropped and that item recomputed; other settings are refused; resume=False recomputes everything."""
    s = completion_stage1
    ds = s["dm"].dataset("train")
    opts = dict(resolution=RES, num_surface_points=200, out_dir=tmp_path, save_previews=1, seed=1)
    first = evaluate_completion(s["stage1"], ds, max_items=2, **opts)
    rows2 = (tmp_path / "items.jsonl").read_text().splitlines()
    real, computed = complete_mod.complete, []

    def counting(stage1, inputs, **kw):
        computed.append(inputs.clone())
        return real(stage1, inputs, **kw)

    def done_names():
        return [ds.names.index(n) for n in (json.loads(x)["name"] for x in
                                            (tmp_path / "items.jsonl").read_text().splitlines())]

    monkeypatch.setattr(complete_mod, "complete", counting)
    again = evaluate_completion(s["stage1"], ds, max_items=3, **opts)
    assert len(computed) == 1  # items 0 and 1 were done
    torch.testing.assert_close(computed[0], torch.as_tensor(ds.get_arrays(2)["input_points"]))
    lines = (tmp_path / "items.jsonl").read_text().splitlines()
    assert lines[:2] == rows2 and done_names() == [0, 1, 2]
    assert again["previews"] == first["previews"]  # the earlier preview is reported, not redrawn
    # a half-written last line: that item (and only it) is computed again, with the same numbers
    (tmp_path / "items.jsonl").write_text(lines[0] + "\n" + lines[1] + "\n" + lines[2][: len(lines[2]) // 2])
    computed.clear()
    healed = evaluate_completion(s["stage1"], ds, max_items=3, **opts)
    assert len(computed) == 1 and done_names() == [0, 1, 2]
    assert (tmp_path / "items.jsonl").read_text().splitlines() == lines
    assert healed["metrics"] == again["metrics"]
    with pytest.raises(ValueError, match="other settings"):
        evaluate_completion(s["stage1"], ds, max_items=3, **dict(opts, num_surface_points=100))
    computed.clear()
    evaluate_completion(s["stage1"], ds, max_items=3, resume=False, **opts)
    assert len(computed) == 3


def test_empty_surface_recorded_or_raised(completion_stage1, tmp_path, monkeypatch):
    s = completion_stage1
    ds = s["dm"].dataset("train")
    monkeypatch.setattr(s["stage1"].sdf, "extract_mesh",
                        lambda *a, **k: (np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int64)))
    with pytest.raises(EmptySurfaceError, match=ds.names[0]):
        evaluate_completion(s["stage1"], ds, resolution=RES, max_items=2, out_dir=tmp_path / "a",
                            save_previews=0, empty_surface="raise")
    result = evaluate_completion(s["stage1"], ds, resolution=RES, max_items=2, out_dir=tmp_path / "b",
                                 save_previews=0)
    m = result["metrics"]
    assert m["num_items"] == 2 and m["num_empty"] == 2 and m["iou"] is None
    assert "| - |" in (tmp_path / "b" / "table2.md").read_text()


def test_summarize_rows_means():
    rows = [{"name": "a", "iou": 0.5, "chamfer_l1": 0.1, "correspondence": 0.2, "iou_per_frame": [0.4, 0.6],
             "chamfer_l1_per_frame": [0.1, 0.1], "correspondence_per_frame": [0.0, 0.4]},
            {"name": "b", "error": "no surface"},
            {"name": "c", "iou": 1.0, "chamfer_l1": 0.3, "correspondence": 0.4, "iou_per_frame": [1.0, 1.0],
             "chamfer_l1_per_frame": [0.3, 0.3], "correspondence_per_frame": [0.4, 0.4]}]
    m = summarize_rows(rows)
    assert m["num_items"] == 3 and m["num_empty"] == 1 and m["num_completed"] == 2
    assert m["iou"] == pytest.approx(0.75) and m["correspondence"] == pytest.approx(0.3)
    assert m["iou_per_frame"] == pytest.approx([0.7, 0.8])


def test_completion_command(completion_stage1, compose, tmp_path, monkeypatch):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from fourd.pipeline.commands import run_command

    s = completion_stage1
    cfg = compose("evaluate", ["command=completion", f"command.sdf={s['sdf_path']}",
                               f"command.deformation={s['dfm_path']}", "command.split=train",
                               f"command.resolution={RES}", "command.num_surface_points=300", "command.max_items=2",
                               "command.previews=1", f"output_dir={tmp_path}"]
                  + [o for o in s["data"] if not o.startswith("task")])  # the checkpoints know their task
    result = run_command(cfg, tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    metrics = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert summary["num_items"] == 2 and summary["iou"] == metrics["iou"] == result["iou"]
    assert (tmp_path / "run" / "table2.md").is_file()
    acc = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"test/iou", "test/chamfer_l1", "test/correspondence"} <= tags
    assert acc.Scalars("test/iou")[0].value == pytest.approx(metrics["iou"], rel=1e-6)
    # evaluate.py command=completion command.out=<that folder> resumes: nothing is completed again
    def fail(*args, **kwargs):
        raise AssertionError("a finished item was completed again")

    monkeypatch.setattr(complete_mod, "complete", fail)
    cfg2 = compose("evaluate", ["command=completion", f"command.sdf={s['sdf_path']}",
                                f"command.deformation={s['dfm_path']}", "command.split=train",
                                f"command.resolution={RES}", "command.num_surface_points=300", "command.max_items=2",
                                "command.previews=1", f"command.out={tmp_path / 'run'}", f"output_dir={tmp_path}"]
                   + [o for o in s["data"] if not o.startswith("task")])
    rerun = run_command(cfg2, tmp_path / "rerun")
    assert rerun["iou"] == result["iou"] and rerun["num_items"] == 2
