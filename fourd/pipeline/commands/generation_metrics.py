"""``command=generation_metrics``: the paper's Table 1 (MMD / COV / 1-NNA and Time) for a diffusion checkpoint, and
the memorisation check against the training split."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from fourd.data.datamodule import FourDDataModule
from fourd.eval.generation import evaluate_generation
from fourd.pipeline.commands import command_device
from fourd.systems.diffusion import LatentDiffusionModule

REFERENCE_DATASETS = ("checkpoint", "config")


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    if c.reference_dataset not in REFERENCE_DATASETS:
        raise ValueError(f"command.reference_dataset must be one of {REFERENCE_DATASETS}, got {c.reference_dataset!r}")
    device = command_device(cfg)
    module = LatentDiffusionModule.load_from_checkpoint(c.checkpoint, map_location=device)
    if c.reference_dataset == "checkpoint":
        dataset = (module.fourd_config or {}).get("dataset")
        if dataset is None:
            raise ValueError(f"command.checkpoint {c.checkpoint!r} stores no dataset config; "
                             "use command.reference_dataset=config with dataset=...")
    else:
        dataset = cfg.dataset
    data = FourDDataModule(dataset, seed=cfg.seed, progress=bool(c.progress))
    reference = data.dataset(c.split)
    train = None
    if c.memorisation_split is not None:
        if c.memorisation_split == c.split:
            raise ValueError(f"command.memorisation_split must differ from command.split ({c.split!r}): the check "
                             "compares samples with the training sequences, against the test split's own distances")
        train = data.dataset(c.memorisation_split)
    sampler = {k: v for k, v in OmegaConf.to_container(c.sampler, resolve=True).items() if v is not None} \
        if c.sampler is not None else {}
    result = evaluate_generation(
        module, reference, out_dir=Path(c.out) if c.out else run_dir, multiple=float(c.multiple),
        num_points=int(c.num_points), num_frames=c.num_frames, resolution=int(c.resolution), method=c.method,
        normalization=c.normalization, chunk_size=c.chunk_size, max_elements=c.max_elements,
        sample_batch_size=int(c.sample_batch_size), sampler=sampler, save_meshes=bool(c.save_meshes),
        device=device, seed=int(c.seed), progress=bool(c.progress), backend=c.backend, train=train,
        memorisation_previews=int(c.memorisation_previews),
    )
    result["checkpoint"] = module.checkpoint_path
    result["split"] = c.split
    return result
