"""``command=generation_metrics``: the paper's Table 1 (MMD / COV / 1-NNA and Time) for a diffusion checkpoint, and
the memorisation check against the training split.

A rerun into the same ``command.out`` resumes only from the same inputs: ``generation_inputs.json`` records the
checkpoint's sha256 and the reference dataset's settings and splits, and a difference is refused, naming it."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from fourd.config import ConfigError, InputError, check_size
from fourd.data.datamodule import SPLITS, FourDDataModule
from fourd.eval.generation import evaluate_generation
from fourd.pipeline.commands import (check_choice, check_count, check_number, check_resolution,
                                     check_sampler_overrides, checkpoint_sha256, command_device, stored_dataset)
from fourd.pipeline.generate import check_sampler
from fourd.pipeline.provenance import check_settings_file, dataset_provenance
from fourd.systems.diffusion import LatentDiffusionModule

REFERENCE_DATASETS = ("checkpoint", "config")


def check(cfg) -> None:
    """The settings of ``command=generation_metrics``, before any checkpoint or file is read."""
    from fourd.eval.metrics import NORMALIZATIONS

    c, limits = cfg.command, cfg.limits
    check_choice("command.reference_dataset", c.reference_dataset, REFERENCE_DATASETS)
    check_choice("command.split", c.split, SPLITS)
    if c.memorisation_split is not None:
        check_choice("command.memorisation_split", c.memorisation_split, SPLITS)
        if c.memorisation_split == c.split:
            raise ConfigError("command.memorisation_split", c.memorisation_split,
                              f"must differ from command.split: the check compares samples with the training "
                              "sequences, against the test split's own distances")
    check_resolution(cfg)
    check_size("command.num_points", c.num_points, int(limits.points), "limits.points")
    check_size("command.num_frames", c.num_frames, int(limits.frames), "limits.frames", optional=True)
    check_number("command.multiple", c.multiple)
    check_count("command.sample_batch_size", c.sample_batch_size)
    check_count("command.memorisation_previews", c.memorisation_previews, low=0)
    check_count("command.chunk_size", c.chunk_size, optional=True)
    check_count("command.max_elements", c.max_elements, optional=True)
    check_choice("command.method", c.method, ("hierarchical", "dense"))
    check_choice("command.prefer", c.prefer, ("best", "last"))
    check_choice("command.normalization", c.normalization, NORMALIZATIONS)
    check_choice("command.backend", c.backend, ("auto", "kdtree", "matmul"))
    check_sampler_overrides(cfg)


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    device = command_device(cfg)
    module = LatentDiffusionModule.load_from_checkpoint(c.checkpoint, map_location=device, prefer=c.prefer)
    sampler = {k: v for k, v in OmegaConf.to_container(c.sampler, resolve=True).items() if v is not None} \
        if c.sampler is not None else {}
    check_sampler({**module.sampler, **sampler}, module.diffusion, "command.sampler" if sampler else
                  f"{module.checkpoint_path}: model.sampler", max_steps=int(cfg.limits.sampler_steps))
    if c.reference_dataset == "checkpoint":
        stored = (module.fourd_config or {}).get("dataset")
        if stored is None:
            raise InputError(f"command.checkpoint {c.checkpoint!r} stores no dataset config; "
                             "use command.reference_dataset=config with dataset=...")
        dataset = stored_dataset(stored, cfg.dataset, module.checkpoint_path)
    else:
        dataset = cfg.dataset
    data = FourDDataModule(dataset, seed=cfg.seed, progress=bool(c.progress))
    reference = data.dataset(c.split)
    train = data.dataset(c.memorisation_split) if c.memorisation_split is not None else None
    out = Path(c.out) if c.out else run_dir
    check_settings_file(out / "generation_inputs.json", {
        "checkpoint_sha256": checkpoint_sha256(module.checkpoint_path), "dataset": dataset_provenance(data.cfg),
        "split": c.split, "memorisation_split": c.memorisation_split,
        "references": list(map(str, reference.names)),
        "memorisation_references": list(map(str, train.names)) if train is not None else None,
    }, "a generation evaluation")
    result = evaluate_generation(
        module, reference, out_dir=out, multiple=float(c.multiple),
        num_points=int(c.num_points), num_frames=c.num_frames, resolution=int(c.resolution), method=c.method,
        normalization=c.normalization, chunk_size=c.chunk_size, max_elements=c.max_elements,
        sample_batch_size=int(c.sample_batch_size), sampler=sampler, save_meshes=bool(c.save_meshes),
        device=device, seed=int(c.seed), progress=bool(c.progress), backend=c.backend, train=train,
        memorisation_previews=int(c.memorisation_previews),
    )
    result["checkpoint"] = module.checkpoint_path
    result["split"] = c.split
    return result
