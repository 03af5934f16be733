"""How well the quickstart-sized SDF representation fits its training shapes after a fixed number of steps.

Trains `fourd.nn.shape.SDFNet` (the quickstart sizes of conf/experiment/quickstart.yaml and conf/quickstart.yaml,
changed by ``key=value`` arguments) on the frame-0 SDF samples of the first ``--shapes`` training items of the
preprocessed synthetic cache, with the L1 loss of `SDFModule`, for ``--steps`` Adam steps; then prints the mean
sign-IoU of the decoded fields on every item's occupancy points (inside = SDF < 0, no mesh extraction) and the
seconds taken, as one JSON line. ``--picture`` writes frame-0 meshes of four items beside their ground truth.

    python benchmarks/sdf_capacity.py --steps 1200 latent_dim=256 plane_combine=concat
    python benchmarks/sdf_capacity.py --steps 1200 --points 1024

Needs the quickstart's preprocessed cache (run the quickstart, or ``python train.py model=sdf experiment=quickstart
trainer.max_epochs=0`` once). A fixed seed makes runs comparable; compare settings within one run of the machine.
"""

from __future__ import annotations

import argparse
import inspect
import json
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fourd.data.datamodule import FourDDataModule  # noqa: E402
from fourd.data.formats import MeshSequence  # noqa: E402
from fourd.nn.shape import SDFNet  # noqa: E402
from fourd.systems.sdf import latent_mesh  # noqa: E402

QUICKSTART = dict(latent_dim=128, plane_channels=32, plane_resolution=32, encoder_hidden=32, encoder_blocks=3,
                  encoder_unet=False, encoder_reduce="mean", decoder_layers=5, decoder_hidden=128,
                  ae_channels=[64, 128, 128])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("overrides", nargs="*", help="SDFNet key=value (YAML values), e.g. latent_dim=256")
    ap.add_argument("--shapes", type=int, default=0, help="first N training items (0: all)")
    ap.add_argument("--steps", type=int, default=1200)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--points", type=int, default=2048, help="SDF samples per shape per step")
    ap.add_argument("--lr", type=float, default=5e-4)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--picture", type=Path, default=None, help="PNG of four decoded items beside ground truth")
    args = ap.parse_args()
    kwargs = dict(QUICKSTART)
    for kv in args.overrides:
        key, sep, value = kv.partition("=")
        if not sep or key not in inspect.signature(SDFNet).parameters:
            raise SystemExit(f"override {kv!r}: expected key=value with a SDFNet argument as key")
        kwargs[key] = yaml.safe_load(value)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)

    cfg = OmegaConf.load(ROOT / "conf/dataset/synthetic.yaml")
    for key in ("data_dir", "cache_dir"):
        cfg[key] = str(ROOT / cfg[key])
    dm = FourDDataModule(cfg, progress=False)
    dm.setup()
    ds = dm.dataset("train")
    count = len(ds) if args.shapes <= 0 else min(args.shapes, len(ds))
    items = [ds.get_arrays(i) for i in range(count)]
    verts = torch.stack([torch.as_tensor(a["mesh_vertices"][0][a["vertex_indices"]]) for a in items]).float()
    points = torch.stack([torch.as_tensor(a["sdf_points"][0]) for a in items]).float()  # (K, P, 3)
    values = torch.stack([torch.as_tensor(a["sdf_values"][0]) for a in items]).float()  # (K, P)

    net = SDFNet(**kwargs)
    opt = torch.optim.Adam(net.parameters(), args.lr)
    g = torch.Generator().manual_seed(args.seed)
    t0 = time.perf_counter()
    for _ in range(args.steps):
        b = torch.randint(0, count, (min(args.batch, count),), generator=g)
        sel = torch.randint(0, points.shape[1], (len(b), args.points), generator=g)
        query = torch.gather(points[b], 1, sel[..., None].expand(-1, -1, 3))
        loss = (net(verts[b], query)["sdf"] - torch.gather(values[b], 1, sel)).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    seconds = time.perf_counter() - t0

    net.eval()
    ious, rows = [], []
    with torch.no_grad():
        for i, a in enumerate(items):
            latent = net.encode(verts[i:i + 1])
            occ_points = torch.as_tensor(a["occupancy_points"][0])[None].float()
            inside = net.sdf(net.decode_planes(latent), occ_points)[0].numpy() < 0
            gt = a["occupancy"][0] > 0.5
            ious.append(float((inside & gt).sum() / max((inside | gt).sum(), 1)))
            if args.picture is not None and i < 4:
                v, f = latent_mesh(net, latent[0], resolution=64)
                rows.append((v, f, i))
    if args.picture is not None:
        import imageio.v3 as iio

        from fourd.io.preview import comparison_image

        cols = [comparison_image([(f"{ds.names[i]} IoU {ious[i]:.2f}", MeshSequence(v[None], f)),
                                  ("ground truth", ds.get_mesh(i).select_frames([0]))], num_frames=1, size=160)
                for v, f, i in rows if len(f)]
        iio.imwrite(args.picture, np.concatenate(cols, axis=1), extension=".png")
    print(json.dumps({"overrides": args.overrides, "shapes": count, "steps": args.steps, "points": args.points,
                      "train_sign_iou": round(float(np.mean(ious)), 3), "train_seconds": round(seconds, 1)}))


if __name__ == "__main__":
    main()
