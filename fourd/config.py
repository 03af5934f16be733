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


class InputError(ValueError):
    """An input fourd refuses (a setting, a file, a folder): the entry points print its message, which names the key
    or the file and what is wrong, as one line and exit non-zero, without a traceback."""


class CheckpointError(InputError):
    """A checkpoint (or a config read from a file) that fourd refuses: unreadable, foreign, unsafe or mismatched.
    The message names the file and what is wrong."""


class ConfigError(InputError):
    """A config value is out of range; ``key`` is its dotted name (``dataset.preprocess.num_frames``)."""

    def __init__(self, key: str, value, problem: str):
        self.key = key
        super().__init__(f"{key}={value!r}: {problem}")


def _check_choice(key: str, value, choices) -> None:
    if value not in choices:
        raise ConfigError(key, value, f"must be one of {', '.join(map(repr, choices))}")


def _check_min(key: str, value, low, *, optional: bool = False) -> None:
    if value is None and optional:
        return
    if value is None or isinstance(value, bool) or not value >= low:
        raise ConfigError(key, value, f"must be >= {low}")


def _check_max(key: str, value, high) -> None:
    if value is not None and not isinstance(value, bool) and value > high:
        raise ConfigError(key, value, f"must be <= {high}")


#: signed axis names for ``up_axis`` / ``forward_axis``
AXES = ("x", "y", "z", "-x", "-y", "-z", "+x", "+y", "+z")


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
    #: frames between the starts of consecutive windows ("window" sampling; Occupancy Flow / CaDeX use 1)
    window_stride: int = 17
    #: first frame of the first window ("window" sampling; Occupancy Flow's offset_sequence)
    window_offset: int = 0
    #: at most this many windows per sequence ("window" sampling); null = all
    max_windows: Optional[int] = None
    #: the source's up axis and forward axis ("y", "-z", ...): they are rotated onto +y and +z (the synthetic set's
    #: convention) before normalisation; part of the cache key
    up_axis: str = "y"
    forward_axis: str = "z"
    #: side of the sequence's bounding cube after normalisation; <= 1 keeps it inside [-0.5, 0.5]^3
    box_size: float = 0.9
    #: vertices sampled per item (same indices in every frame) for the correspondence loss
    num_vertices: int = 4096
    #: SDF samples: uniform points in the cube, plus surface points perturbed by each noise level
    num_uniform: int = 200_000
    num_surface: int = 100_000
    surface_noise_std: List[float] = field(default_factory=lambda: [0.01, 0.001])
    #: surface points of frame 0, the condition of point-cloud-conditional generation
    num_condition_points: int = 2048
    #: completion inputs: the same surface points tracked over every frame, plus Gaussian noise
    num_input_points: int = 300
    input_noise_std: float = 0.001
    #: uniform points per frame labelled inside/outside (generalised winding number), for IoU
    num_occupancy_points: int = 100_000
    seed: int = 0

    def check(self, prefix: str = "dataset.preprocess") -> None:
        """Raise `ConfigError` naming the first out-of-range key."""
        _check_choice(f"{prefix}.frame_sampling", self.frame_sampling, ("even", "window"))
        for key in ("num_frames", "frame_step", "window_stride", "num_vertices", "num_condition_points",
                    "num_input_points", "num_occupancy_points"):
            _check_min(f"{prefix}.{key}", getattr(self, key), 1)
        for key in ("num_uniform", "num_surface", "window_offset"):
            _check_min(f"{prefix}.{key}", getattr(self, key), 0)
        if self.num_uniform + self.num_surface * len(self.surface_noise_std) < 1:
            raise ConfigError(f"{prefix}.num_uniform", self.num_uniform, "there must be at least one SDF sample")
        _check_min(f"{prefix}.max_windows", self.max_windows, 1, optional=True)
        if not self.box_size > 0:
            raise ConfigError(f"{prefix}.box_size", self.box_size, "must be > 0")
        for i, std in enumerate(self.surface_noise_std):
            _check_min(f"{prefix}.surface_noise_std[{i}]", std, 0)
        _check_min(f"{prefix}.input_noise_std", self.input_noise_std, 0)
        _check_choice(f"{prefix}.up_axis", self.up_axis, AXES)
        _check_choice(f"{prefix}.forward_axis", self.forward_axis, AXES)
        if self.up_axis[-1] == self.forward_axis[-1]:
            raise ConfigError(f"{prefix}.forward_axis", self.forward_axis, f"must differ from up_axis={self.up_axis!r}")


