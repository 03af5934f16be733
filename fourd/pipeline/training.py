"""Everything `train.py` does, callable from Python (tests use it through Hydra's compose API)."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Optional

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf

from fourd.systems.base import NonFiniteLossError

log = logging.getLogger(__name__)


def run_directory(cfg: DictConfig) -> Path:
    """The Hydra run folder when running under Hydra, else ``<output_dir>/<run_name>/<time>``."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(cfg.output_dir) / cfg.run_name / time.strftime("%Y-%m-%d_%H-%M-%S")


def resolve_checkpoint(ckpt_path: Optional[str], cfg: DictConfig, run_dir: Path) -> Optional[str]:
    """``"last"`` -> newest ``last.ckpt`` among this run name's folders; a run folder -> its last.ckpt; a file."""
    if ckpt_path in (None, ""):
        return None
    if ckpt_path == "last":
        candidates = [p for p in (Path(cfg.output_dir) / cfg.run_name).glob("*/checkpoints/last.ckpt")
                      if run_dir.resolve() not in p.resolve().parents]
        if not candidates:
            raise FileNotFoundError(f"ckpt_path=last: no {Path(cfg.output_dir) / cfg.run_name}/*/checkpoints/last.ckpt to resume")
        return str(max(candidates, key=lambda p: p.stat().st_mtime))
    path = Path(ckpt_path)
    if path.is_dir():
        path = path / "checkpoints" / "last.ckpt"
    if not path.is_file():
        raise FileNotFoundError(f"ckpt_path={ckpt_path!r}: {path} does not exist")
    return str(path)


def build_module(cfg: DictConfig) -> L.LightningModule:
    module = hydra.utils.instantiate(cfg.model)
    module.fourd_config = OmegaConf.to_container(cfg, resolve=True)
    return module


def build_datamodule(cfg: DictConfig, module: L.LightningModule) -> L.LightningDataModule:
    from fourd.data.datamodule import FourDDataModule

    kwargs = module.datamodule_kwargs() if hasattr(module, "datamodule_kwargs") else {}
    return FourDDataModule(cfg.dataset, seed=cfg.seed, **kwargs)


def build_trainer(cfg: DictConfig, run_dir: Path, monitor: str, callbacks=()) -> L.Trainer:
    from lightning.pytorch.callbacks import ModelCheckpoint
    from lightning.pytorch.loggers import TensorBoardLogger

    hw, tr = cfg.hardware, cfg.trainer
    if tr.last_every_n_epochs < 1:
        raise ValueError(f"trainer.last_every_n_epochs must be >= 1, got {tr.last_every_n_epochs}")
    best = ModelCheckpoint(dirpath=run_dir / "checkpoints", filename="best-{epoch:04d}", monitor=monitor,
                           mode="min", save_top_k=1, auto_insert_metric_name=False)
    # last.ckpt has a callback of its own: Lightning's save_last only rewrites it when a new best is saved, so a
    # run whose validation metric stopped improving would resume from its best epoch and lose the epochs after it
    last = ModelCheckpoint(dirpath=run_dir / "checkpoints", filename="last", monitor=None, save_top_k=1,
                           every_n_epochs=tr.last_every_n_epochs, save_on_train_epoch_end=True,
                           enable_version_counter=False)
    return L.Trainer(
        accelerator=hw.accelerator, devices=hw.devices, strategy=hw.strategy, precision=hw.precision,
        num_nodes=hw.num_nodes, max_epochs=tr.max_epochs, max_steps=tr.max_steps,
        check_val_every_n_epoch=tr.val_every_n_epochs, log_every_n_steps=tr.log_every_n_steps,
        gradient_clip_val=tr.gradient_clip_val, accumulate_grad_batches=tr.accumulate_grad_batches,
        fast_dev_run=tr.fast_dev_run, limit_train_batches=tr.limit_train_batches,
        limit_val_batches=tr.limit_val_batches, deterministic=tr.deterministic, default_root_dir=str(run_dir),
        logger=TensorBoardLogger(save_dir=str(run_dir), name="tensorboard", version=""),
        callbacks=[best, last, *callbacks],
        enable_progress_bar=tr.progress_bar,
    )


def train(cfg: DictConfig, run_dir: Optional[Path] = None, *, callbacks=()) -> dict:
    """Train ``cfg.model`` on ``cfg.dataset``; returns ``{"run_dir", "last", "best", "metrics"}``.
    ``callbacks``: more Lightning callbacks for the Trainer (the quickstart's progress lines).

    A NaN or infinite loss raises `NonFiniteLossError` (with the path of the last good checkpoint in the log).
    """
    run_dir = Path(run_dir) if run_dir is not None else run_directory(cfg)
    ckpt = resolve_checkpoint(cfg.ckpt_path, cfg, run_dir)
    if ckpt is not None and Path(ckpt).parent.name == "checkpoints":
        # resume inside the checkpoint's own run folder: TensorBoard curves and best-checkpoint tracking continue
        run_dir = Path(ckpt).parent.parent
        log.info("resuming %s in its run folder %s", ckpt, run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    if cfg.hardware.threads:
        torch.set_num_threads(int(cfg.hardware.threads))
    L.seed_everything(cfg.seed, workers=True)
    (run_dir / ("config.yaml" if ckpt is None else f"config-resumed-{time.strftime('%Y%m%d-%H%M%S')}.yaml")).write_text(
        OmegaConf.to_yaml(cfg, resolve=True))
    module = build_module(cfg)
    if hasattr(module, "latents_file"):  # stage 2: encode the dataset with the frozen stage-1 checkpoints first
        from fourd.data.datamodule import FourDDataModule
        from fourd.pipeline.latents import ensure_latents

        module.latents_file = module.latents_file or str(run_dir / "latents.npz")
        ensure_latents(module.latents_file, module.stage1["sdf"], module.stage1["deformation"],
                       FourDDataModule(cfg.dataset, seed=cfg.seed, progress=False))
    datamodule = build_datamodule(cfg, module)
    trainer = build_trainer(cfg, run_dir, module.monitor, callbacks)
    last = run_dir / "checkpoints" / "last.ckpt"
    try:
        trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt, weights_only=True)
    except NonFiniteLossError:
        log.error("stopped: non-finite loss; last good checkpoint: %s", last if last.exists() else "none yet")
        raise
    best, _ = trainer.checkpoint_callbacks
    n = cfg.trainer.last_every_n_epochs
    saved_at_end = trainer.current_epoch == trainer.max_epochs and trainer.max_epochs % n == 0
    if trainer.global_step > 0 and not cfg.trainer.fast_dev_run and not saved_at_end:
        trainer.save_checkpoint(last)  # stopped mid-epoch (max_steps) or after an epoch that was not a multiple of n
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1}
    return {"run_dir": str(run_dir), "last": str(last) if last.exists() else None, "best": best.best_model_path or None,
            "metrics": metrics, "global_step": trainer.global_step}
