"""Stage-1 and stage-2 systems through the real configs: every combination builds, fast_dev_run trains, resume
continues exactly, a non-finite loss stops cleanly, and each representation can overfit a shape / a motion."""

import json
import math

import hydra
import numpy as np
import pytest
import torch
import trimesh

from conftest import TINY_DEFORMATION, TINY_DIFFUSION, TINY_SDF, tiny_train_overrides
from fourd.pipeline.training import train
from fourd.checkpoints import CheckpointError
from fourd.nn.deformation import DeformationNet
from fourd.nn.motion import KeyframeMotion
from fourd.nn.shape import SDFNet
from fourd.stage1 import Stage1
from fourd.systems.base import NonFiniteLossError

MODELS = {"sdf": TINY_SDF, "deformation": TINY_DEFORMATION}
TINY_NETS = dict(plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=1, encoder_unet=False)


@pytest.mark.parametrize("model", ["sdf", "deformation", "diffusion"])
@pytest.mark.parametrize("dataset", ["synthetic", "synthetic_humans", "deformingthings4d", "dfaust"])
@pytest.mark.parametrize("task", ["unconditional", "pointcloud_conditional", "completion"])
def test_every_combination_instantiates(compose, model, dataset, task):
    over = [f"model={model}", f"dataset={dataset}", f"task={task}"]
    kwargs = {}
    if model == "diffusion":
        over += ["model.stage1.sdf=a", "model.stage1.deformation=b"]
        kwargs["stage1"] = Stage1(SDFNet(latent_dim=16, ae_channels=[8], decoder_layers=2, decoder_hidden=8, **TINY_NETS),
                                  DeformationNet(num_parts=4, motion=KeyframeMotion(keyframes=2), **TINY_NETS))
        if task == "completion":  # diffusion generates; completion is a stage-1 task
            with pytest.raises(Exception, match="condition"):
                hydra.utils.instantiate(compose("train", over).model, **kwargs)
            return
    module = hydra.utils.instantiate(compose("train", over + ["experiment=quickstart"] if model != "diffusion" else over).model,
                                     **kwargs)
    assert sum(p.numel() for p in module.parameters()) > 0
    if model != "diffusion":
        assert module.input_key == ("input_points" if task == "completion" else "vertices")


def test_paper_sizes_are_the_defaults(compose):
    from fourd.nn import count_parameters

    sdf = hydra.utils.instantiate(compose("train", ["model=sdf"]).model)
    dfm = hydra.utils.instantiate(compose("train", ["model=deformation"]).model)
    assert sdf.net.latent_dim == 256 and dfm.net.num_parts == 40 and dfm.net.latent_dim == 64
    assert count_parameters(sdf.net) > 10_000_000 and count_parameters(dfm.net) > 5_000_000
    cfg = compose("train", ["model=diffusion", "model.stage1.sdf=a", "model.stage1.deformation=b"])
    assert cfg.model.optimizer.lr == 1e-5 and cfg.dataset.batch_size == 16 and cfg.trainer.max_epochs == 4000
    assert "shape_dim" not in cfg.model and "latent_dim" not in cfg.model.prior  # read from the stage-1 networks
    cfg = compose("train", ["model=sdf"])
    assert cfg.model.optimizer.lr == 1e-4 and cfg.model.scheduler.step_size == 125 and cfg.trainer.max_epochs == 2000


@pytest.mark.parametrize("model", ["sdf", "deformation"])
def test_fast_dev_run(compose, tmp_path, anime_dir, model):
    cfg = compose("train", tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out")
                  + [f"model={model}", "debug=fast_dev_run"] + MODELS[model])
    result = train(cfg, tmp_path / "run")
    assert result["global_step"] == 1
    assert math.isfinite(result["metrics"]["train/loss"])


def test_fast_dev_run_completion(compose, tmp_path, dfaust_dir):
    for model in ("sdf", "deformation"):
        cfg = compose("train", tiny_train_overrides(dfaust_dir, tmp_path / "cache", tmp_path / "out", dataset="dfaust")
                      + [f"model={model}", "task=completion", "debug=fast_dev_run"] + MODELS[model])
        assert train(cfg, tmp_path / model)["global_step"] == 1