@dataclass
class SplitConfig:
    """Seeded train/val/test split, written beside the cache and reused; or the split lists of a protocol."""

    train: float = 0.8
    val: float = 0.05
    test: float = 0.15
    seed: int = 0
    #: "sequence": each sequence lands in one split; "identity": all motions of one identity do
    group_by: str = "sequence"
    #: a folder holding split lists (Occupancy Flow / CaDeX: train.lst, val.lst, test.lst, one sequence name such
    #: as 50002_chicken_wings, or one subject, per line); null = the seeded split
    lists: Optional[str] = None
    #: the list file of each split inside ``lists`` (e.g. test: test_new_individual.lst)
    list_files: Dict[str, str] = field(default_factory=lambda: {"train": "train.lst", "val": "val.lst", "test": "test.lst"})

    def check(self, prefix: str = "dataset.split") -> None:
        for key in ("train", "val", "test"):
            _check_min(f"{prefix}.{key}", getattr(self, key), 0)
        total = self.train + self.val + self.test
        if abs(total - 1.0) > 1e-6:
            raise ConfigError(f"{prefix}.train", self.train, f"split fractions must sum to 1, got "
                                                             f"{self.train}/{self.val}/{self.test}")
        _check_choice(f"{prefix}.group_by", self.group_by, ("sequence", "identity"))
        if set(self.list_files) != {"train", "val", "test"}:
            raise ConfigError(f"{prefix}.list_files", dict(self.list_files), "needs exactly train, val and test")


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


#: dataset.format -> the layout under data_dir it reads (said in errors; the datasets table of docs/data.md)
DATASET_LAYOUTS = {
    "anime": "<data_dir>/<subset>/<id>_<action>/<id>_<action>.anime (DeformingThings4D; subsets such as animals/, "
             "humanoids/; every *.anime below data_dir when dataset.subsets is null)",
    "dfaust": "<data_dir>/**/*.hdf5 (D-FAUST registrations: datasets '<subject>_<motion>' (N, 3, T) and 'faces' (F, 3))",
    "npz": "<data_dir>/**/<sequence>.npz with arrays vertices (T, N, 3) and faces (F, 3)",
    "mesh_folder": "<data_dir>/**/<sequence>/<frame>.obj or .ply (one mesh per frame, one face list)",
}


@dataclass
class DatasetConfig:
    name: str = MISSING
    #: "anime" (DeformingThings4D), "dfaust" (registrations hdf5), "npz" (one <sequence>.npz with vertices (T, N, 3)
    #: and faces (F, 3) each) or "mesh_folder" (<sequence>/<frame>.obj|.ply); see DATASET_LAYOUTS
    format: str = MISSING
    data_dir: str = MISSING
    #: only these folders directly under data_dir (DeformingThings4D: [animals], the paper's set; add humanoids
    #: explicitly); null = everything under data_dir
    subsets: Optional[List[str]] = None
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
    #: a source sequence whose decoded vertices (or declared hdf5 shape) exceed this is refused before reading
    max_sequence_gib: float = 8.0
    #: how a rerun checks finished cache items against their manifest: "hash" (size and sha256; catches bit
    #: damage) or "size" (fast); the datamodule also checks each item's keys and shapes when it loads it
    verify_cache: str = "hash"
    #: a sequence whose mesh is not watertight (edges used by one face only: holes, open borders), whose SDF sign
    #: has no clear inside: "warn" (kept; its boundary-edge count is logged and listed in report.json) or
    #: "refuse" (skipped, listed with the reason). Not part of the cache key; a rerun applies it to cached sequences
    non_watertight: str = "warn"
    #: items per batch: stated by each model config (its paper batch size), not by the dataset files
    batch_size: int = 4
    num_workers: int = 0
    #: keep every item's arrays in memory after its first read, instead of reading its file at each access (every
    #: array of an item is read at once: 14% of a quickstart SDF step, 25% of a deformation step); the quickstart's
    #: 192 items hold ~0.4 GB, a paper-sized DeformingThings4D cache far more than memory
    in_memory: bool = False
    #: SDF samples drawn per item per step (random in training, fixed in val/test)
    sdf_points_per_item: int = 16_384
    #: occupancy points drawn per frame per item
    occupancy_points_per_item: int = 4096

    def check(self, prefix: str = "dataset") -> None:
        """Raise `ConfigError` naming the first out-of-range key (formats, sizes, preprocess and split keys)."""
        _check_choice(f"{prefix}.format", self.format, tuple(DATASET_LAYOUTS))
        for key in ("preprocess_workers", "batch_size", "sdf_points_per_item", "occupancy_points_per_item"):
            _check_min(f"{prefix}.{key}", getattr(self, key), 1)
        _check_min(f"{prefix}.num_workers", self.num_workers, 0)
        _check_min(f"{prefix}.max_sequences", self.max_sequences, 1, optional=True)
        if not self.max_sequence_gib > 0:
            raise ConfigError(f"{prefix}.max_sequence_gib", self.max_sequence_gib, "must be > 0")
        _check_choice(f"{prefix}.verify_cache", self.verify_cache, ("hash", "size"))
        _check_choice(f"{prefix}.non_watertight", self.non_watertight, ("warn", "refuse"))
        for s in self.subsets or []:
            if not s or "/" in s or "\\" in s or s in (".", ".."):
                raise ConfigError(f"{prefix}.subsets", list(self.subsets), f"{s!r} is not a folder name")
        self.preprocess.check(f"{prefix}.preprocess")
        self.split.check(f"{prefix}.split")


