"""What every system shares: optimiser / scheduler from partial configs, the non-finite-loss guard, the config
stored in each checkpoint (so a checkpoint rebuilds its own network) and safe loading from a checkpoint
(``SDFModule.load_from_checkpoint(path)``, through `fourd.checkpoints`). Pictures and mesh metrics for TensorBoard
are callbacks: `fourd.callbacks`."""

from __future__ import annotations

from typing import Any, Callable, Dict, Optional

import lightning as L
import torch

from fourd.checkpoints import CheckpointError, checkpoint_file, instantiate, read_checkpoint


class NonFiniteLossError(RuntimeError):
    """A loss became NaN or infinite; the run stops before the bad step changes any weight."""


class BaseModule(L.LightningModule):
    """``optimizer``: a partial taking the parameters (``torch.optim.Adam``, ``_partial_: true``); ``scheduler``: a
    partial taking the optimiser, stepped once per epoch, or None."""

    #: the metric that picks the best checkpoint (lower is better)
    monitor: str = "val/loss"

    def __init__(self, *, optimizer: Callable, scheduler: Optional[Callable] = None):
        super().__init__()
        self.optimizer_factory = optimizer
        self.scheduler_factory = scheduler
        #: the full run config (plain containers), written into every checkpoint by train.py
        self.fourd_config: Optional[Dict[str, Any]] = None

    def configure_optimizers(self):
        opt = self.optimizer_factory([p for p in self.parameters() if p.requires_grad])
        if self.scheduler_factory is None:
            return opt
        return {"optimizer": opt, "lr_scheduler": {"scheduler": self.scheduler_factory(opt), "interval": "epoch"}}

    def check_finite(self, loss: torch.Tensor, parts: Dict[str, torch.Tensor]) -> None:
        if not torch.isfinite(loss):
            detail = ", ".join(f"{k}={float(v.detach()):.4g}" for k, v in parts.items())
            raise NonFiniteLossError(
                f"{type(self).__name__}: the training loss is {float(loss)} at epoch {self.current_epoch}, "
                f"global step {self.global_step} ({detail}). The run stopped before this step changed any weight; "
                "the last good checkpoint is kept. Lower the learning rate or check the data."
            )

    def set_run_config(self, config: Dict[str, Any]) -> None:
        """The full run config (plain containers): stored in every checkpoint, its ``model`` section as the
        module's hyperparameters (``hparams``, ``hyper_parameters`` in the checkpoint)."""
        self.fourd_config = config
        self.save_hyperparameters(dict(config["model"]), logger=False)

    def on_save_checkpoint(self, checkpoint: Dict[str, Any]) -> None:
        if self.fourd_config is not None:
            checkpoint["fourd_config"] = self.fourd_config

    @classmethod
    def checkpoint_objects(cls, checkpoint: Dict[str, Any], source: str) -> Dict[str, Any]:
        """Constructor arguments a checkpoint supplies beyond its config (stage 2: the embedded stage 1)."""
        return {}

    @classmethod
    def load_from_checkpoint(cls, checkpoint_path, map_location="cpu", strict: bool = True, *,
                             prefer: str = "best", **_ignored):
        """Rebuild the system a fourd checkpoint holds (a ``.ckpt`` file, or a run folder's one best checkpoint or
        ``last.ckpt`` with ``prefer="last"``) from its stored config, safely (every ``_target_`` allowlisted, no
        pickles; an earlier layout through `fourd.upgrade`), load its weights strictly and return it in eval mode.
        Called on a subclass, the checkpoint must hold that class. Anything else is a `CheckpointError` naming the
        file."""
        file = checkpoint_file(checkpoint_path, prefer=prefer)
        expected = None if cls is BaseModule else f"{cls.__module__}.{cls.__qualname__}"
        ckpt = read_checkpoint(file, map_location=map_location, expected_target=expected)
        config = ckpt["fourd_config"]
        module = instantiate(config["model"], f"{file} (model)", **cls_of(config).checkpoint_objects(ckpt, str(file)))
        try:
            module.load_state_dict(ckpt["state_dict"], strict=strict)
        except RuntimeError as exc:
            raise CheckpointError(f"{file}: weights do not match the network its config builds: "
                                  f"{str(exc).splitlines()[0]}") from None
        module.set_run_config(config)
        module.checkpoint_path = str(file)
        return module.to(map_location).eval()

    def on_train_epoch_start(self) -> None:
        opt = self.optimizers()
        opt = opt[0] if isinstance(opt, list) else opt
        self.log("train/lr", opt.param_groups[0]["lr"], on_step=False, on_epoch=True, batch_size=1, sync_dist=True)


def cls_of(config: Dict[str, Any]) -> type:
    """The system class a run config's (allowlisted) ``model._target_`` names."""
    from hydra.utils import get_class

    return get_class(config["model"]["_target_"])
