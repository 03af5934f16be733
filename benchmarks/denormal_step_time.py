"""Time of an SDF training step on trained weights, with denormal floats flushed to zero and without.

A trained SDF MLP (softplus with beta 100) sends floats below 1e-38 (denormals) through its backward pass, and on
x86 CPUs every arithmetic op on a denormal takes ~100x longer; ``hardware.flush_denormal`` (default true) turns
them into zeros (``torch.set_flush_denormal``). This loads an SDF checkpoint (a quickstart run's
``sdf/checkpoints/best-*.ckpt``; without one, the freshly initialised network), builds a batch of the quickstart's
training items, and times ``--steps`` training steps (loss, backward, Adam) in alternating rounds with the setting
off and on, starting each round from the checkpoint's weights. Prints the median milliseconds per step of each and
their ratio.

    python benchmarks/denormal_step_time.py --checkpoint outputs/quickstart/<run>/sdf/checkpoints/best-0082.ckpt

Needs the quickstart's preprocessed cache. Run it on an otherwise idle machine.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from stage1_quality import datamodule, quickstart_config  # noqa: E402

from fourd.systems.sdf import SDFModule  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoint", type=Path, default=None, help="an SDF checkpoint (default: fresh weights)")
    ap.add_argument("--steps", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cfg = quickstart_config("sdf", [])
    if args.checkpoint is not None:
        module = SDFModule.load_from_checkpoint(args.checkpoint)
    else:
        module = hydra.utils.instantiate(cfg.model)
    module.train()
    start = copy.deepcopy(module.state_dict())
    train = datamodule(cfg, "sequence", 0).dataset("train")
    g = np.random.default_rng(0)
    idx = g.choice(len(train), int(cfg.dataset.batch_size), replace=False)
    items = [train.get_arrays(int(i)) for i in idx]
    sel = g.choice(items[0]["sdf_points"].shape[1], int(cfg.dataset.sdf_points_per_item), replace=False)
    batch = {"vertices": torch.stack([torch.as_tensor(a["mesh_vertices"][:1, a["vertex_indices"]]) for a in items]),
             "sdf_points": torch.stack([torch.as_tensor(a["sdf_points"][0, sel]) for a in items]),
             "sdf_values": torch.stack([torch.as_tensor(a["sdf_values"][0, sel]) for a in items])}
    times = {False: [], True: []}
    for _ in range(args.rounds):
        for flush in (False, True):
            torch.set_flush_denormal(flush)
            module.load_state_dict(start)
            opt = hydra.utils.instantiate(cfg.model.optimizer)(module.parameters())
            for step in range(args.steps + 1):
                if step == 1:  # the first step builds Adam's state
                    t0 = time.process_time()
                loss = module.losses(batch)["loss"]
                opt.zero_grad()
                loss.backward()
                opt.step()
            times[flush].append(1e3 * (time.process_time() - t0) / args.threads / args.steps)
    off, on = float(np.median(times[False])), float(np.median(times[True]))
    print(json.dumps({"checkpoint": str(args.checkpoint), "cpu_ms_per_step_denormals_kept": round(off, 1),
                      "cpu_ms_per_step_flushed": round(on, 1), "ratio": round(off / on, 2)}))


if __name__ == "__main__":
    main()