@dataclass
class TaskConfig:
    #: "unconditional" | "pointcloud_conditional" | "completion"
    name: str = MISSING
    #: what the generator is conditioned on: "none" | "pointcloud" | "point_trajectories"
    condition: str = "none"
    #: batch key the stage-1 encoders read: "vertices" (clean vertex samples) or "input_points" (completion:
    #: the noisy tracked surface points); supervision always uses the clean vertices and SDF samples
    input_key: str = "vertices"

    def check(self, prefix: str = "task") -> None:
        _check_choice(f"{prefix}.condition", self.condition, ("none", "pointcloud", "point_trajectories"))
        _check_choice(f"{prefix}.input_key", self.input_key, ("vertices", "input_points"))


@dataclass
class HardwareConfig:
    """Lightning Trainer placement: accelerator, devices, strategy, precision, nodes."""

    accelerator: str = "cpu"
    #: devices per node; under SLURM this must equal the tasks per node (hardware=cluster, hydra/launcher=slurm)
    devices: Any = 1
    strategy: str = "auto"
    precision: str = "32-true"
    num_nodes: int = 1
    #: torch intra-op threads (null: torch's default)
    threads: Optional[int] = None
    #: flush denormal floats to zero on the CPU (``torch.set_flush_denormal``). A trained SDF MLP's softplus (beta
    #: 100) sends values below 1e-38 through the backward pass, each op on them ~100x slower: a quickstart SDF step on
    #: trained weights took 2-3x its time at initialisation. Flushing changes no value above 1e-38.
    flush_denormal: bool = True

    def check(self, prefix: str = "hardware") -> None:
        _check_min(f"{prefix}.threads", self.threads, 1, optional=True)
        _check_min(f"{prefix}.num_nodes", self.num_nodes, 1)