def test_resume_continues_steps_and_optimizer(compose, tmp_path, anime_dir):
    base = tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + ["model=sdf"] + TINY_SDF
    first = train(compose("train", base + ["trainer.max_epochs=2", "run_name=resume"]), tmp_path / "out" / "resume" / "a")
    ckpt = torch.load(first["last"], weights_only=True)
    assert ckpt["global_step"] == first["global_step"] > 0
    adam = ckpt["optimizer_states"][0]["state"]
    assert adam and all(int(s["step"]) == first["global_step"] for s in adam.values())
    second = train(compose("train", base + ["trainer.max_epochs=3", "run_name=resume", "ckpt_path=last"]),
                   tmp_path / "out" / "resume" / "b")
    steps_per_epoch = first["global_step"] // 2
    assert second["global_step"] == first["global_step"] + steps_per_epoch
    assert second["run_dir"] == first["run_dir"]  # resumed in its own run folder
    resumed = torch.load(second["last"], weights_only=True)
    assert all(int(s["step"]) == second["global_step"] for s in resumed["optimizer_states"][0]["state"].values())
    assert resumed["epoch"] == 2 and "fourd_config" in resumed


def test_last_checkpoint_follows_training_not_the_best_epoch(compose, tmp_path, anime_dir):
    # lr 0: the validation metric never improves after epoch 0, so the best checkpoint stays at epoch 0,
    # and last.ckpt must still hold the final epoch (Lightning's save_last alone would leave it at epoch 0)
    base = tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + ["model=sdf"] + TINY_SDF
    result = train(compose("train", base + ["trainer.max_epochs=3", "model.optimizer.lr=0.0"]), tmp_path / "run")
    best = torch.load(result["best"], weights_only=True)
    last = torch.load(result["last"], weights_only=True)
    assert best["epoch"] == 0
    assert last["global_step"] == result["global_step"] > best["global_step"]
    assert result["last"] == str(tmp_path / "run" / "checkpoints" / "last.ckpt")
    # every 2 epochs during training, and the final state at the end
    every2 = train(compose("train", base + ["trainer.max_epochs=3", "trainer.last_every_n_epochs=2"]), tmp_path / "r2")
    assert torch.load(every2["last"], weights_only=True)["global_step"] == every2["global_step"]
    with pytest.raises(ValueError, match="last_every_n_epochs"):
        train(compose("train", base + ["trainer.last_every_n_epochs=0"]), tmp_path / "r3")


def test_resume_from_run_folder_and_bad_path(compose, tmp_path, anime_dir):
    base = tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + ["model=deformation"] + TINY_DEFORMATION
    first = train(compose("train", base), tmp_path / "r1")
    again = train(compose("train", base + ["trainer.max_epochs=2", f"ckpt_path={tmp_path / 'r1'}"]), tmp_path / "r2")
    assert again["global_step"] == 2 * first["global_step"] and again["run_dir"] == str(tmp_path / "r1")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        train(compose("train", base + [f"ckpt_path={tmp_path / 'nope.ckpt'}"]), tmp_path / "r3")


def test_nan_loss_stops_and_keeps_last_good_checkpoint(compose, tmp_path, anime_dir, monkeypatch):
    base = tiny_train_overrides(anime_dir, tmp_path / "cache", tmp_path / "out") + ["model=sdf"] + TINY_SDF
    good = train(compose("train", base), tmp_path / "run")
    before = torch.load(good["last"], weights_only=True)["state_dict"]
    from fourd.systems.sdf import SDFModule

    real = SDFModule.losses

    def poisoned(self, batch):
        parts = real(self, batch)
        parts["loss"] = parts["loss"] * float("nan")
        return parts

    monkeypatch.setattr(SDFModule, "losses", poisoned)
    with pytest.raises(NonFiniteLossError, match="global step 3"):
        train(compose("train", base + ["trainer.max_epochs=2", f"ckpt_path={good['last']}"]), tmp_path / "run")
    after = torch.load(good["last"], weights_only=True)["state_dict"]
    assert all(torch.equal(before[k], after[k]) for k in before)


def test_validation_writes_tensorboard_images(tiny_checkpoints):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    tags = {}
    for stage in ("sdf", "deformation"):
        acc = EventAccumulator(str(tiny_checkpoints["root"] / stage / "tensorboard"))
        acc.Reload()
        tags[stage] = set(acc.Tags()["images"]) | set(acc.Tags()["scalars"])
    assert {"val/sdf_l1", "val/iou", "val/chamfer_l1", "train/loss_epoch", "lr-Adam"} <= tags["sdf"]
    assert not any(t.endswith("/lr") for t in tags["sdf"])  # the learning rate once, by the lr monitor
    assert {"val/correspondence", "val/sequence", "val/skinning"} <= tags["deformation"]


