"""What the quickstart's stage-1 representations reconstruct after a training budget, on held-out sequences.

Composes the quickstart's SDF and deformation stages exactly as the quickstart does
(`fourd.pipeline.quickstart.stage_overrides` on conf/train.yaml), plus any Hydra overrides given, trains each with
Lightning for a budget of ``--minutes`` (no validation, no checkpoints), then measures on ``--items`` items of the
test split (the first ones, or with ``--pick spread`` spread over the split so every body plan is in; issue 15's
table):

* frame-0 volumetric IoU of the decoded mesh (one extraction at ``--resolution``) against the ground-truth
  occupancy (the item's 4,096 uniform points, as the issue measured it, and `box_iou_from_meshes`: the same volume
  ratio estimated from 40,000 points, half of them in the ground truth's box, for a shape that holds only a few
  uniform points), and its Chamfer-L1 (`fourd.eval.metrics.iou_from_mesh`, `chamfer_l1`); beside them the IoU of the
  field's own sign (SDF < 0) on the occupancy points, which needs no mesh;
* the correspondence error (`correspondence_error`, with the ground-truth faces) of the ground-truth frame-0
  vertices (the whole mesh) skinned by the motion encoded from the item's sampled vertex tracks, beside the same
  error for holding frame 0 still;
* the same ratio (skinned / still) on the sequences whose root stays in place: the centroid never travels more than
  ``--in-place`` (0.15) of the frame-0 bounding-box diagonal (idle, wave, peck, ...);
* skinning parts in use: parts that are the strongest weight of at least 1% of the mesh's vertices (mean per item,
  and the fewest over the items of each body plan).

Each number is the mean over items; the table shows mean ± std over ``--seeds``, for every ``--splits`` entry:
``sequence`` is the cached split (identities seen in training, other motions), ``identity`` splits by identity
(``dataset.split.group_by=identity``: identities never seen in training), made in memory from the same cache so
no split file is rewritten. It also prints where a training step's time goes (one profiled pass of
``--profile-steps`` steps on a fresh network: data loading, encoder, plane auto-encoder, decoder MLP, backward for
the SDF; data, skinning predictor, motion encoder, transformation decoder + skinning, backward for the deformation).

The budget's clock (``--clock``): ``cpu`` (the default) counts the training process's CPU time
(``time.process_time()``) divided by the torch thread count. On a machine shared with other jobs a wall-clock
budget buys whatever the other jobs leave over, so the same setting trains for a different number of steps from one
run to the next and two settings compared side by side are not given the same work; CPU time per thread is what
the training did, and on an idle machine it equals the wall time of the same run. ``wall`` is the plain wall clock.
The steps each run made are printed beside its numbers.

    python benchmarks/stage1_quality.py --minutes 2 --seeds 0 1 2
    python benchmarks/stage1_quality.py --stages sdf --minutes 3 --sdf model.net.plane_resolution=64
    python benchmarks/stage1_quality.py --stages deformation --deformation model.skinning_temperature=0.5

Generates and preprocesses the quickstart data on first use (as the quickstart does). Run it under ``nice``.
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import re
import sys
import time
from pathlib import Path

import hydra
import lightning as L
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import fourd.config  # noqa: E402,F401  (registers the config schemas)
from fourd.data.datamodule import SPLITS, FourDDataModule, FourDDataset  # noqa: E402
from fourd.data.preprocess import make_split  # noqa: E402
from fourd.eval.metrics import box_iou_from_meshes, chamfer_l1, correspondence_error, iou_from_mesh  # noqa: E402
from fourd.ops.mesh_sdf import interpolate_surface, sample_surface  # noqa: E402
from fourd.pipeline.quickstart import stage_overrides  # noqa: E402


def quickstart_config(stage: str, overrides) -> "OmegaConf":
    """The train config of the quickstart's ``stage`` with ``overrides`` on top; data paths made absolute."""
    q = OmegaConf.load(ROOT / "conf" / "quickstart.yaml")
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", [*stage_overrides(q, stage), *overrides])
    for key in ("data_dir", "cache_dir"):
        cfg.dataset[key] = str(ROOT / cfg.dataset[key])
    return cfg


