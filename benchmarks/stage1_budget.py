"""What the quickstart's stage-1 representations reconstruct after a training budget, on held-out sequences.

Composes the quickstart's SDF and deformation stages exactly as the quickstart does
(`fourd.pipeline.quickstart.stage_overrides` on conf/train.yaml), plus any Hydra overrides given, trains each with
Lightning for a budget of ``--minutes`` (no validation, no checkpoints), then measures ``--items`` items of the test
split with the package's stage-1 quality measurement (`fourd.eval.stage1_quality`: the figures of
``evaluate.py command=stage1_quality``, which measures trained checkpoints), for every ``--splits`` entry and seed.
The table shows mean ± std over ``--seeds``. It also prints where a training step's time goes (one profiled pass of
``--profile-steps`` steps on a fresh network: data loading, encoder, plane auto-encoder, decoder MLP, backward for
the SDF; data, skinning predictor, motion code, transforms + skinning, backward for the deformation).

The budget's clock (``--clock``): ``cpu`` (the default) counts the training process's CPU time
(``time.process_time()``) divided by the torch thread count. On a machine shared with other jobs a wall-clock
budget buys whatever the other jobs leave over, so the same setting trains for a different number of steps from one
run to the next and two settings compared side by side are not given the same work; CPU time per thread is what
the training did, and on an idle machine it equals the wall time of the same run. ``wall`` is the plain wall clock.
The steps each run made are printed beside its numbers.

    python benchmarks/stage1_budget.py --minutes 2 --seeds 0 1 2
    python benchmarks/stage1_budget.py --stages sdf --minutes 3 --sdf model.net.plane_resolution=64
    python benchmarks/stage1_budget.py --stages deformation --deformation model.net.skinning_temperature=0.5

Generates and preprocesses the quickstart data on first use (as the quickstart does). Run it under ``nice``.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import time
from pathlib import Path

import hydra
import lightning as L
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

import fourd.config  # noqa: F401  (registers the config schemas)
from fourd.eval.stage1_quality import evaluate_deformation, evaluate_sdf, format_table, pick_items, split_datamodule
from fourd.pipeline.quickstart import stage_overrides

ROOT = Path(__file__).resolve().parents[1]


def quickstart_config(stage: str, overrides) -> "OmegaConf":
    """The train config of the quickstart's ``stage`` with ``overrides`` on top; data paths made absolute."""
    q = OmegaConf.load(ROOT / "conf" / "quickstart.yaml")
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", [*stage_overrides(q, stage), *overrides])
    for key in ("data_dir", "cache_dir"):
        cfg.dataset[key] = str(ROOT / cfg.dataset[key])
    return cfg


def datamodule(cfg, group_by: str, seed: int):
    """The stage's data module, its split grouped by ``group_by`` (`fourd.eval.stage1_quality.split_datamodule`)."""
    return split_datamodule(cfg.dataset, group_by, seed)


class Budget(L.Callback):
    """Stops training once ``seconds`` of the clock are spent (checked after every step).

    ``clock="cpu"``: this process's CPU time divided by torch's intra-op thread count (see the module docstring);
    ``"wall"``: wall time.
    """

    def __init__(self, seconds: float, clock: str = "cpu"):
        if clock not in ("cpu", "wall"):
            raise ValueError(f"clock must be 'cpu' or 'wall', got {clock!r}")
        self.seconds, self.clock = float(seconds), clock
        self.start = None

    def now(self) -> float:
        if self.clock == "wall":
            return time.perf_counter()
        return time.process_time() / torch.get_num_threads()

    def spent(self) -> float:
        return self.now() - self.start

    def on_train_start(self, trainer, module) -> None:
        self.start = self.now()

    def on_train_batch_end(self, trainer, module, outputs, batch, batch_idx) -> None:
        if self.spent() >= self.seconds:
            trainer.should_stop = True


#: the config's callbacks that shape training itself (the others draw or save, which the budget leaves out)
TRAINING_CALLBACKS = ("fourd.callbacks.bypass.BypassSchedule",)


