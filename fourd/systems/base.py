"""What every system shares: optimiser / scheduler from partial configs, the non-finite-loss guard, the config
stored in each checkpoint (so a checkpoint rebuilds its own network) and safe loading from a checkpoint
(``SDFModule.load_from_checkpoint(path)``, through `fourd.checkpoints`). Pictures and mesh metrics for TensorBoard
are callbacks: `fourd.callbacks`."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any, Callable, Dict, Optional

import lightning as L
import torch

from fourd.checkpoints import CheckpointError, checkpoint_file, instantiate, read_checkpoint

log = logging.getLogger(__name__)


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

    def train_batch_keys(self) -> Optional[tuple]:
        """The batch keys (`fourd.data.datamodule`) a training step reads, so that the training loader builds only
        those; None: every key. Validation and test batches always carry every key (the mesh callbacks read them)."""
        return None

    def datamodule_kwargs(self) -> Dict[str, Any]:
        """Keyword arguments of `fourd.data.datamodule.FourDDataModule` this system's training needs."""
        return {"train_keys": self.train_batch_keys()}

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
    def load_from_checkpoint(cls, checkpoint_path, map_location="cpu", hparams_file=None, strict: Optional[bool] = None,
                             weights_only: Optional[bool] = None, *, prefer: str = "best", **kwargs):
        """Rebuild the system a fourd checkpoint holds, with Lightning's arguments, safely.

        ``checkpoint_path``: a ``.ckpt`` file, or a run folder (its one best checkpoint, or ``last.ckpt`` with
        ``prefer="last"``). The system is built from the checkpoint's stored config (every ``_target_`` allowlisted,
        no pickles; an earlier layout through `fourd.upgrade`), its weights loaded, and it is returned in eval mode.
        Called on a subclass, the checkpoint must hold that class.

        * ``map_location``: as `torch.load` takes it (a device string, a `torch.device`, a device index, a dict
          ``{"cuda:0": "cpu"}`` or a callable ``(storage, location)``); the system ends on the device its weights
          were mapped to. fourd's default is ``"cpu"`` (Lightning's is None, the saved device).
        * ``strict``: True (the default, also for None): the weights must be exactly the network's; False: missing
          or unexpected weight names are allowed (and logged), a shape that differs is still refused.
        * ``**kwargs``: overrides of the stored model config (``sign_weight=0.1``, ``net={"decoder_hidden": 64}``:
          dicts merge into the stored node), checked as a stored config is: plain values, allowlisted targets, no
          interpolation, positive network sizes, and the network they build (on the meta device first) no larger
          than ``limits.checkpoint_gib``. A key the model config does not have is an error naming it.
        * ``hparams_file``: a YAML file of such overrides (a mapping of model config keys), applied before the
          keyword arguments; a logger's flattened ``hparams.yaml`` (``model.net.latent_dim: ...``) is refused.
        * ``weights_only``: fourd reads every checkpoint with ``weights_only=True``; False is refused.

        Anything wrong with the file is a `CheckpointError` naming it; a bad argument a `ValueError` naming it.
        """
        if weights_only is False:
            raise ValueError("weights_only=False: fourd reads checkpoints with weights_only=True only (no pickled "
                             "objects); leave it out")
        if not isinstance(checkpoint_path, (str, Path)):
            raise ValueError(f"checkpoint_path: give the path of a .ckpt file or a run folder, not a "
                             f"{type(checkpoint_path).__name__}")
        file = checkpoint_file(checkpoint_path, prefer=prefer)
        expected = None if cls is BaseModule else f"{cls.__module__}.{cls.__qualname__}"
        location = map_location
        if isinstance(map_location, int) and not isinstance(map_location, bool):
            location = torch.device(map_location)  # a device index, as Lightning takes it
        strict = True if strict is None else bool(strict)
        ckpt = read_checkpoint(file, map_location=location, expected_target=expected, strict=strict)
        config = ckpt["fourd_config"]
        overrides = model_overrides(hparams_file, kwargs)
        if overrides:
            config = dict(config, model=overridden_model(config["model"], overrides, f"{file} (overrides)"))
            check_network_size(config["model"], ckpt, f"{file} (overrides)")
        module = instantiate(config["model"], f"{file} (model)", **cls_of(config).checkpoint_objects(ckpt, str(file)))
        try:
            result = module.load_state_dict(ckpt["state_dict"], strict=strict)
        except RuntimeError as exc:
            raise CheckpointError(f"{file}: weights do not match the network its config builds: "
                                  f"{str(exc).splitlines()[0]}") from None
        if not strict and (result.missing_keys or result.unexpected_keys):
            log.warning("%s: loaded with strict=False: %d weights of the network not in the file, %d of the file not "
                        "in the network", file, len(result.missing_keys), len(result.unexpected_keys))
        module.set_run_config(config)
        module.checkpoint_path = str(file)
        device = next((t.device for t in ckpt["state_dict"].values() if torch.is_tensor(t)), torch.device("cpu"))
        return module.to(device).eval()

    def test_step(self, batch, batch_idx):
        """The validation step on a test batch, its metrics logged as ``test/<name>`` (``train.test_after_fit``)."""
        self._metric_prefix = "test/"
        try:
            return self.validation_step(batch, batch_idx)
        finally:
            self._metric_prefix = None

    def log(self, name: str, value, *args, **kwargs) -> None:
        """Lightning's ``log``; inside `test_step` a ``val/<name>`` metric is logged as ``test/<name>``."""
        prefix = getattr(self, "_metric_prefix", None)
        if prefix is not None and name.startswith("val/"):
            name = prefix + name[len("val/"):]
        super().log(name, value, *args, **kwargs)

    # the learning rate is logged once, by Lightning's LearningRateMonitor (callbacks.lr_monitor: lr-<optimizer>)


