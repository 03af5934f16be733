"""Typed schemas for the plain (non-``_target_``) config keys, registered in Hydra's ConfigStore.

Each root config (``conf/train.yaml``, ``conf/evaluate.yaml``, ``conf/preprocess.yaml``) lists its schema
first in ``defaults``, so Hydra validates every merged group against these dataclasses: an unknown or
misspelled key (``dataset.preprocess.num_frame=8``) is an error at start-up that names the key.
Nodes that build objects (``model``, with ``_target_``) stay untyped; a test instantiates every option.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING


@dataclass
class PreprocessConfig:
    """How raw sequences become cached training items (``fourd.data.preprocess``)."""

    #: frames per item: 16 sampled evenly for DeformingThings4D, 17-frame windows for D-FAUST
    num_frames: int = 16
    #: "even": num_frames spread over the whole sequence, one item per sequence;
    #: "window": consecutive windows of num_frames frames (D-FAUST completion), several items per sequence
    frame_sampling: str = "even"
    #: frames between consecutive frames of a window ("window" sampling)
    frame_step: int = 1
    #: frames between the starts of consecutive windows ("window" sampling)
    window_stride: int = 17
    #: at most this many windows per sequence ("window" sampling); null = all
    max_windows: Optional[int] = None
    #: side of the sequence's bounding cube after normalisation; <= 1 keeps it inside [-0.5, 0.5]^3
    box_size: float = 0.9
    #: vertices sampled per item (same indices in every frame) for the correspondence loss
    num_vertices: int = 4096
    #: SDF samples: uniform points in the cube, plus surface points perturbed by each noise level
    num_uniform: int = 200_000
    num_surface: int = 100_000
    surface_noise_std: List[float] = field(default_factory=lambda: [0.01, 0.001])
    #: SDF samples for every frame instead of frame 0 only
    sdf_all_frames: bool = False
    #: surface points of frame 0, the condition of point-cloud-conditional generation
    num_condition_points: int = 2048
    #: completion inputs: the same surface points tracked over every frame, plus Gaussian noise
    num_input_points: int = 300
    input_noise_std: float = 0.001
    #: uniform points per frame labelled inside/outside (generalised winding number), for IoU
    num_occupancy_points: int = 100_000
    seed: int = 0


@dataclass
class SplitConfig:
    """Seeded train/val/test split, written beside the cache and reused."""

    train: float = 0.8
    val: float = 0.05
    test: float = 0.15
    seed: int = 0
    #: "sequence": each sequence lands in one split; "identity": all motions of one identity do
    group_by: str = "sequence"


@dataclass
class GenerateConfig:
    """Synthetic data written into ``data_dir`` when it holds no data files yet."""

    #: a preset of fourd.data.synthetic.SyntheticConfig ("quickstart" or "dt4d")
    preset: str = "quickstart"
    seed: int = 0
    animals: bool = True
    humans: bool = True
    #: field overrides of SyntheticConfig, e.g. {num_identities: 4}
    overrides: Dict[str, Any] = field(default_factory=dict)


@dataclass
class DatasetConfig:
    name: str = MISSING
    #: "anime" (DeformingThings4D: every **/*.anime under data_dir) or "dfaust" (every **/*.hdf5)
    format: str = MISSING
    data_dir: str = MISSING
    #: cache root; items go to <cache_dir>/<hash of the preprocessing settings>/
    cache_dir: str = MISSING
    #: generate synthetic data when data_dir is empty (null: a missing dataset is an error)
    generate: Optional[GenerateConfig] = None
    preprocess: PreprocessConfig = field(default_factory=PreprocessConfig)
    split: SplitConfig = field(default_factory=SplitConfig)
    #: processes for preprocessing
    preprocess_workers: int = 1
    #: only the first N sequences (sorted by name); null = all
    max_sequences: Optional[int] = None
    #: items per batch: stated by each model config (its paper batch size), not by the dataset files
    batch_size: int = 4
    num_workers: int = 0
    #: SDF samples drawn per item per step (random in training, fixed in val/test)
    sdf_points_per_item: int = 16_384
    #: occupancy points drawn per frame per item
    occupancy_points_per_item: int = 4096


@dataclass
class TaskConfig:
    #: "unconditional" | "pointcloud_conditional" | "completion"
    name: str = MISSING
    #: what the generator is conditioned on: "none" | "pointcloud" | "point_trajectories"
    condition: str = "none"
    #: batch key the stage-1 encoders read: "vertices" (clean vertex samples) or "input_points" (completion:
    #: the noisy tracked surface points); supervision always uses the clean vertices and SDF samples
    input_key: str = "vertices"


@dataclass
class HardwareConfig:
    """Lightning Trainer placement: accelerator, devices, strategy, precision, nodes."""

    accelerator: str = "cpu"
    devices: Any = 1
    strategy: str = "auto"
    precision: str = "32-true"
    num_nodes: int = 1
    #: torch intra-op threads (null: torch's default)
    threads: Optional[int] = None


@dataclass
class TrainerConfig:
    max_epochs: int = 100
    max_steps: int = -1
    val_every_n_epochs: int = 1
    #: write checkpoints/last.ckpt (the state to resume from) every this many epochs, and at the end
    last_every_n_epochs: int = 1
    log_every_n_steps: int = 10
    gradient_clip_val: Optional[float] = None
    accumulate_grad_batches: int = 1
    #: run one batch of train and val only (smoke test)
    fast_dev_run: bool = False
    limit_train_batches: Optional[float] = None
    limit_val_batches: Optional[float] = None
    deterministic: bool = False
    progress_bar: bool = True


@dataclass
class PreprocessRunConfig:
    """Root of ``python -m fourd.data.preprocess``."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    #: write a PNG strip of this many sequences into the run folder (0: none)
    preview_sequences: int = 5
    preview_frames: int = 6
    output_dir: str = "outputs"


@dataclass
class TrainConfig:
    """Root of ``train.py``."""

    model: Any = MISSING
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    seed: int = 0
    run_name: str = "run"
    #: resume: "last" (this run name's newest run folder), a run folder, or a .ckpt file
    ckpt_path: Optional[str] = None
    output_dir: str = "outputs"
    experiment: Optional[str] = None
    debug: Optional[str] = None


@dataclass
class EvaluateConfig:
    """Root of ``evaluate.py``: ``command`` selects what runs (``conf/command/<name>.yaml``; its own keys)."""

    command: Any = MISSING
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    seed: int = 0
    run_name: str = "evaluate"
    output_dir: str = "outputs"
    experiment: Optional[str] = None


def _condition_dim(condition, dim):
    """Channels of the condition tokens the prior cross-attends to, or None for an unconditional prior."""
    return None if condition == "none" else int(dim)


def register_configs() -> None:
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("fourd.condition_dim", _condition_dim, replace=True)
    cs = ConfigStore.instance()
    cs.store(name="preprocess_schema", node=PreprocessRunConfig)
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)


register_configs()