def datamodule(cfg, group_by: str, seed: int) -> FourDDataModule:
    """The stage's data module; ``group_by`` other than the cached split's is made in memory from the same cache."""
    dm = FourDDataModule(cfg.dataset, seed=seed, progress=False)
    dm.setup()
    if group_by == cfg.dataset.split.group_by:
        return dm
    index = json.loads((dm.cache_dir / "index.json").read_text())
    split_cfg = copy.copy(dm.cfg.split)
    split_cfg.group_by = group_by
    key = "name" if group_by == "sequence" else "identity"
    groups = make_split(sorted({s[key] for s in index["sequences"]}), split_cfg)
    lookup = {g: part for part, gs in groups.items() for g in gs}
    for part in SPLITS:
        names = [i for s in index["sequences"] if lookup[s[key]] == part for i in s["items"]]
        dm.datasets[part] = FourDDataset(dm.cache_dir / "items", names, sdf_points=dm.cfg.sdf_points_per_item,
                                         occupancy_points=dm.cfg.occupancy_points_per_item,
                                         train=part == "train", seed=seed, in_memory=dm.cfg.in_memory)
    return dm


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


def train_stage(cfg, dm, *, seconds: float, clock: str, max_steps: int = -1):
    """Build the stage's module from ``cfg`` and train it for the budget; returns (module, info)."""
    L.seed_everything(int(cfg.seed), workers=True)
    module = hydra.utils.instantiate(cfg.model)
    budget = Budget(seconds, clock)
    trainer = L.Trainer(accelerator="cpu", devices=1, precision=cfg.hardware.precision, max_epochs=-1,
                        max_steps=max_steps, limit_val_batches=0, num_sanity_val_steps=0, logger=False,
                        enable_checkpointing=False, enable_progress_bar=False, enable_model_summary=False,
                        gradient_clip_val=cfg.trainer.gradient_clip_val, callbacks=[budget])
    wall0 = time.perf_counter()
    trainer.fit(module, datamodule=dm)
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
        weights = timed("skinning predictor", lambda: net.skinning_weights(v0))
        centers = net.part_centers(v0, weights)
        motion = timed("motion encoder", lambda: net.encode_motion(verts, centers, weights=weights))
        pred = timed("transformation decoder + skinning", lambda: net.deform(
            v0, weights, centers, net.decode_transforms(motion, batch["times"], centers=centers)))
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


# ------------------------------------------------------------------------------------------------------ metrics
def body_plan(name: str) -> str:
    return re.match(r"[A-Za-z]+", name).group(0)


def pick_items(ds, count: int, how: str) -> list:
    """Indices of ``count`` items of ``ds``: the first ones, or spread evenly over the split."""
    count = min(count, len(ds))
    if how == "first":
        return list(range(count))
    return sorted({int(i) for i in np.linspace(0, len(ds) - 1, count).round()})


def evaluate_sdf(net, ds, items, resolution: int, points: int, box_points: int = 40_000) -> dict:
    rng = np.random.default_rng(0)
    ious, box_ious, chamfers, signs, empty = [], [], [], [], 0
    for i in items:
        a = ds.get_arrays(i)
        v0 = torch.as_tensor(a["mesh_vertices"][:1, a["vertex_indices"]])  # (1, V, 3)
        shape = net.encode(v0)[0]
        gt_v, faces = a["mesh_vertices"][0].astype(np.float64), a["faces"]
        with torch.inference_mode():  # the field's own sign on the occupancy points, no mesh (as sdf_capacity.py)
            occ_pred = net.sdf_from_latent(shape[None], torch.as_tensor(a["occupancy_points"][:1]))[0].numpy() < 0
        occ_gt = a["occupancy"][0] > 0.5
        signs.append(float((occ_pred & occ_gt).sum() / max((occ_pred | occ_gt).sum(), 1)))
        v, f = net.extract_mesh(shape, resolution=resolution)
        if len(f) == 0:
            ious.append(0.0)
            box_ious.append(0.0)
            chamfers.append(1.0)  # no surface: the cube's size as the error (as SDFModule's validation)
            empty += 1
            continue
        v = np.asarray(v, np.float64)
        ious.append(iou_from_mesh(v, f, a["occupancy_points"][0], a["occupancy"][0]))
        box_ious.append(box_iou_from_meshes(v, f, gt_v, faces, num_points=box_points, rng=rng))
        pred_pts = interpolate_surface(v, f, *sample_surface(v, f, points, rng))
        gt_pts = interpolate_surface(gt_v, faces, *sample_surface(gt_v, faces, points, rng))
        chamfers.append(chamfer_l1(pred_pts, gt_pts))
    return {"iou": float(np.mean(ious)), "box_iou": float(np.mean(box_ious)), "chamfer_l1": float(np.mean(chamfers)), "sign_iou": float(np.mean(signs)),
            "no_surface": empty,
            "sdf_items": [{"name": ds.names[i], "iou": a, "chamfer_l1": c} for i, a, c in zip(items, ious, chamfers)]}


