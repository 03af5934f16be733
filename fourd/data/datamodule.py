"""`FourDDataModule`: the one LightningDataModule of every stage, over the preprocessing cache.

A batch is a dict with fixed keys (B items, T frames); each stage reads the keys it needs:

=====================  ======================  ======================================================================
key                    shape / dtype           read by
=====================  ======================  ======================================================================
``sdf_points``         (B, P, 3) float32       SDF representation: query points of frame 0 (P = sdf_points_per_item)
``sdf_values``         (B, P) float32          ... their signed distances (negative inside)
``vertices``           (B, T, V, 3) float32    both representations: V sampled vertices, same indices in every frame
``times``              (B, T) float32          deformation representation: frame times in [0, 1]
``condition_points``   (B, C, 3) float32       point-cloud-conditional generation: surface points of frame 0
``input_points``       (B, T, I, 3) float32    completion: the same noisy surface points in every frame
``occupancy_points``   (B, T, Q, 3) float32    completion / validation IoU: uniform points per frame
``occupancy``          (B, T, Q) float32       ... 1 inside, 0 outside
``index``              (B,) int64              item index within its split (``dataset.get_mesh(index)``)
``name``               list of B str           item name
=====================  ======================  ======================================================================

Stage 2 (``latents=<file>``) reads latents encoded by the frozen stage-1 networks instead: batches are
``{"latent": (B, D) float32 z = [s | m], "condition_points": (B, C, 3), "index", "name"}``.

The training loader can be asked for some keys only (``train_keys``, the system's `train_batch_keys`): the SDF
stage's training batches then skip the deformation's and the validation's arrays. ``index`` and ``name`` are always
there.

Training draws a new random subset of SDF and occupancy points at every access; validation and test use a fixed
subset per item.
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path
from typing import Dict, List, Optional, Sequence

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from fourd.config import PreprocessConfig
from fourd.data.formats import MeshSequence
from fourd.data.latent_file import latent_splits, read_latents
from fourd.data.preprocess import as_dataset_config, cache_root, load_item, preprocess_dataset
from fourd.data.split import load_or_make_split

SPLITS = ("train", "val", "test")
#: the array keys of an item (the module docstring's table), in the order they are drawn
KEYS = ("sdf_points", "sdf_values", "vertices", "times", "condition_points", "input_points", "occupancy_points",
        "occupancy")


def check_keys(keys, where: str) -> Optional[tuple]:
    """``keys`` as a tuple of item keys (`KEYS`), or None for all; an unknown one is a ValueError naming ``where``."""
    if keys is None:
        return None
    keys = tuple(keys)
    unknown = [k for k in keys if k not in KEYS]
    if unknown:
        raise ValueError(f"{where}: unknown batch key(s) {unknown}; the keys are {list(KEYS)}")
    return keys


class FourDDataset(Dataset):
    """Items of one split of a preprocessed cache (see the module docstring for the keys)."""

    def __init__(self, items_dir, names: List[str], *, sdf_points: int, occupancy_points: int, train: bool, seed: int = 0,
                 preprocess: Optional[PreprocessConfig] = None, in_memory: bool = False,
                 keys: Optional[Sequence[str]] = None):
        self.items_dir = Path(items_dir)
        #: the array keys each item carries (`KEYS`; None: all of them)
        checked = check_keys(keys, "FourDDataset keys")
        self.keys = set(KEYS if checked is None else checked)  # () is no array key, not every one
        self.in_memory = bool(in_memory)  # keep each item's arrays after its first read (per DataLoader worker)
        self._items: Dict[int, Dict[str, np.ndarray]] = {}
        self.preprocess = preprocess  # when given, every loaded item is checked against its shapes
        self.names = list(names)
        self.sdf_points = sdf_points
        self.occupancy_points = occupancy_points
        self.train = train
        self.seed = seed

    def __len__(self) -> int:
        return len(self.names)

    def path(self, index: int) -> Path:
        return self.items_dir / f"{self.names[index]}.npz"

    def _rng(self, index: int) -> np.random.Generator:
        if self.train:  # a fresh draw each access, different in every DataLoader worker
            return np.random.default_rng([self.seed, index, int(torch.randint(0, 2**31 - 1, (1,)))])
        return np.random.default_rng([self.seed, zlib.crc32(self.names[index].encode())])

    @staticmethod
    def _subset(n: int, k: int, rng: np.random.Generator) -> np.ndarray:
        return rng.choice(n, size=k, replace=n < k)

    def _load(self, index: int) -> Dict[str, np.ndarray]:
        if not self.in_memory:
            return load_item(self.path(index), check=self.preprocess)
        if index not in self._items:
            self._items[index] = load_item(self.path(index), check=self.preprocess)
        return dict(self._items[index])

    def __getitem__(self, index: int) -> Dict[str, object]:
        item = self._load(index)
        rng = self._rng(index)
        keys, out = self.keys, {}
        # both draws are made whatever the keys, so that an item of some keys equals the full item under one seed
        sel = self._subset(item["sdf_points"].shape[1], self.sdf_points, rng)
        occ_sel = self._subset(item["occupancy_points"].shape[1], self.occupancy_points, rng)
        if keys & {"sdf_points", "sdf_values"}:
            sdf_p, sdf_v = item["sdf_points"][:, sel], item["sdf_values"][:, sel]  # (S, P, 3), (S, P)
            if sdf_p.shape[0] == 1:
                sdf_p, sdf_v = sdf_p[0], sdf_v[0]
            out["sdf_points"] = torch.from_numpy(np.ascontiguousarray(sdf_p))
            out["sdf_values"] = torch.from_numpy(np.ascontiguousarray(sdf_v))
        if "vertices" in keys:
            out["vertices"] = torch.from_numpy(np.ascontiguousarray(item["mesh_vertices"][:, item["vertex_indices"]]))
        for key in ("times", "condition_points", "input_points"):
            if key in keys:
                out[key] = torch.from_numpy(item[key])
        if keys & {"occupancy_points", "occupancy"}:
            out["occupancy_points"] = torch.from_numpy(np.ascontiguousarray(item["occupancy_points"][:, occ_sel]))
            out["occupancy"] = torch.from_numpy(item["occupancy"][:, occ_sel].astype(np.float32))
        out = {k: v for k, v in out.items() if k in keys}
        out.update(index=index, name=self.names[index])
        return out

    def get_mesh(self, index: int) -> MeshSequence:
        """The full normalised mesh sequence of item ``index`` (every vertex, the shared faces)."""
        item = load_item(self.path(index), ["mesh_vertices", "faces"], check=self.preprocess)
        return MeshSequence(item["mesh_vertices"], item["faces"])

    def get_arrays(self, index: int) -> Dict[str, np.ndarray]:
        """Every cached array of item ``index``, unsubsampled (with ``in_memory``, the kept arrays themselves: do not
        modify them in place)."""
        return self._load(index)


class LatentDataset(Dataset):
    """Stage-2 items: the latent z (D,) float32 of each item, with its condition points from the cache."""

    def __init__(self, items_dir, names: List[str], latents: np.ndarray):
        if len(names) != len(latents):
            raise ValueError(f"{len(names)} names but {len(latents)} latents")
        self.items_dir = Path(items_dir)
        self.names = list(names)
        self.latents = torch.from_numpy(np.ascontiguousarray(latents, dtype=np.float32))

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, index: int) -> Dict[str, object]:
        item = load_item(self.items_dir / f"{self.names[index]}.npz", ["condition_points"])
        return {"latent": self.latents[index], "condition_points": torch.from_numpy(item["condition_points"]),
                "index": index, "name": self.names[index]}

    def get_mesh(self, index: int) -> MeshSequence:
        item = load_item(self.items_dir / f"{self.names[index]}.npz", ["mesh_vertices", "faces"])
        return MeshSequence(item["mesh_vertices"], item["faces"])


class FourDDataModule(L.LightningDataModule):
    """Builds the split datasets of one dataset config; preprocesses (and generates synthetic data) when missing.

    ``dataset``: a `fourd.config.DatasetConfig`, or a DictConfig / dict with its keys.
    """

    def __init__(self, dataset, *, seed: int = 0, progress: bool = True, latents: Optional[str] = None,
                 train_keys: Optional[Sequence[str]] = None):
        super().__init__()
        self.train_keys = check_keys(train_keys, "FourDDataModule train_keys")  # the training loader's keys
        self.cfg = as_dataset_config(dataset)
        self.seed = seed
        self.progress = progress
        self.latents = latents
        self.latent_stats: Optional[Dict[str, np.ndarray]] = None
        self.datasets: Dict[str, Dataset] = {}

    @property
    def cache_dir(self) -> Path:
        return cache_root(self.cfg)

    def prepare_data(self) -> None:
        preprocess_dataset(self.cfg, progress=self.progress)

    def setup(self, stage: Optional[str] = None) -> None:
        if self.datasets:
            return
        root = self.cache_dir
        if not (root / "index.json").exists():
            preprocess_dataset(self.cfg, progress=self.progress)
        if self.latents is not None:
            return self._setup_latents(root)
        index = json.loads((root / "index.json").read_text())
        split = load_or_make_split(self.cfg, index)
        items = {s["name"]: s["items"] for s in index["sequences"]}
        for part in SPLITS:
            names = [i for seq in split[part] for i in items[seq]]
            self.datasets[part] = FourDDataset(
                root / "items",
                names,
                sdf_points=self.cfg.sdf_points_per_item,
                occupancy_points=self.cfg.occupancy_points_per_item,
                train=part == "train",
                seed=self.seed,
                preprocess=self.cfg.preprocess,
                in_memory=self.cfg.in_memory,
                keys=self.train_keys if part == "train" else None,
            )

    def _setup_latents(self, root: Path) -> None:
        data = read_latents(self.latents)
        self.latent_stats = {"mean": data["mean"], "std": data["std"]}
        splits = latent_splits(data)
        for part in SPLITS:
            names, z = splits.get(part, ([], np.zeros((0, len(data["mean"])), np.float32)))
            self.datasets[part] = LatentDataset(root / "items", names, z)

    def dataset(self, split: str) -> Dataset:
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.setup()
        return self.datasets[split]

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        ds = self.dataset(split)
        if len(ds) == 0:
            raise ValueError(f"the {split!r} split of dataset {self.cfg.name!r} is empty ({self.cfg.cache_dir}/split.json)")
        return DataLoader(
            ds,
            batch_size=self.cfg.batch_size,
            shuffle=shuffle,
            num_workers=self.cfg.num_workers,
            persistent_workers=self.cfg.num_workers > 0,
            drop_last=False,
        )

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", False)