def test_checkpoints_load_strictly(tiny_checkpoints, tmp_path):
    from fourd.systems.deformation import DeformationModule
    from fourd.systems.sdf import SDFModule

    module = SDFModule.load_from_checkpoint(tiny_checkpoints["sdf"])
    assert isinstance(module, SDFModule) and not module.training
    assert module.hparams["_target_"] == "fourd.systems.sdf.SDFModule"  # the model config, saved as hyperparameters
    assert torch.load(tiny_checkpoints["sdf"], weights_only=True)["hyper_parameters"]["net"]["latent_dim"] == 16
    with pytest.raises(CheckpointError, match="expected a SDFModule"):
        SDFModule.load_from_checkpoint(tiny_checkpoints["deformation"])
    ckpt = torch.load(tiny_checkpoints["sdf"], weights_only=True)
    ckpt["state_dict"].pop(next(iter(ckpt["state_dict"])))
    torch.save(ckpt, tmp_path / "broken.ckpt")
    with pytest.raises(CheckpointError, match="do not match"):
        SDFModule.load_from_checkpoint(tmp_path / "broken.ckpt")
    (tmp_path / "junk.ckpt").write_bytes(b"junk")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        SDFModule.load_from_checkpoint(tmp_path / "junk.ckpt")
    with pytest.raises(FileNotFoundError):
        SDFModule.load_from_checkpoint(tmp_path / "missing")


def test_latents_detect_stale_checkpoints(tiny_checkpoints, tmp_path):
    from fourd.data.latent_file import latents_match, read_latents, write_latents

    root = tiny_checkpoints["root"] / "diffusion"
    latents = read_latents(root / "latents.npz")
    assert latents["train/shape"].shape[1] == 16 and latents["train/motion"].shape[1:] == (4, 8)
    assert latents["mean"].shape == (16 + 4 * 8,)
    stage1 = Stage1.from_checkpoints(tiny_checkpoints["sdf"], tiny_checkpoints["deformation"])
    assert latents["meta"]["stage1"] == stage1.fingerprint() and latents_match(root / "latents.npz", stage1.fingerprint())
    enc = {"train": {k.split("/")[1]: v for k, v in latents.items() if k.startswith("train/")}}
    write_latents(tmp_path / "z.npz", enc, stage1={"sdf": "0" * 64, "deformation": stage1.fingerprint()["deformation"]})
    assert not latents_match(tmp_path / "z.npz", stage1.fingerprint())  # encoded by another SDF checkpoint: stale
    (tmp_path / "bad.npz").write_bytes(b"PK\x03\x04 truncated")
    assert not latents_match(tmp_path / "bad.npz", stage1.fingerprint())
    with pytest.raises(ValueError, match="bad.npz"):
        read_latents(tmp_path / "bad.npz")


def test_encode_command(compose, tiny_checkpoints, anime_dir, tmp_path):
    from fourd.pipeline.commands import run_command

    base = [o for o in tiny_checkpoints["base"] if o.startswith("dataset")]
    cfg = compose("evaluate", base + ["command=encode", f"command.sdf={tiny_checkpoints['sdf']}",
                                      f"command.deformation={tiny_checkpoints['deformation']}",
                                      "command.decode_items=0"])
    result = run_command(cfg, tmp_path)
    assert result["counts"]["train"] > 0 and (tmp_path / "latents.npz").exists()
    assert json.loads((tmp_path / "summary.json").read_text())["latents"] == str(tmp_path / "latents.npz")


# ------------------------------------------------------------------------------------------------- overfitting
def _module(compose, model, extra):
    cfg = compose("train", [f"model={model}", "dataset=deformingthings4d"] + extra)
    return hydra.utils.instantiate(cfg.model)