def scale_schedule(cfg, scale: float) -> None:
    """``scale`` times the stage's epochs, with its schedule stretched to match: the learning-rate steps and the
    SDF's bypass epochs (in place on ``cfg``)."""
    cfg.trainer.max_epochs = max(1, int(round(cfg.trainer.max_epochs * scale)))
    if cfg.model.get("scheduler") is not None and "step_size" in cfg.model.scheduler:
        cfg.model.scheduler.step_size = max(1, int(round(cfg.model.scheduler.step_size * scale)))
    bypass = (cfg.get("callbacks") or {}).get("sdf_bypass")
    if bypass is not None:
        bypass.epochs = max(1, int(round(bypass.epochs * scale)))


def train_stage(cfg, dm, *, seconds: float, clock: str, max_steps: int = -1, max_epochs: int = -1,
                save: Path = None):
    """Build the stage's module from ``cfg`` and train it for the budget (or ``max_epochs``), with the config's
    training schedules (`TRAINING_CALLBACKS`); ``save``: write the trained checkpoint there (readable by
    ``evaluate.py`` and stage 2). Returns (module, info)."""
    L.seed_everything(int(cfg.seed), workers=True)
    module = hydra.utils.instantiate(cfg.model)
    module.set_run_config(OmegaConf.to_container(cfg, resolve=True))
    budget = Budget(seconds, clock)
    schedules = [hydra.utils.instantiate(node) for node in (cfg.get("callbacks") or {}).values()
                 if node is not None and node.get("_target_") in TRAINING_CALLBACKS]
    trainer = L.Trainer(accelerator="cpu", devices=1, precision=cfg.hardware.precision, max_epochs=max_epochs,
                        max_steps=max_steps, limit_val_batches=0, num_sanity_val_steps=0, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        gradient_clip_val=cfg.trainer.gradient_clip_val, callbacks=[budget, *schedules])
    wall0 = time.perf_counter()
    trainer.fit(module, datamodule=dm)
    if save is not None:
        save.parent.mkdir(parents=True, exist_ok=True)
        trainer.save_checkpoint(save)
    module.eval().requires_grad_(False)
    info = {"steps": int(trainer.global_step), "epochs": int(trainer.current_epoch),
            "budget_clock_s": round(budget.spent(), 1), "wall_s": round(time.perf_counter() - wall0, 1)}
    return module, info


# ------------------------------------------------------------------------------------------------------ step time
CLOCK = {"cpu": lambda: time.process_time() / torch.get_num_threads(), "wall": time.perf_counter}


def _timed(times: dict, key: str, fn, clock: str):
    t0 = CLOCK[clock]()
    out = fn()
    times[key] = times.get(key, 0.0) + CLOCK[clock]() - t0
    return out


def profile_steps(stage: str, cfg, dm, steps: int, clock: str = "cpu") -> dict:
    """Milliseconds of ``clock`` per training step by part, on a fresh module (one warm-up step not counted); with
    ``hardware.precision=bf16-mixed`` the forward runs under bf16 autocast, as Lightning runs it."""
    module = hydra.utils.instantiate(cfg.model)
    module.train()
    net = module.net
    opt = hydra.utils.instantiate(cfg.model.optimizer)(module.parameters())
    bf16 = str(cfg.hardware.precision).startswith("bf16")
    times: dict = {}

    def timed(key, fn):
        return _timed(times, key, fn, clock)

    def forward(batch):
        if stage == "sdf":
            v0 = batch["vertices"][:, 0]
            planes = timed("encoder", lambda: net.encoder(v0))
            decoded = timed("plane auto-encoder",
                            lambda: net.decode_planes(net.autoencoder.encode(planes)[:, :net.latent_dim]))
            pred = timed("decoder MLP", lambda: net.sdf(decoded, batch["sdf_points"]))
            return (pred - batch["sdf_values"]).abs().mean()
        verts = batch["vertices"]
        v0 = verts[:, 0]
        rig = timed("skinning predictor", lambda: net.rig(v0))
        motion = timed("motion code", lambda: net.encode(verts, rig))
        pred = timed("transforms + skinning", lambda: net.deform(
            v0, rig.weights, rig.centers, net.decode_transforms(motion, batch["times"], centers=rig.centers)))
        return (pred - verts).norm(dim=-1).mean()

    def backward(loss):
        opt.zero_grad()
        loss.backward()
        opt.step()

    loader = iter(dm.train_dataloader())
    for step in range(steps + 1):
        if step == 1:
            times.clear()
        try:
            batch = timed("data", lambda: next(loader))
        except StopIteration:
            loader = iter(dm.train_dataloader())
            batch = timed("data", lambda: next(loader))
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = forward(batch)
        timed("backward + optimizer", lambda: backward(loss))
    out = {k: round(1e3 * v / steps, 1) for k, v in times.items()}
    out["total"] = round(1e3 * sum(times.values()) / steps, 1)
    return out


