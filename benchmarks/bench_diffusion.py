"""Timings of the stage-2 diffusion prior at paper size (prints; not a test).

PriorTransformer with the default width 512 / depth 12 / heads 8 on the paper's latent D = 256 + 40 * 64,
conditioned on 32 tokens from PointCloudEncoder(256, 32) of 2,048 points: one training step (batch 16, the
paper's batch size) and DDIM sampling with and without classifier-free guidance.

    python benchmarks/bench_diffusion.py [--threads 2] [--layout single] [--steps 50] [--batch 4]
"""

from __future__ import annotations

import argparse

import torch

from fourd.diffusion import GaussianDiffusion
from fourd.nn.condition import PointCloudEncoder
from fourd.nn.prior import PriorTransformer
from _timing import figure, machine, timeit  # noqa: E402  (benchmarks/ is the script folder)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--layout", default="single", choices=["single", "tokenised"])
    ap.add_argument("--steps", type=int, default=50, help="DDIM steps")
    ap.add_argument("--batch", type=int, default=4, help="samples drawn at once")
    ap.add_argument("--train-batch", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    latent_dim = 256 + 40 * 64
    prior = PriorTransformer(latent_dim, layout=args.layout, cond_dim=256)
    encoder = PointCloudEncoder(256, 32)
    diffusion = GaussianDiffusion(schedule="cosine", objective="x0", num_train_timesteps=1000)
    n_prior = sum(p.numel() for p in prior.parameters())
    n_enc = sum(p.numel() for p in encoder.parameters())
    print(f"machine: {machine()}; layout={args.layout}", flush=True)
    figure("prior parameters", n_prior / 1e6, "M", f"layout {args.layout}")
    figure("condition encoder parameters", n_enc / 1e6, "M")

    opt = torch.optim.Adam(list(prior.parameters()) + list(encoder.parameters()), lr=1e-5)
    z = torch.randn(args.train_batch, latent_dim)
    pts = torch.rand(args.train_batch, 2048, 3) - 0.5

    def train_step():
        loss = diffusion.training_loss(prior, z, cond=encoder(pts), cond_mask_prob=0.1)
        opt.zero_grad()
        loss.backward()
        opt.step()

    t = timeit(train_step, args.repeats)
    figure(f"train step (batch {args.train_batch}, encoder + prior fwd/bwd + Adam)", t * 1e3, "ms",
           f"layout {args.layout}")

    prior.eval()
    encoder.eval()
    with torch.no_grad():
        cond = encoder(pts[: args.batch])
    for scale in (1.0, 3.0):
        g = torch.Generator().manual_seed(0)
        t = timeit(lambda: diffusion.sample(prior, (args.batch, latent_dim), sampler="ddim", steps=args.steps,
                                            cond=cond, guidance_scale=scale, generator=g), 1)
        kind = "conditional" if scale == 1.0 else f"guided (scale {scale}, doubled batch)"
        figure(f"DDIM {args.steps} steps, {args.batch} samples, {kind}", t, "s",
               f"{t / args.batch:.2f} s per sample, layout {args.layout}")


if __name__ == "__main__":
    main()
