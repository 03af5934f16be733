"""No run overwrites another, and a resumed output knows what made it.

Kinds: run folders (two runs started in the same second get two folders, train.py and evaluate.py alike; the
claim is atomic across processes), resumable outputs (completion, generation metrics, encode: any changed input is
refused by name), ``samples.jsonl`` (one line per sample; an interrupted sample is marked incomplete and redone).
"""

from __future__ import annotations

import json
import multiprocessing
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from conftest import REPO, TINY_SDF
from fourd.config import InputError, claim_run_dir
from fourd.pipeline.commands import run_command


def _data(tiny_checkpoints):
    return [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]


# ------------------------------------------------------------------------------------------------ run folders
def _claim(out, go, result):
    while not Path(go).exists():  # start together
        time.sleep(0.001)
    Path(result).write_text(claim_run_dir(out, "run", "%Y"))  # one stamp for the whole year: every claim collides


def test_concurrent_claims_of_one_stamp_get_distinct_folders(tmp_path):
    ctx = multiprocessing.get_context("spawn")
    go, n = tmp_path / "go", 6
    procs = [ctx.Process(target=_claim, args=(str(tmp_path / "out"), str(go), str(tmp_path / f"r{i}")))
             for i in range(n)]
    for proc in procs:
        proc.start()
    time.sleep(2.0)
    go.touch()
    for proc in procs:
        proc.join(timeout=120)
    folders = [(tmp_path / f"r{i}").read_text() for i in range(n)]
    assert len(set(folders)) == n and all(Path(f).is_dir() for f in folders)
    stamp = time.strftime("%Y")
    assert sorted(Path(f).name for f in folders) == sorted([stamp] + [f"{stamp}_{k}" for k in range(1, n)])


@pytest.mark.parametrize("root", ["train", "evaluate"])
def test_the_configured_run_folder_takes_a_suffix_when_the_second_is_taken(root, tmp_path):
    """The root configs' own ``hydra.run.dir`` / ``hydra.sweep.dir``, resolved as Hydra does, with this second's
    folder (and the next ones) already taken by another run."""
    import fourd.config  # noqa: F401  (registers the resolver)

    conf = OmegaConf.load(Path(REPO) / "conf" / f"{root}.yaml")
    out = tmp_path / "out"
    now = time.time()
    taken = {time.strftime("%Y-%m-%d_%H-%M-%S", time.localtime(now + s)) for s in range(0, 30)}
    for sub in ("x", "multirun/x"):
        for stamp in taken:
            (out / sub / stamp).mkdir(parents=True)
    node = OmegaConf.create({"output_dir": str(out), "run_name": "x", "hydra": OmegaConf.to_container(conf.hydra)})
    run_dir, sweep_dir = Path(node.hydra.run.dir), Path(node.hydra.sweep.dir)
    for folder, parent in ((run_dir, out / "x"), (sweep_dir, out / "multirun" / "x")):
        assert folder.parent == parent and folder.name.rsplit("_", 1)[0] in taken and folder.name.endswith("_1")
        assert folder.is_dir() and not any(folder.iterdir())
    assert Path(node.hydra.run.dir) == run_dir  # read again: the same claimed folder


