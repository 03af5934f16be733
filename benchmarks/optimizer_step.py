"""One Adam update of each quickstart network's parameters: the fused kernel (``model.optimizer.fused: true``, the
default of conf/model/*.yaml) against torch's multi-tensor ("foreach") and per-tensor loops, in one run.

The networks are built from the quickstart's stage configs (`fourd.pipeline.quickstart.stage_overrides`), so the
parameter shapes are the ones the quickstart trains; the gradients are random. Prints one line per figure with the
machine. Run it on an otherwise idle machine:

    python benchmarks/optimizer_step.py [--threads 2] [--repeats 30]
"""

from __future__ import annotations

import argparse

import torch

from _timing import figure, timeit


def networks():
    """{stage: its trainable parameters} for the quickstart's SDF and deformation stages."""
    from fourd.checkpoints import instantiate
    from fourd.pipeline.quickstart import compose_stage, load_config, stage_overrides

    cfg = load_config([])
    out = {}
    for stage in ("sdf", "deformation"):
        model = compose_stage(stage_overrides(cfg, stage)).model
        net = instantiate(model.net, "the quickstart config", trusted=True)
        out[stage] = [p for p in net.parameters() if p.requires_grad]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=30)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for stage, params in networks().items():
        for p in params:
            p.grad = torch.randn_like(p)
        count = sum(p.numel() for p in params)
        times = {}
        for name, kwargs in (("fused", {"fused": True}), ("foreach", {"foreach": True}),
                             ("per-tensor", {"foreach": False})):
            opt = torch.optim.Adam(params, lr=1e-4, **kwargs)
            times[name] = timeit(opt.step, args.repeats)
            figure(f"{stage} Adam step, {name}", times[name] * 1e3, "ms", f"{count / 1e6:.2f} M parameters")
        figure(f"{stage} fused against foreach", times["foreach"] / times["fused"], "x")


if __name__ == "__main__":
    main()
