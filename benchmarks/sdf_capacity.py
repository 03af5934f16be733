"""How well the quickstart's SDF representation fits its training shapes after a fixed number of steps.

Composes the quickstart's SDF stage (`fourd.pipeline.quickstart.stage_overrides`: experiment=quickstart_sdf), plus
any Hydra overrides given, and builds its `SDFModule`. Trains it with `SDFModule.losses` and the configured
optimizer (learning rate, batch size, SDF samples per shape all from the config) on the frame-0 SDF samples of the
first ``--shapes`` training items, for ``--steps`` steps, in a plain loop (no Lightning, no validation). Then prints
one JSON line: the mean sign-IoU of the decoded fields on every item's occupancy points (inside = SDF < 0, no mesh
extraction) and the seconds taken. ``--picture`` writes frame-0 meshes of four items beside their ground truth.

    python benchmarks/sdf_capacity.py --steps 1200
    python benchmarks/sdf_capacity.py --steps 1200 model.net.latent_dim=128 model.net.plane_combine=sum seed=1

Needs the quickstart's preprocessed cache (run the quickstart first). Runs of one setting that differ only in
``seed`` spread widely at 1,200 steps (README): compare settings over several seeds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import fourd.config  # noqa: E402,F401  (registers the config schemas)
from fourd.data.datamodule import FourDDataModule  # noqa: E402
from fourd.data.formats import MeshSequence  # noqa: E402
from fourd.pipeline.quickstart import stage_overrides  # noqa: E402


def quickstart_sdf_config(overrides):
    """The train config of the quickstart's SDF stage with ``overrides`` on top; data paths made absolute."""
    q = OmegaConf.load(ROOT / "conf" / "quickstart.yaml")
    with initialize_config_dir(str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", [*stage_overrides(q, "sdf"), *overrides])
    for key in ("data_dir", "cache_dir"):
        cfg.dataset[key] = str(ROOT / cfg.dataset[key])
    return cfg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("overrides", nargs="*", help="Hydra overrides of the train config, e.g. model.net.latent_dim=128")
    ap.add_argument("--shapes", type=int, default=0, help="first N training items (0: all)")
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--picture", type=Path, default=None, help="PNG of four decoded items beside ground truth")
    args = ap.parse_args()
    cfg = quickstart_sdf_config(args.overrides)
    torch.set_num_threads(args.threads)
    torch.manual_seed(cfg.seed)

    dm = FourDDataModule(cfg.dataset, seed=cfg.seed, progress=False)
    dm.setup()
    ds = dm.dataset("train")
    count = len(ds) if args.shapes <= 0 else min(args.shapes, len(ds))
    items = [ds.get_arrays(i) for i in range(count)]
    verts = torch.stack([torch.as_tensor(a["mesh_vertices"][:1, a["vertex_indices"]]) for a in items]).float()
    points = torch.stack([torch.as_tensor(a["sdf_points"][0]) for a in items]).float()  # (K, P, 3)
    values = torch.stack([torch.as_tensor(a["sdf_values"][0]) for a in items]).float()  # (K, P)
    batch, per_shape = min(int(cfg.dataset.batch_size), count), int(cfg.dataset.sdf_points_per_item)

    module = hydra.utils.instantiate(cfg.model)
    net = module.net
    opt = hydra.utils.instantiate(cfg.model.optimizer)(module.parameters())
    g = torch.Generator().manual_seed(int(cfg.seed))
    t0 = time.perf_counter()
    for _ in range(args.steps):
        b = torch.randint(0, count, (batch,), generator=g)
        sel = torch.randint(0, points.shape[1], (batch, per_shape), generator=g)
        query = torch.gather(points[b], 1, sel[..., None].expand(-1, -1, 3))
        step = {"vertices": verts[b], "sdf_points": query, "sdf_values": torch.gather(values[b], 1, sel)}
        loss = module.losses(step)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    seconds = time.perf_counter() - t0

    module.eval()
    ious, rows = [], []
    with torch.no_grad():
        for i, a in enumerate(items):
            latent = net.encode(verts[i:i + 1, 0])
            occ_points = torch.as_tensor(a["occupancy_points"][0])[None].float()
            inside = net.sdf(net.decode_planes(latent), occ_points)[0].numpy() < 0
            gt = a["occupancy"][0] > 0.5
            ious.append(float((inside & gt).sum() / max((inside | gt).sum(), 1)))
            if args.picture is not None and i < 4:
                v, f = net.extract_mesh(latent[0], resolution=64)
                rows.append((v, f, i))
    if args.picture is not None:
        import imageio.v3 as iio

        from fourd.io.preview import comparison_image

        cols = [comparison_image([(f"{ds.names[i]} IoU {ious[i]:.2f}", MeshSequence(v[None], f)),
                                  ("ground truth", ds.get_mesh(i).select_frames([0]))], num_frames=1, size=160)
                for v, f, i in rows if len(f)]
        if cols:
            iio.imwrite(args.picture, np.concatenate(cols, axis=1), extension=".png")
        else:
            print(f"--picture: none of the first {len(rows)} items decodes to a surface yet; no {args.picture}")
    print(json.dumps({"overrides": args.overrides, "shapes": count, "steps": args.steps, "points": per_shape,
                      "train_sign_iou": round(float(np.mean(ious)), 3), "train_seconds": round(seconds, 1)}))


if __name__ == "__main__":
    main()