def test_two_train_py_runs_started_together_get_two_folders(tmp_path):
    from conftest import tiny_train_overrides, write_npz_dataset

    data = write_npz_dataset(tmp_path / "npz", count=4, T=6)
    out = tmp_path / "out"
    for s in range(0, 600):  # every second of the next ten minutes is taken: both runs must take a suffix
        (out / "sdf" / time.strftime("%Y-%m-%d_%H-%M-%S", time.localtime(time.time() + s))).mkdir(parents=True,
                                                                                              exist_ok=True)
    args = [sys.executable, "train.py", "model=sdf", "trainer.fast_dev_run=true", "logger=csv",
            *tiny_train_overrides(data, tmp_path / "cache", out, dataset="npz"), *TINY_SDF,
            "dataset.preprocess.num_frames=4"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = [subprocess.Popen(args + [f"seed={seed}"], cwd=REPO, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for seed in (0, 1)]
    results = [p.communicate(timeout=900) for p in procs]
    assert all(p.returncode == 0 for p in procs), [r[1][-2000:] for r in results]
    runs = [p.parent for p in (out / "sdf").glob("*/config.yaml")]
    # two folders, each suffixed (every second was taken): _1 and _2 of one second when both started in it, or the
    # _1 of two seconds when the second run started a second later
    assert len(runs) == 2 and len(set(runs)) == 2 and all(r.name.rsplit("_", 1)[1] in ("1", "2") for r in runs)
    if runs[0].name.rsplit("_", 1)[0] == runs[1].name.rsplit("_", 1)[0]:
        assert {r.name.rsplit("_", 1)[1] for r in runs} == {"1", "2"}
    seeds = sorted(OmegaConf.load(r / "config.yaml").seed for r in runs)
    assert seeds == [0, 1]


# ------------------------------------------------------------------------------------------------ resumable outputs
def test_completion_resumed_with_other_preprocess_settings_is_refused(tiny_checkpoints, compose, tmp_path):
    args = ["command=completion", f"command.sdf={tiny_checkpoints['sdf']}",
            f"command.deformation={tiny_checkpoints['deformation']}", "command.resolution=16",
            "command.num_surface_points=200", "command.max_items=1", "command.previews=0",
            f"command.out={tmp_path / 'out'}"] + _data(tiny_checkpoints)
    first = run_command(compose("evaluate", args), tmp_path / "run1")
    again = run_command(compose("evaluate", args), tmp_path / "run2")  # the same inputs resume
    assert again["iou"] == first["iou"]
    with pytest.raises(InputError, match=r"other settings \(inputs.dataset.cache: .*inputs.dataset.preprocess."
                                         r"input_noise_std: 0.001 -> 0.05") as err:
        run_command(compose("evaluate", args + ["dataset.preprocess.input_noise_std=0.05"]), tmp_path / "run3")
    assert "\n" not in str(err.value)
    metrics = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert metrics["iou"] == first["iou"]  # the earlier results are kept as they were


def test_generation_metrics_resumed_after_the_checkpoint_changed_is_refused(tiny_checkpoints, compose, tmp_path):
    ckpt = tmp_path / "model.ckpt"
    ckpt.write_bytes(Path(tiny_checkpoints["diffusion"]).read_bytes())
    args = ["command=generation_metrics", f"command.checkpoint={ckpt}", "command.num_points=32",
            "command.resolution=16", "command.multiple=0.5", "command.sampler.steps=2",
            "command.memorisation_split=null", "command.progress=false", f"command.out={tmp_path / 'out'}"
            ] + _data(tiny_checkpoints)
    run_command(compose("evaluate", args), tmp_path / "run1")
    state = torch.load(ckpt, weights_only=True)
    key = next(k for k in state["state_dict"] if k.startswith("prior."))
    state["state_dict"][key] = state["state_dict"][key] + 1.0  # another model at the same path
    torch.save(state, ckpt)
    with pytest.raises(InputError, match=r"other settings \(checkpoint_sha256: "):
        run_command(compose("evaluate", args), tmp_path / "run2")


def test_encode_into_a_file_with_other_splits_is_refused(tiny_checkpoints, compose, tmp_path):
    out = tmp_path / "lat.npz"
    base = ["command=encode", f"command.sdf={tiny_checkpoints['sdf']}", "command.decode_items=0",
            f"command.deformation={tiny_checkpoints['deformation']}", f"command.out={out}"] + _data(tiny_checkpoints)
    first = run_command(compose("evaluate", base + ["command.splits=[train]"]), tmp_path / "run1")
    assert set(first["counts"]) == {"train"}
    with pytest.raises(InputError, match=r"lat.npz holds latents made from other inputs \(splits"):
        run_command(compose("evaluate", base + ["command.splits=[train,val,test]"]), tmp_path / "run2")
    again = run_command(compose("evaluate", base + ["command.splits=[train]"]), tmp_path / "run3")
    assert again["counts"] == first["counts"]


# ------------------------------------------------------------------------------------------------ samples.jsonl
def _sample_cfg(compose, tiny_checkpoints, extra=()):
    return compose("evaluate", ["command=sample", f"command.checkpoint={tiny_checkpoints['diffusion']}",
                                "command.num_samples=2", "command.batch_size=1", "command.num_frames=3",
                                "command.resolution=16", "command.formats=[npz]", "command.preview_frames=2",
                                "command.preview_size=32", *extra])


def _with_surfaces(generate):
    """``generate``, with every sample that decoded no surface (a one-epoch model may) given a small tetrahedron
    sequence, so that the export path runs."""
    import numpy as np

    from fourd.data.formats import MeshSequence

    def wrapped(module, num, **kwargs):
        out = generate(module, num, **kwargs)
        for smp in out:
            if smp.sequence is None:
                v = np.array([[0, 0, 0], [0.3, 0, 0], [0, 0.3, 0], [0, 0, 0.3]], np.float32)
                smp.sequence = MeshSequence(np.repeat(v[None], kwargs["num_frames"], 0),
                                            np.array([[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]]))
                smp.weights = np.full((4, module.num_parts), 1.0 / module.num_parts, np.float32)
                smp.error, smp.rig = None, None
        return out

    return wrapped


def _lines(run: Path):
    return [json.loads(line) for line in (run / "samples.jsonl").read_text().splitlines()]


def test_samples_jsonl_has_one_line_per_sample_and_an_interrupted_sample_is_redone(
        tiny_checkpoints, compose, tmp_path, monkeypatch):
    import fourd.pipeline.commands.sample as sample_cmd

    run = tmp_path / "run"
    real = sample_cmd.write_item

    def crash_on_second(out_dir, name, *args, **kwargs):
        if name == "sample_001":
            raise KeyboardInterrupt("killed while writing sample_001")
        return real(out_dir, name, *args, **kwargs)

    real_generate = sample_cmd.generate
    monkeypatch.setattr(sample_cmd, "generate", _with_surfaces(real_generate))
    monkeypatch.setattr(sample_cmd, "write_item", crash_on_second)
    with pytest.raises(KeyboardInterrupt):
        run_command(_sample_cfg(compose, tiny_checkpoints), run)
    lines = _lines(run)
    assert [(r["name"], r["status"]) for r in lines] == [("sample_000", "complete"), ("sample_001", "incomplete")]
    monkeypatch.setattr(sample_cmd, "write_item", real)
    seen = []

    def counting(module, num, **kwargs):
        seen.append(kwargs["seed"])
        return _with_surfaces(real_generate)(module, num, **kwargs)

    monkeypatch.setattr(sample_cmd, "generate", counting)
    result = run_command(_sample_cfg(compose, tiny_checkpoints), run)
    lines = _lines(run)
    assert [(r["name"], r["status"]) for r in lines] == [("sample_000", "complete"), ("sample_001", "complete")]
    assert seen == [1] and result["num_kept"] == 1  # only the interrupted sample's batch was generated again
    run_command(_sample_cfg(compose, tiny_checkpoints), run)  # a third run: everything kept, still one line each
    assert len(_lines(run)) == 2 and seen == [1]
    with pytest.raises(InputError, match=r"holds samples made with other settings \(num_frames: 3 -> 4\)"):
        run_command(_sample_cfg(compose, tiny_checkpoints, ["command.num_frames=4"]), run)


def test_retarget_jsonl_keeps_one_line_per_result(tiny_checkpoints, compose, tmp_path):
    cfg = compose("evaluate", ["command=retarget", f"command.deformation={tiny_checkpoints['deformation']}",
                               "command.shape=sphere00_move0", "command.motion=box00_move1", "command.motion_points=64",
                               "command.formats=[npz]", "command.preview_frames=2", "command.preview_size=32"]
                  + _data(tiny_checkpoints))
    run_command(cfg, tmp_path / "run")
    run_command(cfg, tmp_path / "run")
    lines = (tmp_path / "run" / "retarget.jsonl").read_text().splitlines()
    assert [json.loads(line)["name"] for line in lines] == ["sphere00_move0__box00_move1"]