@dataclass
class TrainerConfig:
    """``trainer.*``: fourd's own keys, then every other `lightning.Trainer` argument, passed through as given.

    The pass-through keys default to null, meaning "Lightning's default" (they are left out of the Trainer call), so
    ``trainer.num_sanity_val_steps=0`` works and ``trainer.num_sanity_val_step=0`` is an error naming the key. The
    list is the Trainer's signature less the arguments set elsewhere (`TRAINER_ARGS_SET_ELSEWHERE`); a test keeps
    the two equal (kept by hand so that importing this module does not import Lightning).
    """

    max_epochs: int = 100
    max_steps: int = -1
    #: Lightning's check_val_every_n_epoch
    val_every_n_epochs: int = 1
    #: write checkpoints/last.ckpt (the state to resume from) every this many epochs, and at the end
    last_every_n_epochs: int = 1
    log_every_n_steps: int = 10
    gradient_clip_val: Optional[float] = None
    accumulate_grad_batches: int = 1
    #: Lightning's fast_dev_run: true runs one training and one validation batch, an integer n runs n of each (no
    #: checkpoints, no loggers)
    fast_dev_run: Any = False
    #: batches per epoch, as Lightning reads them: an integer is a count of batches (1: one batch), a float in [0, 1]
    #: a fraction of them (1.0: all); null: all. Typed Any so that an integer stays an integer.
    limit_train_batches: Any = None
    limit_val_batches: Any = None
    deterministic: bool = False
    #: Lightning's enable_progress_bar; false also leaves out the progress-bar callback of callbacks=default
    progress_bar: bool = True
    # ---- passed through to lightning.Trainer when not null
    min_epochs: Any = None
    min_steps: Any = None
    max_time: Any = None
    limit_test_batches: Any = None
    limit_predict_batches: Any = None
    overfit_batches: Any = None
    val_check_interval: Any = None
    num_sanity_val_steps: Any = None
    enable_model_summary: Any = None
    gradient_clip_algorithm: Any = None
    benchmark: Any = None
    inference_mode: Any = None
    use_distributed_sampler: Any = None
    profiler: Any = None
    detect_anomaly: Any = None
    barebones: Any = None
    sync_batchnorm: Any = None
    reload_dataloaders_every_n_epochs: Any = None
    enable_autolog_hparams: Any = None
    model_registry: Any = None

    def check(self, prefix: str = "trainer") -> None:
        """Raise `ConfigError` naming the first of fourd's keys out of range (Lightning checks the others)."""
        if self.max_epochs is None or self.max_epochs < 1:
            raise ConfigError(f"{prefix}.max_epochs", self.max_epochs, "must be >= 1 (a run without an epoch limit "
                                                                       "never ends; trainer.max_steps stops earlier)")
        if self.max_steps != -1:
            _check_min(f"{prefix}.max_steps", self.max_steps, 1)
        for key in ("val_every_n_epochs", "last_every_n_epochs", "log_every_n_steps", "accumulate_grad_batches"):
            _check_min(f"{prefix}.{key}", getattr(self, key), 1)
        _check_min(f"{prefix}.gradient_clip_val", self.gradient_clip_val, 0, optional=True)
        check_batch_limit(f"{prefix}.limit_train_batches", self.limit_train_batches, zero=False)
        for key in ("limit_val_batches", "limit_test_batches", "limit_predict_batches", "overfit_batches"):
            check_batch_limit(f"{prefix}.{key}", getattr(self, key), zero=True)
        fdr = self.fast_dev_run
        if not isinstance(fdr, bool) and not (isinstance(fdr, int) and fdr >= 0):
            raise ConfigError(f"{prefix}.fast_dev_run", fdr, "must be true, false or a count of batches >= 0")


def check_batch_limit(key: str, value, *, zero: bool) -> None:
    """A Lightning batch limit: null, an integer count of batches (>= 1, or >= 0 with ``zero``) or a float fraction
    in (0, 1] ([0, 1] with ``zero``); a bool or a float above 1 (which Lightning would refuse mid-setup, or read as
    100%) is a `ConfigError` naming ``key``."""
    if value is None:
        return
    low = 0 if zero else 1
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(key, value, "must be an integer count of batches or a float fraction in [0, 1]")
    if isinstance(value, int) and value < low:
        raise ConfigError(key, value, f"must be >= {low} batches (or a float fraction in [0, 1])")
    if isinstance(value, float) and not (0.0 <= value <= 1.0 and (zero or value > 0.0)):
        raise ConfigError(key, value, "a float is a fraction of the batches: it must be in "
                                      f"{'[0' if zero else '(0'}, 1] (an integer counts batches)")


#: Trainer arguments set elsewhere: by hardware/, by logger/ and callbacks/, by fourd's own names in TrainerConfig
TRAINER_ARGS_SET_ELSEWHERE = {
    "self", "accelerator", "strategy", "devices", "num_nodes", "precision", "logger", "callbacks", "plugins",
    "default_root_dir", "enable_checkpointing", "enable_progress_bar", "check_val_every_n_epoch",
}
#: TrainerConfig's keys that fourd always passes (the others only when not null)
FOURD_TRAINER_KEYS = ("max_epochs", "max_steps", "val_every_n_epochs", "last_every_n_epochs", "log_every_n_steps",
                      "gradient_clip_val", "accumulate_grad_batches", "fast_dev_run", "limit_train_batches",
                      "limit_val_batches", "deterministic", "progress_bar")