def evaluate_deformation(net, ds, indices, in_place: float) -> dict:
    errs, still, ratios_in_place, parts, per_plan, items = [], [], [], [], {}, []
    with torch.inference_mode():
        for i in indices:
            a = ds.get_arrays(i)
            verts = torch.as_tensor(a["mesh_vertices"][:, a["vertex_indices"]])[None]  # (1, T, V, 3)
            v0 = verts[:, 0]
            motion = net.encode(verts, net.rig(v0))  # (1, K, D), as Stage1.encode
            gt = a["mesh_vertices"].astype(np.float64)  # (T, M, 3)
            mesh_v0 = torch.as_tensor(a["mesh_vertices"][0])[None]  # the full mesh, rigged from itself (Stage1.animate)
            rig = net.rig(mesh_v0)
            pred = net.animate(mesh_v0, motion, torch.as_tensor(a["times"])[None], rig)[0]
            w = rig.weights[0]
            err = float(correspondence_error(pred.numpy(), gt, a["faces"]).mean())
            hold = float(correspondence_error(np.repeat(gt[:1], len(gt), 0), gt, a["faces"]).mean())
            errs.append(err)
            still.append(hold)
            travel = np.linalg.norm(gt.mean(1) - gt[0].mean(0), axis=-1).max() / np.linalg.norm(np.ptp(gt[0], axis=0))
            items.append({"name": ds.names[i], "correspondence": err, "hold_still": hold, "travel": float(travel)})
            if travel <= in_place:
                ratios_in_place.append(err / max(hold, 1e-12))
            share = np.bincount(w.argmax(-1).numpy(), minlength=w.shape[-1]) / w.shape[0]
            used = int((share >= 0.01).sum())
            parts.append(used)
            plan = body_plan(ds.names[i])
            per_plan[plan] = min(per_plan.get(plan, used), used)
    return {"correspondence": float(np.mean(errs)), "hold_still": float(np.mean(still)),
            "in_place_ratio": float(np.mean(ratios_in_place)) if ratios_in_place else float("nan"),
            "in_place_items": len(ratios_in_place), "parts_used": float(np.mean(parts)),
            "parts_used_min_per_plan": per_plan, "deformation_items": items}


# ------------------------------------------------------------------------------------------------------ table
ROWS = [
    ("iou", "frame-0 IoU ↑", "{:.3f}"),
    ("box_iou", "... the same IoU, estimated with points concentrated around the ground truth (less noise)", "{:.3f}"),
    ("chamfer_l1", "frame-0 Chamfer-L1 ↓", "{:.4f}"),
    ("sign_iou", "... IoU of the field's sign (SDF < 0) on the same points, no mesh", "{:.3f}"),
    ("correspondence", "correspondence error ↓", "{:.4f}"),
    ("hold_still", "... holding frame 0 still", "{:.4f}"),
    ("in_place_ratio", "in-place sequences: error / holding still ↓", "{:.2f}"),
    ("parts_used", "skinning parts in use (mean per item)", "{:.1f}"),
    ("sdf_steps", "SDF steps in the budget", "{:.0f}"),
    ("deformation_steps", "deformation steps in the budget", "{:.0f}"),
]


def cell(values, fmt: str) -> str:
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if not len(v):
        return "-"
    return f"{fmt.format(v.mean())} ± {fmt.format(v.std(ddof=1) if len(v) > 1 else 0.0)}"