def compare_steps(args) -> None:
    """Step times of several variants of one stage, measured in turn (round-robin) so they share the machine's load."""
    stage = args.stages[0]
    variants = [v.split() for v in args.compare_steps]
    configs = [quickstart_config(stage, [*getattr(args, stage), *v]) for v in variants]
    modules = [datamodule(c, c.dataset.split.group_by, 0) for c in configs]
    runs = [[] for _ in variants]
    for _ in range(args.rounds):
        for i, (cfg, dm) in enumerate(zip(configs, modules)):
            runs[i].append(profile_steps(stage, cfg, dm, max(args.profile_steps, 1), args.clock))
    base = None
    for v, r in zip(args.compare_steps, runs):
        median = {k: float(np.median([x[k] for x in r])) for k in r[0]}
        base = base or median["total"]
        print(json.dumps({"variant": v or "(quickstart)", f"{args.clock}_ms_per_step": median,
                          "ratio_to_first": round(median["total"] / base, 3)}), flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--stages", nargs="+", default=["sdf", "deformation"], choices=["sdf", "deformation"])
    ap.add_argument("--minutes", type=float, default=2.0, help="training budget per stage, minutes of --clock")
    ap.add_argument("--clock", default="cpu", choices=["cpu", "wall"])
    ap.add_argument("--max-steps", type=int, default=-1, help="also stop after this many steps (-1: budget only)")
    ap.add_argument("--threads", type=int, default=0,
                    help="torch threads (0: the config's hardware.threads); 1 on a busy machine, where a thread "
                         "that waits for a descheduled peer still spends CPU time")
    ap.add_argument("--minutes-deformation", type=float, default=None, help="the deformation's budget (default --minutes)")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--splits", nargs="+", default=["sequence", "identity"], choices=["sequence", "identity"])
    ap.add_argument("--items", type=int, default=12, help="N test items")
    ap.add_argument("--pick", default="first", choices=["first", "spread"],
                    help="the first N test items (sorted by name: the first body plans only), or N spread evenly "
                         "over the split (every body plan)")
    ap.add_argument("--resolution", type=int, default=128, help="mesh extraction grid")
    ap.add_argument("--chamfer-points", type=int, default=10000)
    ap.add_argument("--in-place", type=float, default=0.15, help="root travel / frame-0 diagonal of an in-place item")
    ap.add_argument("--profile-steps", type=int, default=5, help="0: no step-time breakdown")
    ap.add_argument("--sdf", nargs="*", default=[], help="Hydra overrides of the SDF stage")
    ap.add_argument("--deformation", nargs="*", default=[], help="Hydra overrides of the deformation stage")
    ap.add_argument("--json", type=Path, default=None, help="append every run's numbers to this JSON-lines file")
    ap.add_argument("--compare-steps", nargs="+", default=None, metavar="OVERRIDES",
                    help="only compare step times: one quoted, space-separated override list per variant of the first "
                         "--stages stage (\"\" is the quickstart's), profiled in turn for --rounds rounds; prints "
                         "each variant's median ms per step and its ratio to the first")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--scale", type=float, default=None,
                    help="train each stage for this many times its config's epochs, the learning-rate steps and the "
                         "bypass epochs stretched with it, instead of a --minutes budget")
    ap.add_argument("--item-sets", nargs="+", default=None, metavar="SPLIT:PICK:N",
                    help="measure these item sets (e.g. test:first:12 test:spread:16 train:spread:16) instead of "
                         "--items / --pick on the test split; one result line per set")
    ap.add_argument("--save", type=Path, default=None, help="keep each trained checkpoint in this folder")
    args = ap.parse_args()
    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.ERROR)

    configs = {s: quickstart_config(s, getattr(args, s)) for s in args.stages}
    if args.scale is not None:
        for cfg in configs.values():
            scale_schedule(cfg, args.scale)
    item_sets = [(part, pick, int(n)) for part, pick, n in (x.split(":") for x in args.item_sets or
                                                             [f"test:{args.pick}:{args.items}"])]
    threads = args.threads or int(next(iter(configs.values())).hardware.threads or torch.get_num_threads())
    torch.set_num_threads(threads)
    torch.set_flush_denormal(bool(next(iter(configs.values())).hardware.flush_denormal))
    print(f"# stages {args.stages}, {args.minutes} min of {args.clock} clock each, {threads} threads, seeds "
          f"{args.seeds}, splits {args.splits}; overrides sdf {args.sdf} deformation {args.deformation}", flush=True)
    if args.compare_steps:
        return compare_steps(args)
    if args.profile_steps:
        for stage, cfg in configs.items():
            prof = profile_steps(stage, cfg, datamodule(cfg, cfg.dataset.split.group_by, 0), args.profile_steps,
                                 args.clock)
            print(json.dumps({"profile": stage, f"{args.clock}_ms_per_step": prof}), flush=True)
    results = {}
    for split in args.splits:
        for seed in args.seeds:
            rows = [{"split": split, "seed": seed, "items_from": f"{part}:{pick}:{n}", "scale": args.scale,
                     "sdf_overrides": args.sdf, "deformation_overrides": args.deformation,
                     "minutes": None if args.scale else args.minutes, "clock": args.clock}
                    for part, pick, n in item_sets]
            for stage, base in configs.items():
                cfg = copy.deepcopy(base)
                cfg.seed = seed
                dm = datamodule(cfg, split, seed)
                minutes = args.minutes_deformation if stage == "deformation" and args.minutes_deformation else args.minutes
                save = None if args.save is None else args.save / f"{stage}_{split}_seed{seed}.ckpt"
                module, info = train_stage(cfg, dm, seconds=float("inf") if args.scale else 60 * minutes,
                                           clock=args.clock, max_steps=args.max_steps,
                                           max_epochs=int(cfg.trainer.max_epochs) if args.scale else -1, save=save)
                for row, (part, pick, n) in zip(rows, item_sets):
                    ds = dm.dataset(part)
                    items = pick_items(ds, n, pick)
                    row[f"{stage}_steps"] = info["steps"]
                    row[f"{stage}_train"] = {**info, "checkpoint": None if save is None else str(save)}
                    row["items"] = len(items)
                    if stage == "sdf":
                        row.update(evaluate_sdf(module.net, ds, items, resolution=args.resolution,
                                                points=args.chamfer_points))
                    else:
                        row.update(evaluate_deformation(module.net, ds, items, in_place=args.in_place))
            for row in rows:
                results.setdefault(f"{split} {row['items_from']}", []).append(row)
                print(json.dumps({k: v for k, v in row.items() if not k.endswith("_items")}), flush=True)
                if args.json is not None:
                    with open(args.json, "a") as fh:
                        fh.write(json.dumps(row) + "\n")
    print(format_table(results, f"{len(args.seeds)} seeds"))


if __name__ == "__main__":
    main()