@pytest.mark.slow
def test_sdf_overfits_one_shape(compose):
    """Through the bottleneck: the shape vector alone decodes the shape (IoU > 0.9)."""
    from fourd.config import PreprocessConfig
    from fourd.data import preprocess as pp
    from fourd.data.formats import MeshSequence
    from fourd.eval.reconstruction import iou_from_mesh
    torch.manual_seed(0)
    mesh = trimesh.creation.box(extents=[0.6, 0.3, 0.4]).subdivide().subdivide()
    seq = MeshSequence(np.asarray(mesh.vertices)[None].repeat(2, 0), mesh.faces)
    cfg = PreprocessConfig(num_frames=2, num_vertices=512, num_uniform=20000, num_surface=10000,
                           num_occupancy_points=20000, num_condition_points=8, num_input_points=8)
    item = pp.build_item(seq, np.array([0, 1]), "box", cfg)
    module = _module(compose, "sdf", ["model.net.latent_dim=32", "model.net.plane_channels=16", "model.net.plane_resolution=16",
                                      "model.net.encoder_hidden=32", "model.net.encoder_blocks=2", "model.net.encoder_unet=false",
                                      "model.net.ae_channels=[32,32]", "model.net.decoder_layers=4", "model.net.decoder_hidden=64"])
    v = torch.tensor(item["mesh_vertices"][:, item["vertex_indices"]])[None]
    points, values = torch.tensor(item["sdf_points"][0]), torch.tensor(item["sdf_values"][0])
    opt = torch.optim.Adam(module.parameters(), lr=2e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 150, eta_min=2e-4)
    for _ in range(150):
        sel = torch.randint(0, len(points), (2048,))
        loss = module.losses({"vertices": v, "sdf_points": points[sel][None], "sdf_values": values[sel][None]})["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    module.eval()
    verts, faces = module.net.extract_mesh(module.net.encode(v[:, 0])[0], resolution=40)
    iou = iou_from_mesh(verts, faces, item["occupancy_points"][0], item["occupancy"][0])
    assert iou > 0.9, iou


@pytest.mark.slow
def test_deformation_overfits_one_motion(compose):
    """A bending two-bone arm that also translates: mean correspondence error well under 1% of the cube side."""
    torch.manual_seed(0)
    mesh = trimesh.creation.cylinder(radius=0.06, height=0.7, sections=24)
    v = np.asarray(mesh.vertices) @ np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]]).T
    v = trimesh.remesh.subdivide_to_size(v, mesh.faces, 0.03)[0]
    w = 1 / (1 + np.exp(-v[:, 0] / 0.03))
    frames = []
    for t in np.linspace(0, 1, 16):
        a = 1.2 * t
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        frames.append((1 - w)[:, None] * v + w[:, None] * (v @ rot.T) + np.array([0.1 * t, 0.05 * t, 0]))
    verts = torch.tensor(np.stack(frames), dtype=torch.float32)[None][:, :, torch.randperm(len(v))[:512]]
    batch = {"vertices": verts, "times": torch.linspace(0, 1, 16)[None]}
    module = _module(compose, "deformation", ["model.net.num_parts=4", "model.net.motion.latent_dim=16",
                                              "model.net.plane_channels=16", "model.net.plane_resolution=16",
                                              "model.net.encoder_hidden=32", "model.net.encoder_blocks=2",
                                              "model.net.encoder_unet=false", "model.net.classifier_hidden=[32]",
                                              "model.net.motion.decoder_layers=4", "model.net.motion.decoder_hidden=64"])
    opt = torch.optim.Adam(module.parameters(), lr=3e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, 300, eta_min=1e-4)
    for _ in range(300):
        loss = module.losses(batch)[0]["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
    with torch.no_grad():
        err = module.losses(batch)[0]["correspondence"]
    assert err < 0.005, float(err)  # 0.5% of the unit cube's side


def test_configure_torch_flushes_denormals_only_when_asked():
    """hardware.flush_denormal: a float below 1e-38 becomes 0 after configure_torch with it on, and survives with it
    off; threads are set when given."""
    from omegaconf import OmegaConf

    from fourd.pipeline.training import configure_torch

    before = torch.get_num_threads()
    try:
        configure_torch(OmegaConf.create({"threads": None, "flush_denormal": False}))
        tiny = torch.tensor([1e-39], dtype=torch.float32)  # made with flushing off (earlier tests may have set it)
        assert float(tiny * 1.0) > 0
        configure_torch(OmegaConf.create({"threads": 1, "flush_denormal": True}))
        if torch.backends.cpu.get_cpu_capability() != "DEFAULT":  # x86 with SSE3 and up: flushing is supported
            assert float(tiny * 1.0) == 0.0
        assert torch.get_num_threads() == 1
    finally:
        torch.set_flush_denormal(False)
        torch.set_num_threads(before)
