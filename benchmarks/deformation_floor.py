"""Where a trained deformation representation's error comes from: the rig, or the motion code.

For a deformation checkpoint (a quickstart run's ``deformation/checkpoints/best-*.ckpt``, or the file
``stage1_screen.py deformation --save`` writes), on ``--items`` items
of the cached test split (spread over every body plan), prints the mean correspondence error of the ground-truth
frame-0 mesh moved four ways:

* ``network``: the checkpoint's own motion (encode the sampled vertex tracks, decode, skin; as
  ``stage1_quality.py``);
* ``rig floor``: the checkpoint's rig (skinning weights and centres of the mesh) with each part's best rigid motion
  per frame, fitted to the ground truth (weighted Kabsch, `fourd.ops.parts.part_rigid_motion`): no motion code at
  all, so this is the least error any motion code can reach with this rig;
* ``linear code D``: those per-part rigid trajectories (T frames x 12 numbers) compressed to D numbers per part by
  PCA over the *training* split's parts, then skinned: what the best linear motion code of each ``--dims`` width
  reaches on unseen motions, beside the network's code of ``latent_dim`` numbers per part;
* ``holding frame 0 still``.

If the network sits far above the rig floor but near a linear code of its width, the motion code's width limits
it; far above both, the encoder/decoder have not learned what a linear map already gets.

    python benchmarks/deformation_floor.py outputs/quickstart/<run>/deformation/checkpoints/best-0097.ckpt

Needs the quickstart's preprocessed cache (run the quickstart first).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from stage1_quality import datamodule, pick_items, quickstart_config  # noqa: E402

from fourd.eval.metrics import correspondence_error  # noqa: E402
from fourd.ops.lbs import skin  # noqa: E402
from fourd.ops.parts import nearest_rotation, part_rigid_motion  # noqa: E402
from fourd.ops.rotations import matrix_to_quaternion  # noqa: E402
from fourd.systems.deformation import DeformationModule  # noqa: E402


def rigid_trajectories(net, mesh_vertices: np.ndarray):
    """The rig of the frame-0 mesh and every part's best rigid motion: (rig, features (K, T * 12))."""
    mv = torch.as_tensor(mesh_vertices, dtype=torch.float32)[None]  # (1, T, M, 3)
    rig = net.rig(mv[:, 0])
    feats = part_rigid_motion(mv, rig.weights)[0]  # (T, K, 12)
    return rig, feats.permute(1, 0, 2).reshape(feats.shape[1], -1).double()


def skin_features(v0: torch.Tensor, rig, feats: torch.Tensor, frames: int) -> np.ndarray:
    """Skin v0 (M, 3) with per-part features (K, T * 12) = [displacement, rotation matrix] per frame."""
    k = feats.shape[0]
    f = feats.reshape(k, frames, 12).permute(1, 0, 2).float()  # (T, K, 12)
    rot = nearest_rotation(f[..., 3:].reshape(frames, k, 3, 3))  # a compressed matrix is no longer a rotation
    transforms = torch.cat([rig.centers[0][None] + f[..., :3], matrix_to_quaternion(rot)], dim=-1)[None]
    return skin(v0[None], rig.weights, rig.centers, transforms)[0].numpy()


def load_net(path: Path):
    """The deformation net of a Lightning checkpoint or of a ``stage1_screen.py --save`` file, in eval mode."""
    blob = torch.load(path, map_location="cpu", weights_only=True)
    if "config" in blob and "state_dict" in blob:  # stage1_screen.py --save
        import hydra
        module = hydra.utils.instantiate(blob["config"])
        module.load_state_dict(blob["state_dict"])
        return module.net.eval()
    return DeformationModule.load_from_checkpoint(path).net.eval()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint", type=Path, help="a deformation checkpoint")
    ap.add_argument("--items", type=int, default=16)
    ap.add_argument("--dims", type=int, nargs="+", default=[8, 16, 32, 64])
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    net = load_net(args.checkpoint)
    dm = datamodule(quickstart_config("deformation", []), "sequence", 0)
    with torch.inference_mode():
        train = dm.dataset("train")
        x = torch.cat([rigid_trajectories(net, train.get_arrays(i)["mesh_vertices"])[1] for i in range(len(train))])
        mean = x.mean(0)
        basis = torch.linalg.svd(x - mean, full_matrices=False)[2]  # (T * 12, T * 12), rows by variance
        test = dm.dataset("test")
        rows = {"network": [], "rig floor": [], "holding frame 0 still": [], **{f"linear code {d}": [] for d in args.dims}}
        for i in pick_items(test, args.items, "spread"):
            a = test.get_arrays(i)
            gt = a["mesh_vertices"].astype(np.float64)
            frames = len(gt)
            v0 = torch.as_tensor(a["mesh_vertices"][0])

            def err(pred):
                return float(correspondence_error(pred, gt, a["faces"]).mean())

            verts = torch.as_tensor(a["mesh_vertices"][:, a["vertex_indices"]])[None]
            motion = net.encode(verts, net.rig(verts[:, 0]))
            rig, feats = rigid_trajectories(net, a["mesh_vertices"])
            rows["network"].append(err(net.animate(v0[None], motion, torch.as_tensor(a["times"])[None], rig)[0].numpy()))
            rows["rig floor"].append(err(skin_features(v0, rig, feats, frames)))
            for d in args.dims:
                code = (feats - mean) @ basis[:d].T
                rows[f"linear code {d}"].append(err(skin_features(v0, rig, code @ basis[:d] + mean, frames)))
            rows["holding frame 0 still"].append(err(np.repeat(gt[:1], frames, 0)))
    print(f"# {args.checkpoint}: {net.num_parts} parts, motion code {net.latent_dim} per part, "
          f"{len(rows['network'])} test items")
    print("| moved by | correspondence error |\n| --- | ---: |")
    for name, values in rows.items():
        print(f"| {name} | {np.mean(values):.4f} |")
    print(json.dumps({name: round(float(np.mean(v)), 5) for name, v in rows.items()}))


if __name__ == "__main__":
    main()