@dataclass
class LimitsConfig:
    """``limits.*``: caps on what a file or a setting could otherwise make unbounded (memory, time). Each is checked
    before anything is read, built or allocated, and a refusal names its key; raise a cap to go beyond it."""

    #: a checkpoint whose stored members unpack to more than this many GiB is refused before it is read (the
    #: paper-sized stage-2 checkpoint, stage 1 embedded and optimiser states included, is well under 1 GiB)
    checkpoint_gib: float = 4.0
    #: marching-cubes grid samples per axis of any extraction (command.resolution)
    resolution: int = 1024
    #: frames of a generated, retargeted or resampled sequence (command.num_frames, command.motion_frames)
    frames: int = 10_000
    #: points per frame or per shape that a command draws or reads (command.num_points, condition_points,
    #: motion_points, num_surface_points, batch_points)
    points: int = 50_000_000
    #: diffusion sampler steps (model.sampler.steps, command.sampler.steps)
    sampler_steps: int = 100_000
    #: largest |value| of a latent read from a file (a retarget motion latent)
    latent_abs: float = 1.0e4

    def check(self, prefix: str = "limits") -> None:
        for key in ("checkpoint_gib", "resolution", "frames", "points", "sampler_steps", "latent_abs"):
            value = getattr(self, key)
            if isinstance(value, bool) or not value > 0:
                raise ConfigError(f"{prefix}.{key}", value, "must be > 0")


def check_size(key: str, value, limit: int, limit_key: str, *, low: int = 1, optional: bool = False) -> None:
    """`ConfigError` unless ``value`` is an integer in [low, limit] (None passes with ``optional``); ``limit_key``
    names the cap (``limits.frames``)."""
    if value is None and optional:
        return
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ConfigError(key, value, f"must be an integer >= {low}")
    if value > limit:
        raise ConfigError(key, value, f"must be <= {limit} ({limit_key}; raise it to go beyond)")


def check_run_name(run_name, key: str = "run_name") -> None:
    """``run_name`` must name a folder inside ``output_dir``: relative, without ``..``."""
    from pathlib import PurePath

    name = "" if run_name is None else str(run_name)
    parts = PurePath(name).parts
    if not name.strip() or PurePath(name).is_absolute() or ".." in parts or name.startswith("~"):
        raise ConfigError(key, run_name, "must be a relative folder name inside output_dir (no '..', not absolute)")


#: keys of a model config (at any depth) that size a network: each must be an integer >= 1 (a list of them: each)
NETWORK_SIZE_KEYS = (
    "latent_dim", "num_parts", "plane_channels", "plane_resolution", "encoder_hidden", "encoder_blocks",
    "decoder_layers", "decoder_hidden", "unet_base_channels", "ae_channels", "classifier_hidden", "motion_hidden",
    "motion_frames", "gru_layers", "keyframes", "width", "depth", "heads", "shape_tokens", "out_dim", "num_tokens",
    "hidden",
)


def check_network_sizes(model, prefix: str = "model") -> None:
    """`ConfigError` naming the first `NETWORK_SIZE_KEYS` entry of ``model`` (plain dicts and lists, any depth) that
    is not a positive integer: a zero-width latent or layer builds, and trains nothing."""
    def walk(node, where):
        if isinstance(node, dict):
            for key, value in node.items():
                here = f"{where}.{key}"
                if key in NETWORK_SIZE_KEYS and value is not None:
                    values = value if isinstance(value, (list, tuple)) else [value]
                    for v in values:
                        if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                            raise ConfigError(here, value, "must be a positive integer (a network width, depth or "
                                                           "count)")
                elif isinstance(value, (dict, list, tuple)):
                    walk(value, here)
        elif isinstance(node, (list, tuple)):
            for i, value in enumerate(node):
                walk(value, f"{where}[{i}]")

    walk(model, prefix)


@dataclass
class PathsConfig:
    """``paths.*`` (conf/paths/default.yaml): where fourd reads and writes, whatever the working directory."""

    #: the project folder (`project_root`)
    root_dir: str = MISSING
    #: datasets and their caches: the dataset configs name folders below it
    data_dir: str = MISSING
    #: run folders: <output_dir>/<run_name>/<time>/
    output_dir: str = MISSING


@dataclass
class TrainStepsConfig:
    """``train.*``: what train.py runs besides fitting."""

    #: after fitting, run ``trainer.test`` on the test split with the best checkpoint's weights (the last weights
    #: when there is no best one); its metrics (``test/<name>``) are logged and returned as ``test_metrics``
    test_after_fit: bool = False


@dataclass
class PreprocessRunConfig:
    """Root of ``python -m fourd.pipeline.preprocess``."""

    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)
    #: write a PNG strip of this many sequences into the run folder (0: none)
    preview_sequences: int = 5
    preview_frames: int = 6
    output_dir: str = "outputs"
    #: show every warning and progress bar of the libraries (fourd.pipeline.quiet)
    verbose: bool = False


