"""A fast screen of stage-1 settings: train one stage in a plain loop for a CPU-time budget, measure train and test.

Composes the quickstart's SDF or deformation stage (`stage1_quality.quickstart_config`: the quickstart's own
experiment configs), plus any Hydra overrides given, and trains its module with ``module.losses`` and the
configured optimiser (learning rate, batch size, SDF points per shape all from the config; the StepLR scheduler is
stepped every ``--epoch-steps`` steps, as an epoch of the quickstart's 153 training items at batch 8). Unlike
``stage1_quality.py`` it holds every training item in memory and runs no Lightning loop, so a budget buys only
steps; use it to rank settings, and ``stage1_quality.py`` for the issue's whole table.

Measured on ``--items`` items spread over every body plan of the training and the test split:

* ``sdf``: the IoU of the decoded field's sign (SDF < 0, no mesh) against the ground-truth mesh's inside,
  estimated with `fourd.eval.metrics.box_iou` (points concentrated around the ground truth: a snake holds a few of
  the cube's uniform points);
* ``deformation``: ``stage1_quality.evaluate_deformation`` on the test items (correspondence error, holding
  still, in-place ratio, parts in use), and the correspondence error on the training items.

One JSON line per run; ``--json`` appends it to a file.

    python benchmarks/stage1_screen.py sdf --minutes 3 --seed 0
    python benchmarks/stage1_screen.py sdf --minutes 3 --bf16 model.net.ae_init=kaiming
    python benchmarks/stage1_screen.py sdf --minutes 3 --bypass-bottleneck       # what the 1-D bottleneck costs
    python benchmarks/stage1_screen.py deformation --minutes 2 model.net.latent_dim=64

Needs the quickstart's preprocessed cache (it makes it on first use). Nothing else may run while it runs: the
budget's clock is CPU time per torch thread, which counts a thread's waiting for a descheduled peer as work.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from stage1_quality import datamodule, evaluate_deformation, pick_items, quickstart_config  # noqa: E402

from fourd.eval.metrics import box_iou  # noqa: E402


def sdf_batches(ds, cfg, uniform_frac, g):
    """Endless training batches of the SDF stage from items held in memory; ``uniform_frac``: the share of each
    shape's SDF points drawn from its uniform samples (None: drawn from all samples, as the data module does)."""
    items = [ds.get_arrays(i) for i in range(len(ds))]
    verts = torch.stack([torch.as_tensor(a["mesh_vertices"][:1, a["vertex_indices"]]) for a in items]).float()
    points = torch.stack([torch.as_tensor(a["sdf_points"][0]) for a in items]).float()  # (I, P, 3)
    values = torch.stack([torch.as_tensor(a["sdf_values"][0]) for a in items]).float()  # (I, P)
    n_uniform = int(cfg.dataset.preprocess.num_uniform)
    batch, per = int(cfg.dataset.batch_size), int(cfg.dataset.sdf_points_per_item)
    while True:
        b = torch.randint(0, len(items), (batch,), generator=g)
        if uniform_frac is None:
            sel = torch.randint(0, points.shape[1], (batch, per), generator=g)
        else:
            nu = int(round(per * uniform_frac))
            sel = torch.cat([torch.randint(0, n_uniform, (batch, nu), generator=g),
                             torch.randint(n_uniform, points.shape[1], (batch, per - nu), generator=g)], 1)
        yield {"vertices": verts[b], "sdf_points": torch.gather(points[b], 1, sel[..., None].expand(-1, -1, 3)),
               "sdf_values": torch.gather(values[b], 1, sel)}


def deformation_batches(ds, cfg, g):
    items = [ds.get_arrays(i) for i in range(len(ds))]
    verts = torch.stack([torch.as_tensor(a["mesh_vertices"][:, a["vertex_indices"]]) for a in items]).float()
    times = torch.stack([torch.as_tensor(a["times"]) for a in items]).float()
    while True:
        b = torch.randint(0, len(items), (int(cfg.dataset.batch_size),), generator=g)
        yield {"vertices": verts[b], "times": times[b]}


class PlanesPassThrough(torch.nn.Module):
    """``--bypass-bottleneck``: stands in for the plane auto-encoder, so the SDF MLP reads the tri-plane encoder's
    planes as they are. A diagnostic of what the bottleneck costs, not a stage-1 model: there is no 1-D shape feature
    (the "latent" is the planes themselves), so nothing downstream can use it."""

    def encode(self, planes):
        return planes

    def decode(self, planes):
        return planes