def cls_of(config: Dict[str, Any]) -> type:
    """The system class a run config's (allowlisted) ``model._target_`` names."""
    from hydra.utils import get_class

    return get_class(config["model"]["_target_"])


def model_overrides(hparams_file, kwargs: Dict[str, Any]) -> Dict[str, Any]:
    """The model-config overrides of a `BaseModule.load_from_checkpoint` call: ``hparams_file`` (a YAML mapping of
    model config keys) first, then the keyword arguments. Only plain values (numbers, strings, booleans, None, lists
    and dicts of them) are taken; anything else is a `ValueError` naming the argument."""
    overrides: Dict[str, Any] = {}
    if hparams_file is not None:
        from omegaconf import OmegaConf

        path = Path(hparams_file)
        if not path.is_file():
            raise ValueError(f"hparams_file={str(hparams_file)!r}: no such file")
        loaded = OmegaConf.to_container(OmegaConf.load(path), resolve=False)
        if not isinstance(loaded, dict):
            raise ValueError(f"hparams_file={str(hparams_file)!r}: holds a {type(loaded).__name__}, not a mapping of "
                             "model config keys")
        dotted = sorted(k for k in loaded if "." in str(k))
        if dotted:
            raise ValueError(f"hparams_file={str(hparams_file)!r}: holds flattened keys ({dotted[0]!r}, ...), a logger's "
                             "record of the run config; a fourd checkpoint carries its own config: give changes as "
                             "a mapping of model keys (net: {decoder_hidden: 64}) or as keyword arguments")
        overrides.update(loaded)
    for key, value in kwargs.items():
        _check_plain(value, key)
        overrides[key] = value
    return overrides


def _check_plain(value, key: str) -> None:
    if value is None or isinstance(value, (bool, int, float, str)):
        return
    if isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{key}[{i}]")
        return
    if isinstance(value, dict):
        for k, v in value.items():
            _check_plain(v, f"{key}.{k}")
        return
    raise ValueError(f"{key}: a {type(value).__name__} is not a config value (numbers, strings, booleans, lists, dicts)")


def overridden_model(stored: Dict[str, Any], overrides: Dict[str, Any], source: str) -> Dict[str, Any]:
    """``stored`` (a checked model config) with ``overrides`` merged in (a dict into a dict node, anything else
    replacing), checked as a stored config is: allowlisted targets, no interpolation or missing value
    (`fourd.checkpoints.check_targets`), positive network sizes. A key ``stored`` does not have, at any depth, is a
    `ValueError` naming it with the keys there are."""
    import copy

    from fourd.checkpoints import check_targets
    from fourd.config import ConfigError, check_network_sizes

    def merge(node: Dict[str, Any], extra: Dict[str, Any], where: str) -> Dict[str, Any]:
        out = dict(node)
        for key, value in extra.items():
            if key not in node:
                raise ValueError(f"{where}{key}: not a key of the stored model config{' node ' + where[:-1] if where else ''}"
                                 f" (its keys: {', '.join(sorted(map(str, node)))})")
            if isinstance(value, dict) and isinstance(node[key], dict):
                out[key] = merge(node[key], value, f"{where}{key}.")
            else:
                out[key] = copy.deepcopy(list(value) if isinstance(value, tuple) else value)
        return out

    model = merge(stored, overrides, "")
    check_targets(model, source)
    try:
        check_network_sizes(model)
    except ConfigError as exc:
        raise ValueError(f"{source}: {exc}") from None
    return model


def check_network_size(model: Dict[str, Any], ckpt: Dict[str, Any], source: str) -> None:
    """Build ``model`` on the meta device (no memory) and refuse it, with a `CheckpointError` naming ``source``, when its
    weights would take more than ``limits.checkpoint_gib``: overrides cannot allocate an unbounded network."""
    from fourd.checkpoints import checkpoint_limit_bytes

    with torch.device("meta"):
        objects = cls_of({"model": model}).checkpoint_objects(ckpt, source)
        built = instantiate(model, source, **objects)
    size = sum(t.numel() * t.element_size() for t in built.state_dict().values())
    limit = checkpoint_limit_bytes()
    if size > limit:
        raise CheckpointError(f"{source}: the network these overrides build holds {size / 2**30:.2f} GiB of weights, "
                              f"more than limits.checkpoint_gib={limit / 2**30:g}")