@dataclass
class TrainConfig:
    """Root of ``train.py``."""

    model: Any = MISSING
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    task: TaskConfig = field(default_factory=TaskConfig)
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    #: loggers by name (conf/logger/): each node builds a lightning Logger; save_dir is the run folder
    logger: Optional[Dict[str, Any]] = None
    #: callbacks by name (conf/callbacks/): each node builds a lightning Callback
    callbacks: Optional[Dict[str, Any]] = None
    #: metric train.py returns (for Hydra sweepers) and TensorBoard's hp_metric; null: the model's validation
    #: metric (SDF val/sdf_l1, deformation val/correspondence, diffusion val/loss)
    optimized_metric: Optional[str] = None
    seed: int = 0
    run_name: str = "run"
    #: resume: "last" (this run name's newest run folder), a run folder, or a .ckpt file
    ckpt_path: Optional[str] = None
    output_dir: str = "outputs"
    paths: PathsConfig = field(default_factory=PathsConfig)
    #: the config-group choices used, recorded by train() from Hydra (experiment=..., debug=..., hparams_search=...)
    experiment: Optional[str] = None
    smoke: Optional[str] = None
    debug: Optional[str] = None
    hparams_search: Optional[str] = None
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    #: labels of the run, recorded in its config and hyperparameters (and passed to wandb)
    tags: List[str] = field(default_factory=list)
    train: TrainStepsConfig = field(default_factory=TrainStepsConfig)
    #: print the composed config as a tree at the start (it is always saved as <run folder>/config_tree.txt)
    print_config: bool = True
    #: show every warning, tip and progress bar of the libraries, unfiltered (fourd.pipeline.quiet)
    verbose: bool = False


@dataclass
class EvaluateConfig:
    """Root of ``evaluate.py``: ``command`` selects what runs (``conf/command/<name>.yaml``; its own keys)."""

    #: the command's config (conf/command/<name>.yaml); required (None: evaluate.py says how to name one)
    command: Any = None
    dataset: DatasetConfig = field(default_factory=DatasetConfig)
    hardware: HardwareConfig = field(default_factory=HardwareConfig)
    seed: int = 0
    run_name: str = "evaluate"
    output_dir: str = "outputs"
    paths: PathsConfig = field(default_factory=PathsConfig)
    experiment: Optional[str] = None
    limits: LimitsConfig = field(default_factory=LimitsConfig)
    #: show every warning, tip and progress bar of the libraries, unfiltered (fourd.pipeline.quiet)
    verbose: bool = False


def _section(cfg, key: str, schema):
    """``cfg.<key>`` as its dataclass (a DictConfig node of that schema, or plain values)."""
    from omegaconf import OmegaConf

    node = cfg.get(key) if hasattr(cfg, "get") else getattr(cfg, key)
    if isinstance(node, schema):
        return node
    if OmegaConf.is_config(node):  # resolve interpolations while the node is attached to its root
        node = OmegaConf.to_container(node, resolve=True)
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(schema), node or {}))


def check_tags(tags) -> None:
    """``tags`` must be a list of non-empty strings (a bare string would be read letter by letter)."""
    if tags is None:
        return
    if isinstance(tags, str) or not all(isinstance(t, str) and t.strip() for t in tags):
        raise ConfigError("tags", tags if isinstance(tags, str) else list(tags),
                          "must be a list of non-empty strings (tags=[a,b])")


def check_train_config(cfg) -> None:
    """Every range check of a train.py config that needs nothing but the config (run before anything is read, built
    or written): trainer, hardware, task, limits, run_name, dataset and the model's network sizes."""
    from omegaconf import OmegaConf

    _section(cfg, "trainer", TrainerConfig).check()
    _section(cfg, "hardware", HardwareConfig).check()
    _section(cfg, "task", TaskConfig).check()
    _section(cfg, "limits", LimitsConfig).check()
    check_run_name(cfg.run_name)
    check_tags(cfg.get("tags"))
    _section(cfg, "dataset", DatasetConfig).check()
    model = OmegaConf.to_container(cfg.model, resolve=True) if OmegaConf.is_config(cfg.model) else cfg.model
    check_network_sizes(model)


def check_evaluate_config(cfg) -> None:
    """The range checks of an evaluate.py config that need nothing but the config: hardware, limits, run_name."""
    _section(cfg, "hardware", HardwareConfig).check()
    _section(cfg, "limits", LimitsConfig).check()
    check_run_name(cfg.run_name)