def table(results: dict, seeds) -> str:
    splits = list(results)
    lines = [f"| {len(seeds)} seeds | " + " | ".join(f"split by {s}" for s in splits) + " |",
             "| --- |" + " ---: |" * len(splits)]
    for key, label, fmt in ROWS:
        if not any(key in r for runs in results.values() for r in runs):
            continue
        lines.append(f"| {label} | " + " | ".join(cell([r.get(key) for r in results[s]], fmt) for s in splits) + " |")
    for s in splits:
        plans = {}
        for r in results[s]:
            for plan, n in r.get("parts_used_min_per_plan", {}).items():
                plans.setdefault(plan, []).append(n)
        if plans:
            lines.append(f"\nfewest parts in use per body plan, split by {s} (min over items, mean over seeds): "
                         + ", ".join(f"{p} {np.mean(v):.1f}" for p, v in sorted(plans.items())))
    return "\n".join(lines)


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


def measure_checkpoints(args, configs) -> None:
    """The table's rows for trained checkpoints, on the cached (sequence) split's test items."""
    from fourd.pipeline.stage1 import Stage1

    stage1 = Stage1.from_checkpoints(*args.checkpoints)
    cfg = next(iter(configs.values()))
    test = datamodule(cfg, "sequence", 0).dataset("test")
    items = pick_items(test, args.items, args.pick)
    row = {"checkpoints": [str(p) for p in args.checkpoints], "items": len(items)}
    row.update(evaluate_sdf(stage1.sdf, test, items, args.resolution, args.chamfer_points))
    row.update(evaluate_deformation(stage1.deformation, test, items, args.in_place))
    print(json.dumps({k: v for k, v in row.items() if not k.endswith("_items")}), flush=True)
    print(table({"sequence": [row]}, [0]))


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
    ap.add_argument("--checkpoints", nargs=2, type=Path, default=None, metavar=("SDF", "DEFORMATION"),
                    help="no training: measure these trained stage-1 checkpoints (e.g. a quickstart run's) on the "
                         "cached test split")
    args = ap.parse_args()
    for name in ("lightning", "lightning.pytorch", "lightning.fabric"):
        logging.getLogger(name).setLevel(logging.ERROR)

    configs = {s: quickstart_config(s, getattr(args, s)) for s in args.stages}
    threads = args.threads or int(next(iter(configs.values())).hardware.threads or torch.get_num_threads())
    torch.set_num_threads(threads)
    torch.set_flush_denormal(bool(next(iter(configs.values())).hardware.flush_denormal))
    print(f"# stages {args.stages}, {args.minutes} min of {args.clock} clock each, {threads} threads, seeds "
          f"{args.seeds}, splits {args.splits}; overrides sdf {args.sdf} deformation {args.deformation}", flush=True)
    if args.compare_steps:
        return compare_steps(args)
    if args.checkpoints:
        return measure_checkpoints(args, configs)
    if args.profile_steps:
        for stage, cfg in configs.items():
            prof = profile_steps(stage, cfg, datamodule(cfg, cfg.dataset.split.group_by, 0), args.profile_steps,
                                 args.clock)
            print(json.dumps({"profile": stage, f"{args.clock}_ms_per_step": prof}), flush=True)
    results = {s: [] for s in args.splits}
    for split in args.splits:
        for seed in args.seeds:
            row = {"split": split, "seed": seed, "sdf_overrides": args.sdf, "deformation_overrides": args.deformation,
                   "minutes": args.minutes, "clock": args.clock}
            for stage, base in configs.items():
                cfg = copy.deepcopy(base)
                cfg.seed = seed
                dm = datamodule(cfg, split, seed)
                minutes = args.minutes_deformation if stage == "deformation" and args.minutes_deformation else args.minutes
                module, info = train_stage(cfg, dm, seconds=60 * minutes, clock=args.clock,
                                           max_steps=args.max_steps)
                row[f"{stage}_steps"] = info["steps"]
                row[f"{stage}_train"] = info
                test = dm.dataset("test")
                items = pick_items(test, args.items, args.pick)
                row["items"] = len(items)
                if stage == "sdf":
                    row.update(evaluate_sdf(module.net, test, items, args.resolution, args.chamfer_points))
                else:
                    row.update(evaluate_deformation(module.net, test, items, args.in_place))
            results[split].append(row)
            print(json.dumps({k: v for k, v in row.items() if not k.endswith("_items")}), flush=True)
            if args.json is not None:
                with open(args.json, "a") as fh:
                    fh.write(json.dumps(row) + "\n")
    print(table(results, args.seeds))


if __name__ == "__main__":
    main()
