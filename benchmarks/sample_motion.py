"""How much the samples of a stage-2 checkpoint move, beside the training sequences, and whether the generated
shape's own rig carries the sampled motion.

    python benchmarks/sample_motion.py outputs/quickstart/<run>/diffusion [--num 64] [--eta 0 1] [--steps 50]

A motion code's size: ``rigid_keyframes`` codes hold each part's displacement at every keyframe, so a code's motion
is its parts' largest keyframe displacement, weighted by how much of the shape each part owns (the mean skinning
weight of the rig's vertices; an unused part's code moves nothing). This reads the code, not a mesh, so the
training latents (``diffusion/latents.npz``) and the samples compare directly: each sample is measured on the rig of
its nearest training shape (nearest by normalised shape code, ground-truth frame-0 mesh). ``--check-rig N`` then
decodes the first N samples and reports each sample's largest mean vertex displacement over its frames on its own
generated mesh and rig, beside the same code skinning the nearest training shape's ground-truth mesh: if those agree,
the generated rig carries the code; if the code is large and the generated mesh barely moves, it does not.
Prints quantiles per setting (``--eta`` x ``--steps``, DDIM) and the share of codes above ``--moving``.
The data are the quickstart's (benchmarks/stage1_quality.py's composition plus any ``--data-override``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from stage1_quality import datamodule, quickstart_config  # noqa: E402

from fourd.checkpoints import checkpoint_file  # noqa: E402

QUANTILES = (0.1, 0.25, 0.5, 0.75, 0.9)


def code_motion_size(motion: np.ndarray, usage: np.ndarray) -> np.ndarray:
    """motion (S, K, 6 F) ``rigid_keyframes`` codes, usage (S, K) each part's mean skinning weight -> (S,) the
    usage-weighted largest keyframe displacement of the parts."""
    s, k, d = motion.shape
    if d % 6:
        raise ValueError(f"a rigid_keyframes code has 6 numbers per keyframe; got {d} per part")
    disp = np.linalg.norm(motion.reshape(s, k, d // 6, 6)[..., :3], axis=-1).max(-1)  # (S, K)
    return (disp * usage).sum(-1)


def mesh_motion_size(vertices: np.ndarray) -> float:
    """(T, N, 3) frames -> the largest over frames of the mean vertex displacement from frame 0."""
    return float(np.linalg.norm(vertices - vertices[:1], axis=-1).mean(-1).max())


def nearest(shapes: np.ndarray, reference: np.ndarray, std: np.ndarray) -> np.ndarray:
    """Index into ``reference`` (M, Ds) of each of ``shapes`` (S, Ds), by distance of codes divided by ``std``."""
    return np.linalg.norm((shapes[:, None] - reference[None]) / std, axis=-1).argmin(1)


def summary(values: np.ndarray, moving: float) -> str:
    q = " ".join(f"{v:.3f}" for v in np.quantile(values, QUANTILES))
    return f"quantiles {QUANTILES}: {q}; share > {moving}: {(values > moving).mean():.2f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path, help="the diffusion stage's run folder (or a .ckpt inside it)")
    ap.add_argument("--prefer", default="best", choices=("best", "last"))
    ap.add_argument("--latents", type=Path, default=None, help="latents.npz (default: the run folder's)")
    ap.add_argument("--num", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--eta", type=float, nargs="+", default=[0.0])
    ap.add_argument("--steps", type=int, nargs="+", default=[50])
    ap.add_argument("--moving", type=float, default=0.2, help="a code above this size counts as moving")
    ap.add_argument("--check-rig", type=int, default=0, help="decode this many samples on their own meshes")
    ap.add_argument("--resolution", type=int, default=64)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--data-override", action="append", default=[])
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from fourd.systems.diffusion import LatentDiffusionModule

    file = checkpoint_file(args.run, prefer=args.prefer)
    run_dir = file.parent.parent if file.parent.name == "checkpoints" else file.parent
    latents_path = args.latents or run_dir / "latents.npz"
    if not latents_path.is_file():
        raise SystemExit(f"{latents_path}: no latents file (give --latents)")
    module = LatentDiffusionModule.load_from_checkpoint(file)
    stage1 = module.stage1
    if stage1.deformation.motion_code != "rigid_keyframes":
        raise SystemExit(f"{file}: its motion code is {stage1.deformation.motion_code!r}; the code's size is read "
                         "only from rigid_keyframes codes")
    lat = np.load(latents_path)
    names, shapes, motions = lat["train/names"], lat["train/shape"], lat["train/motion"]
    shape_std = lat["std"][: shapes.shape[1]]
    train = datamodule(quickstart_config("deformation", args.data_override), "sequence", 0).dataset("train")
    index = {n: i for i, n in enumerate(train.names)}
    missing = [str(n) for n in names if str(n) not in index]
    if missing:
        raise SystemExit(f"{latents_path}: {len(missing)} training latents have no item in the data "
                         f"(first: {missing[0]}); give the data it was encoded from (--data-override)")
    rest = [torch.as_tensor(train.get_arrays(index[str(n)])["mesh_vertices"][0], dtype=torch.float32) for n in names]
    usage = np.stack([stage1.rig(v).weights.mean(0).numpy() for v in rest])  # (M, K)
    print(f"{file}: {len(names)} training codes; {summary(code_motion_size(motions, usage), args.moving)}")
    times = torch.linspace(0, 1, 16)
    for steps in args.steps:
        for eta in args.eta:
            z = module.sample(args.num, seed=args.seed, sampler={"eta": eta, "steps": steps})
            s, m = module.split_latent(z)
            near = nearest(s.numpy(), shapes, shape_std)
            size = code_motion_size(m.numpy(), usage[near])
            print(f"samples (DDIM eta {eta}, {steps} steps, seed {args.seed}, {args.num}): {summary(size, args.moving)}")
            for i in range(min(args.check_rig, args.num)):
                on_nearest = mesh_motion_size(stage1.animate(rest[near[i]], m[i], times).numpy())
                try:
                    v, _, _ = stage1.extract(s[i], resolution=args.resolution)
                    own = f"{mesh_motion_size(stage1.animate(v, m[i], times).numpy()):.3f}"
                except ValueError:
                    own = "no surface"
                print(f"  sample {i}: code {size[i]:.3f}; on its own mesh {own}; on the nearest training shape "
                      f"({names[near[i]]}) {on_nearest:.3f}")


if __name__ == "__main__":
    main()