# ------------------------------------------------------------------------------------------------ run folders
#: run folders this process claimed, by (output_dir, run_name, pattern), and every folder it created doing so
_CLAIMED: Dict[tuple, str] = {}
CREATED_FOLDERS: List[str] = []


def claim_run_dir(output_dir, run_name, pattern: str = "%Y-%m-%d_%H-%M-%S", *, create: bool = True) -> str:
    """``<output_dir>/<run_name>/<time>``, made unique: when that folder exists (another run started in the same
    second) ``<time>_1``, ``<time>_2``, ... With ``create`` the folder is made here, atomically (``os.mkdir``), so
    two processes never get the same one; the same arguments return the same folder for the rest of the process
    (Hydra reads its run folder more than once). ``run_name`` must stay inside ``output_dir`` (`check_run_name`)."""
    import os
    import time
    from pathlib import Path

    check_run_name(run_name)
    key = (str(output_dir), str(run_name), pattern, create)
    if key in _CLAIMED:
        return _CLAIMED[key]
    parent = Path(str(output_dir)) / str(run_name)
    base, real = Path(str(output_dir)).resolve(), parent.resolve()
    if real != base and base not in real.parents:  # a link inside output_dir that leads out of it
        raise ConfigError("run_name", run_name, f"leads outside output_dir ({parent} is {real})")
    stamp = time.strftime(pattern)
    if create:
        missing = [p for p in [parent, *parent.parents] if not p.exists()]
        parent.mkdir(parents=True, exist_ok=True)
        CREATED_FOLDERS.extend(str(p) for p in missing)
    for k in range(10_000):
        path = parent / (stamp if k == 0 else f"{stamp}_{k}")
        if not create:
            if not path.exists():
                break
            continue
        try:
            os.mkdir(path)
        except FileExistsError:
            continue
        CREATED_FOLDERS.append(str(path))
        break
    else:
        raise ConfigError("run_name", run_name, f"no free run folder under {parent} for {stamp}")
    _CLAIMED[key] = str(path)
    return str(path)


def _multirun() -> bool:
    try:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN
    except Exception:  # noqa: BLE001 - outside a Hydra app: not a multirun
        return False


def _claimed(output_dir, run_name, create: bool) -> str:
    import os
    import sys

    try:
        return claim_run_dir(output_dir, run_name, create=create)
    except ConfigError as exc:
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"configuration error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def resume_folder(output_dir, run_name, ckpt_path) -> Optional[str]:
    """The run folder a resume continues in, or None: ``ckpt_path="last"`` -> the newest
    ``<output_dir>/<run_name>/*/checkpoints/last.ckpt``'s run folder; a run folder holding ``checkpoints/last.ckpt``
    -> that folder; a file in a run folder's ``checkpoints/`` -> that run folder. None for no ``ckpt_path``, a
    ``last`` with nothing to resume, a file elsewhere or a path that does not exist (train.py reports those)."""
    from pathlib import Path

    if ckpt_path in (None, ""):
        return None
    if str(ckpt_path) == "last":
        candidates = list((Path(str(output_dir)) / str(run_name)).glob("*/checkpoints/last.ckpt"))
        newest = max(candidates, key=lambda p: p.stat().st_mtime, default=None)
        return str(newest.parents[1]) if newest is not None else None
    path = Path(str(ckpt_path))
    if path.is_dir():
        return str(path) if (path / "checkpoints" / "last.ckpt").is_file() else None
    if path.is_file() and path.parent.name == "checkpoints":
        return str(path.parents[1])
    return None


def _run_dir_resolver(output_dir, run_name, ckpt_path=None) -> str:
    """``${fourd.run_dir:<output_dir>,<run_name>[,<ckpt_path>]}`` (``hydra.run.dir`` of conf/train.yaml,
    conf/evaluate.yaml): the claimed run folder, or, for a resume, the run folder it continues (`resume_folder`:
    nothing new is made). Hydra resolves it before fourd's error handling runs, so a bad ``run_name`` is reported
    here: one line on stderr and exit 2 (with ``HYDRA_FULL_ERROR=1`` the error is raised instead). Read inside a
    multirun job (Lightning's DDP launcher does), it names a folder without claiming it: the job's folder is the
    sweep's."""
    resumed = None if _multirun() else resume_folder(output_dir, run_name, ckpt_path)
    if resumed is not None:
        return resumed
    return _claimed(output_dir, run_name, create=not _multirun())