def field_iou(net, ds, indices, num_points: int) -> list:
    """box_iou of the field's sign for each item (shape encoded from its frame-0 sampled vertices)."""
    rng = np.random.default_rng(0)
    out = []
    with torch.inference_mode():
        for i in indices:
            a = ds.get_arrays(i)
            latent = net.encode(torch.as_tensor(a["mesh_vertices"][:1, a["vertex_indices"]]).float())

            def inside(p):
                return net.sdf_from_latent(latent, torch.as_tensor(p, dtype=torch.float32)[None])[0].numpy() < 0

            out.append(box_iou(inside, a["mesh_vertices"][0], a["faces"], num_points=num_points, rng=rng))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stage", choices=["sdf", "deformation"])
    ap.add_argument("overrides", nargs="*", help="Hydra overrides of the stage's train config")
    ap.add_argument("--minutes", type=float, default=3.0, help="budget: CPU minutes per torch thread")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--items", type=int, default=16, help="items per split, spread over the body plans")
    ap.add_argument("--split", default="sequence", choices=["sequence", "identity"])
    ap.add_argument("--epoch-steps", type=int, default=20, help="steps per scheduler step")
    ap.add_argument("--bf16", action="store_true", help="bf16 autocast for the forward (as hardware.precision=bf16-mixed)")
    ap.add_argument("--uniform-frac", type=float, default=None, help="sdf: share of SDF points from the uniform samples")
    ap.add_argument("--bypass-bottleneck", action="store_true",
                    help="sdf diagnostic: the SDF MLP reads the encoder's planes, no plane auto-encoder (PlanesPassThrough)")
    ap.add_argument("--iou-points", type=int, default=60_000)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--save", type=Path, default=None,
                    help="write the trained module's config and state dict here (torch.save) for a closer look")
    args = ap.parse_intermixed_args()  # Hydra overrides may come before or after the options
    logging.getLogger("lightning").setLevel(logging.ERROR)
    torch.set_num_threads(args.threads)
    cfg = quickstart_config(args.stage, [*args.overrides, f"seed={args.seed}"])
    torch.set_flush_denormal(bool(cfg.hardware.flush_denormal))
    torch.manual_seed(args.seed)
    dm = datamodule(cfg, args.split, args.seed)
    g = torch.Generator().manual_seed(args.seed)
    train = dm.dataset("train")
    batches = (sdf_batches(train, cfg, args.uniform_frac, g) if args.stage == "sdf"
               else deformation_batches(train, cfg, g))
    module = hydra.utils.instantiate(cfg.model)
    if args.bypass_bottleneck:
        if args.stage != "sdf":
            ap.error("--bypass-bottleneck is an sdf option")
        module.net.autoencoder = PlanesPassThrough()
    opt = hydra.utils.instantiate(cfg.model.optimizer)(module.parameters())
    sched = hydra.utils.instantiate(cfg.model.scheduler)(opt) if cfg.model.get("scheduler") else None

    def clock():
        return time.process_time() / args.threads

    module.train()
    start, steps = clock(), 0
    while clock() - start < 60 * args.minutes:
        batch = next(batches)
        module.loop_epoch = steps / args.epoch_steps  # what an epoch-scheduled option reads (model.bypass_share)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=args.bf16):
            parts = module.losses(batch)
        loss = (parts[0] if isinstance(parts, tuple) else parts)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps += 1
        if sched is not None and steps % args.epoch_steps == 0:
            sched.step()
    module.eval()
    if args.save is not None:
        from omegaconf import OmegaConf
        torch.save({"config": OmegaConf.to_container(cfg.model, resolve=True), "state_dict": module.state_dict()},
                   args.save)
    row = {"stage": args.stage, "overrides": args.overrides, "seed": args.seed, "split": args.split, "bf16": args.bf16,
           "bypass_bottleneck": args.bypass_bottleneck,
           "uniform_frac": args.uniform_frac, "minutes": args.minutes, "steps": steps}
    test = dm.dataset("test")
    if args.stage == "sdf":
        for part, ds in (("train", train), ("test", test)):
            ious = field_iou(module.net, ds, pick_items(ds, args.items, "spread"), args.iou_points)
            row[f"{part}_iou"] = round(float(np.mean(ious)), 4)
            row[f"{part}_iou_items"] = [round(x, 3) for x in ious]
    else:
        with torch.inference_mode():
            fit = evaluate_deformation(module.net, train, pick_items(train, args.items, "spread"), 0.15)
            r = evaluate_deformation(module.net, test, pick_items(test, args.items, "spread"), 0.15)
        row["train_correspondence"] = round(fit["correspondence"], 5)
        row.update({k: (round(v, 5) if isinstance(v, float) else v) for k, v in r.items() if k != "deformation_items"})
    print(json.dumps(row), flush=True)
    if args.json is not None:
        with open(args.json, "a") as fh:
            fh.write(json.dumps(row) + "\n")


if __name__ == "__main__":
    main()