def _hydra_subdir_resolver(output_dir, run_name, ckpt_path=None) -> str:
    """``hydra.output_subdir``: ``.hydra`` for a new run; for a resume into an existing run folder
    ``.hydra/resumed-<time>`` (``_1``, ... when taken), so that the run's own ``.hydra/*.yaml`` stay as they were."""
    import time
    from pathlib import Path

    folder = None if _multirun() else resume_folder(output_dir, run_name, ckpt_path)
    if folder is None:
        return ".hydra"
    stamp = time.strftime("%Y-%m-%d_%H-%M-%S")
    for k in range(10_000):
        name = f"resumed-{stamp}" if k == 0 else f"resumed-{stamp}_{k}"
        if not (Path(folder) / ".hydra" / name).exists():
            return f".hydra/{name}"
    raise ConfigError("ckpt_path", ckpt_path, f"no free .hydra/resumed-{stamp}* folder in {folder}")


def _sweep_dir_resolver(output_dir, run_name) -> str:
    """``${fourd.sweep_dir:<output_dir>/multirun,<run_name>}`` (``hydra.sweep.dir``): the claimed sweep folder."""
    return _claimed(output_dir, run_name, create=True)


# ------------------------------------------------------------------------------------------------ the project
#: the environment variable that names the project folder, overriding `project_root`'s search
ROOT_ENV = "FOURD_ROOT"
#: files that mark the project folder: the folder holding both is the project
ROOT_MARKERS = ("pyproject.toml", "conf/train.yaml")


def project_root() -> str:
    """The project folder, absolute: ``$FOURD_ROOT`` when set; else the folder above the ``fourd`` package when it
    holds `ROOT_MARKERS` (a clone, installed with ``pip install -e``); else the nearest folder at or above the working
    directory that holds them; else the working directory. ``${fourd.root:}`` in the configs (``paths.root_dir``)."""
    import os
    from pathlib import Path

    given = os.environ.get(ROOT_ENV)
    if given:
        return str(Path(given).expanduser().resolve())
    here = Path(__file__).resolve().parents[1]
    for folder in (here, *[Path.cwd(), *Path.cwd().parents]):
        if all((folder / marker).is_file() for marker in ROOT_MARKERS):
            return str(folder.resolve())
    return str(Path.cwd().resolve())


def load_project_env() -> Optional[str]:
    """Read ``<project>/.env`` (python-dotenv: ``NAME=value`` lines) into the environment, never replacing a variable
    that is already set, so that ``${oc.env:DT4D_ROOT}`` and the ``paths`` group see it. The entry points call this
    before composing their config. Returns the file read, or None."""
    from pathlib import Path

    from dotenv import load_dotenv

    env = Path(project_root()) / ".env"
    if not env.is_file():
        return None
    load_dotenv(env, override=False)
    return str(env)


def _library_log_level(verbose) -> str:
    """``${fourd.library_log_level:${verbose}}``: the level of the chatty libraries' loggers (alembic, imported with
    Optuna) in Hydra's logging configs: WARNING, or INFO with ``verbose=true`` (fourd.pipeline.quiet)."""
    return "INFO" if verbose in (True, "true", "True") else "WARNING"


def _condition_dim(condition, dim):
    """Channels of the condition tokens the prior cross-attends to, or None for an unconditional prior."""
    return None if condition == "none" else int(dim)


def register_configs() -> None:
    from omegaconf import OmegaConf

    OmegaConf.register_new_resolver("fourd.condition_dim", _condition_dim, replace=True)
    OmegaConf.register_new_resolver("fourd.root", project_root, replace=True, use_cache=True)
    OmegaConf.register_new_resolver("fourd.library_log_level", _library_log_level, replace=True)
    # cached in the config (like Hydra's ${now:}): a sweep's job configs, in this process or a launcher's others,
    # read the folder the sweep claimed instead of claiming one each
    OmegaConf.register_new_resolver("fourd.run_dir", _run_dir_resolver, replace=True, use_cache=True)
    OmegaConf.register_new_resolver("fourd.sweep_dir", _sweep_dir_resolver, replace=True, use_cache=True)
    OmegaConf.register_new_resolver("fourd.hydra_subdir", _hydra_subdir_resolver, replace=True, use_cache=True)
    cs = ConfigStore.instance()
    cs.store(name="preprocess_schema", node=PreprocessRunConfig)
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)


register_configs()
