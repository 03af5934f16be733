"""Everything `train.py` does, callable from Python (tests use it through Hydra's compose API)."""

from __future__ import annotations

import json
import logging
import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Optional

import hydra
import lightning as L
import torch
from omegaconf import DictConfig, OmegaConf

from fourd.checkpoints import CheckpointError, instantiate, read_checkpoint, regular_file, weights_mismatch
from fourd.config import ConfigError, claim_run_dir, resume_folder
from fourd.pipeline.resume import resume_state
from fourd.systems.base import NonFiniteLossError

log = logging.getLogger(__name__)


def run_directory(cfg: DictConfig) -> Path:
    """The Hydra run folder when running under Hydra, else ``<output_dir>/<run_name>/<time>`` (``_1``, ``_2``, ...
    when that exists; not made here)."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        return Path(HydraConfig.get().runtime.output_dir)
    return Path(claim_run_dir(cfg.output_dir, cfg.run_name, create=False))


def resolve_checkpoint(ckpt_path: Optional[str], cfg: DictConfig) -> Optional[str]:
    """``"last"`` -> newest ``last.ckpt`` among this run name's folders; a run folder -> its last.ckpt; a file."""
    if ckpt_path in (None, ""):
        return None
    if ckpt_path == "last":  # the folder Hydra's run folder resolved to (fourd.config.resume_folder)
        folder = resume_folder(cfg.output_dir, cfg.run_name, "last")
        if folder is None:
            raise FileNotFoundError(f"ckpt_path=last: no {Path(cfg.output_dir) / cfg.run_name}/*/checkpoints/last.ckpt to resume")
        return str(Path(folder) / "checkpoints" / "last.ckpt")
    path = Path(ckpt_path)
    if path.is_dir():
        path = path / "checkpoints" / "last.ckpt"
    regular_file(path, f"ckpt_path={ckpt_path!r}: {path}")
    return str(path)


#: keys a resume checkpoint must have besides the weights
RESUME_KEYS = ("optimizer_states", "loops", "epoch", "global_step")


def read_resume_checkpoint(path: str, cfg: DictConfig) -> dict:
    """The checkpoint to resume ``cfg`` from, checked before anything is written: readable, safe, of the same system
    class, a training state (optimizer and loop states). Anything else is a one-line `CheckpointError`."""
    ckpt = read_checkpoint(path, expected_target=cfg.model._target_)
    missing = [k for k in RESUME_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: not a training state to resume (no {', '.join(missing)}); a run folder's "
                              "checkpoints/last.ckpt is")
    for key in ("epoch", "global_step"):
        if isinstance(ckpt[key], bool) or not isinstance(ckpt[key], int) or ckpt[key] < 0:
            raise CheckpointError(f"{path}: its {key} is {ckpt[key]!r}, not a count")
    return ckpt


def check_epochs_left(ckpt: dict, path: str, cfg: DictConfig) -> None:
    """A `ConfigError` on ``trainer.max_epochs`` when the resume checkpoint has already trained that many epochs
    (Lightning would return at once, writing nothing new)."""
    try:
        done = int(ckpt["loops"]["fit_loop"]["epoch_progress"]["current"]["processed"])  # epochs trained
    except (KeyError, TypeError, ValueError):
        raise CheckpointError(f"{path}: its loops hold no fit_loop epoch_progress (not a Lightning training "
                              "state)") from None
    if done >= cfg.trainer.max_epochs:
        raise ConfigError("trainer.max_epochs", cfg.trainer.max_epochs,
                          f"{path} has already trained {done} epochs: nothing is left to train; raise it")


def check_weights_fit(module: L.LightningModule, ckpt: dict, path: str) -> None:
    """`CheckpointError` unless the checkpoint's weights have exactly the module's names and shapes."""
    problem = weights_mismatch({k: tuple(v.shape) for k, v in module.state_dict().items()},
                               {k: tuple(v.shape) for k, v in ckpt["state_dict"].items()})
    if problem is not None:
        raise CheckpointError(f"{path}: its weights do not fit the network this config builds ({problem})")


def _first_line(exc: BaseException) -> str:
    while exc.__cause__ is not None:
        exc = exc.__cause__
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text.splitlines()[0][:300] if text else ''}"


def build_module(cfg: DictConfig, checkpoint: Optional[dict] = None, source: str = "") -> L.LightningModule:
    """The system of ``cfg.model`` (a trusted, live config), with the run config attached; resuming, the objects the
    checkpoint supplies (stage 2: its embedded stage 1) instead of loading them again. A model config that does not
    build is a `ConfigError` on ``model``; so are an optimiser or scheduler that its settings cannot make."""
    from hydra.errors import InstantiationException

    objects = {}
    if checkpoint is not None:
        objects = hydra.utils.get_class(cfg.model._target_).checkpoint_objects(checkpoint, source)
    try:
        module = instantiate(cfg.model, "the run config", trusted=True, **objects)
    except InstantiationException as exc:
        raise ConfigError("model", cfg.model.get("_target_"), f"does not build ({_first_line(exc)})") from exc
    module.set_run_config(OmegaConf.to_container(cfg, resolve=True))
    return module


_KINDS = {int: (int, float), float: (int, float), bool: (bool,), str: (str,)}


def check_factory_settings(node, key: str) -> None:
    """Each setting of an optimiser or scheduler config (``model.optimizer``, ``model.scheduler``) must be an
    argument of its class, of the kind the class declares (its annotation, else its default): ``lr=abc`` or
    ``step_size=abc`` is a `ConfigError` naming the key, not an error at the first step of training."""
    import inspect

    if node is None or not hasattr(node, "items") or "_target_" not in node:
        return
    node = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else dict(node)
    try:
        params = inspect.signature(hydra.utils.get_class(node["_target_"]).__init__).parameters
    except Exception as exc:  # noqa: BLE001 - an unimportable target: named with its cause
        raise ConfigError(f"{key}._target_", node["_target_"], f"cannot be imported ({_first_line(exc)})") from exc
    takes_any = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    for name, value in node.items():
        if name.startswith("_"):
            continue
        if name not in params:
            if takes_any:
                continue
            raise ConfigError(f"{key}.{name}", value, f"is not an argument of {node['_target_']}")
        param = params[name]
        kind = {"int": int, "float": float, "bool": bool, "str": str}.get(param.annotation, param.annotation)
        if kind not in _KINDS:
            default = param.default
            kind = type(default) if type(default) in _KINDS else None
        if kind is None or value is None:
            continue
        ok = isinstance(value, _KINDS[kind]) and (kind is bool or not isinstance(value, bool))
        if not ok:
            article = "an" if kind is int else "a"
            raise ConfigError(f"{key}.{name}", value, f"must be {article} {kind.__name__} ({node['_target_']})")


def fresh_optimizers(module: L.LightningModule) -> tuple:
    """``(optimizers, schedulers)`` as lists, built once from the module's ``configure_optimizers`` (what Lightning
    will build again in ``fit``), so that settings it cannot use fail here, naming ``model.optimizer`` or
    ``model.scheduler``, before any file is written."""
    opt_factory = getattr(module, "optimizer_factory", None)
    if opt_factory is None:  # not a fourd BaseModule: Lightning's own hook
        out = module.configure_optimizers()
        return ([out] if isinstance(out, torch.optim.Optimizer) else list(out)), []
    params = [p for p in module.parameters() if p.requires_grad]
    try:
        opt = opt_factory(params)
    except (TypeError, ValueError, KeyError) as exc:
        raise ConfigError("model.optimizer", getattr(opt_factory, "func", opt_factory).__name__,
                          f"cannot be built from its settings ({_first_line(exc)})") from exc
    schedulers = []
    if module.scheduler_factory is not None:
        try:
            schedulers.append(module.scheduler_factory(opt))
        except (TypeError, ValueError, KeyError, ZeroDivisionError) as exc:
            raise ConfigError("model.scheduler", getattr(module.scheduler_factory, "func", "").__name__,
                              f"cannot be built from its settings ({_first_line(exc)})") from exc
    return [opt], schedulers


def build_datamodule(cfg: DictConfig, module: L.LightningModule) -> L.LightningDataModule:
    from fourd.data.datamodule import FourDDataModule

    kwargs = module.datamodule_kwargs() if hasattr(module, "datamodule_kwargs") else {}
    return FourDDataModule(cfg.dataset, seed=cfg.seed, **kwargs)


def _group(node) -> dict:
    """``{name: node}`` of a ``logger`` / ``callbacks`` group, leaving out entries set to null (``logger.csv=null``)."""
    if node is None:
        return {}
    return {name: sub for name, sub in node.items() if sub is not None}


def build_loggers(cfg: DictConfig, run_dir: Path) -> list:
    """One Lightning logger per entry of ``cfg.logger`` (conf/logger/), each writing under the run folder."""
    loggers = []
    for name, node in _group(cfg.get("logger")).items():
        try:
            loggers.append(hydra.utils.instantiate(node, save_dir=str(run_dir)))
        except Exception as exc:  # hydra wraps the cause (a missing optional package, a bad argument)
            cause = exc.__cause__ or exc
            raise ConfigError(f"logger.{name}", node.get("_target_"), f"could not be built: {cause}") from exc
    return loggers


def _callback_class(name: str, node) -> type:
    target = node.get("_target_") if isinstance(node, DictConfig) else None
    if not target:
        raise ConfigError(f"callbacks.{name}", node, "has no _target_")
    try:
        return hydra.utils.get_class(target)
    except Exception as exc:
        raise ConfigError(f"callbacks.{name}._target_", target, f"cannot be imported: {exc}") from exc


def build_callbacks(cfg: DictConfig, run_dir: Path, monitor: str) -> list:
    """One callback per entry of ``cfg.callbacks`` (conf/callbacks/), then the last.ckpt checkpoint.

    ``monitor: null`` becomes the model's validation metric ``monitor``, ``dirpath: null`` the run's checkpoints/
    folder; with ``trainer.progress_bar=false`` progress-bar callbacks are left out; a RichProgressBar without the
    rich package falls back to TQDM with a warning.
    """
    from lightning.pytorch.callbacks import ModelCheckpoint, ProgressBar, RichProgressBar, TQDMProgressBar

    tr = cfg.trainer
    if tr.last_every_n_epochs < 1:
        raise ConfigError("trainer.last_every_n_epochs", tr.last_every_n_epochs, "must be >= 1")
    callbacks = []
    for name, node in _group(cfg.get("callbacks")).items():
        cls = _callback_class(name, node)
        if issubclass(cls, ProgressBar):
            if not tr.progress_bar:
                continue
            if issubclass(cls, RichProgressBar):
                try:
                    import rich  # noqa: F401
                except ImportError:
                    log.warning("callbacks.%s: the rich package is missing; using a TQDM progress bar", name)
                    callbacks.append(TQDMProgressBar())
                    continue
        kwargs = {}
        if "monitor" in node and node.monitor is None:
            kwargs["monitor"] = monitor
        if "dirpath" in node and node.dirpath is None:
            kwargs["dirpath"] = str(run_dir / "checkpoints")
        try:
            callbacks.append(hydra.utils.instantiate(node, **kwargs))
        except Exception as exc:
            raise ConfigError(f"callbacks.{name}", node._target_,
                              f"could not be built: {exc.__cause__ or exc}") from exc
    # last.ckpt has a callback of its own: Lightning's save_last only rewrites it when a new best is saved, so a
    # run whose validation metric stopped improving would resume from its best epoch and lose the epochs after it
    callbacks.append(ModelCheckpoint(dirpath=run_dir / "checkpoints", filename="last", monitor=None, save_top_k=1,
                                     every_n_epochs=tr.last_every_n_epochs, save_on_train_epoch_end=True,
                                     enable_version_counter=False))
    return callbacks


#: fourd's names for Trainer arguments (conf trainer.* -> lightning.Trainer); fourd-only keys map to None
_TRAINER_RENAMES = {"val_every_n_epochs": "check_val_every_n_epoch", "progress_bar": "enable_progress_bar",
                    "last_every_n_epochs": None}


def trainer_arguments(cfg: DictConfig) -> dict:
    """``cfg.trainer`` as `lightning.Trainer` keyword arguments: fourd's keys always (renamed where fourd spells them
    its own way), every other key when it is not null; a key the installed Trainer does not take is an error."""
    import inspect

    from fourd.config import FOURD_TRAINER_KEYS

    accepted = set(inspect.signature(L.Trainer.__init__).parameters)
    args = {}
    for key, value in OmegaConf.to_container(cfg.trainer, resolve=True).items():
        arg = _TRAINER_RENAMES.get(key, key)
        if arg is None or (value is None and key not in FOURD_TRAINER_KEYS):
            continue
        if arg not in accepted:
            raise ConfigError(f"trainer.{key}", value, "is not a lightning.Trainer argument")
        args[arg] = value
    if not cfg.get("verbose", False):
        args.setdefault("enable_model_summary", False)  # fourd logs its own one-line summary (fourd.pipeline.quiet)
    return args


class _HparamsMetric(L.Callback):
    """After each validation, ``hp_metric`` = the run's optimized metric, so TensorBoard's hparams view shows it."""

    def __init__(self, name: str):
        self.name = name

    def on_validation_end(self, trainer, pl_module) -> None:
        from lightning.pytorch.loggers import TensorBoardLogger

        value = trainer.callback_metrics.get(self.name)
        if trainer.sanity_checking or value is None:
            return
        for logger in trainer.loggers:
            if isinstance(logger, TensorBoardLogger):
                logger.log_metrics({"hp_metric": float(value)}, step=trainer.global_step)


def build_trainer(cfg: DictConfig, run_dir: Path, monitor: str, callbacks=(), plugins=()) -> L.Trainer:
    """The Trainer of a run: placement from ``cfg.hardware``, every ``cfg.trainer`` key passed through, the loggers
    of ``cfg.logger`` and the callbacks of ``cfg.callbacks`` (plus last.ckpt, and ``callbacks`` given in Python),
    all under ``run_dir``. Settings Lightning refuses are a `ConfigError` naming the groups. Writes nothing."""
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    hw = cfg.hardware
    try:
        return L.Trainer(
            accelerator=hw.accelerator, devices=hw.devices, strategy=hw.strategy, precision=hw.precision,
            num_nodes=hw.num_nodes, default_root_dir=str(run_dir), logger=build_loggers(cfg, run_dir) or False,
            callbacks=build_callbacks(cfg, run_dir, monitor) + [_HparamsMetric(optimized_metric_name(cfg, monitor)),
                                                                *callbacks],
            plugins=list(plugins) or None, **trainer_arguments(cfg),
        )
    except MisconfigurationException as exc:
        raise ConfigError("hardware", f"{hw.accelerator}/{hw.devices}/{hw.strategy}",
                          f"refused by Lightning with these trainer.* settings ({_first_line(exc)})") from exc


def optimized_metric_name(cfg: DictConfig, monitor: str) -> str:
    """``cfg.optimized_metric``, or the model's validation metric when it is null."""
    return cfg.get("optimized_metric") or monitor


def flat_hyperparameters(cfg: DictConfig) -> dict:
    """The resolved run config as ``{"model.optimizer.lr": 1e-4, ...}`` (lists as strings) for the loggers."""
    out = {}

    def walk(prefix: str, node) -> None:
        if isinstance(node, dict):
            for k, v in node.items():
                walk(f"{prefix}.{k}" if prefix else str(k), v)
        else:
            out[prefix] = node if isinstance(node, (bool, int, float, str)) or node is None else str(node)

    walk("", OmegaConf.to_container(cfg, resolve=True))
    return out


def log_hyperparameters(trainer: L.Trainer, cfg: DictConfig, *, resumed: bool = False) -> None:
    """Every logger records the run config; TensorBoard also opens its hparams session with ``hp_metric`` (a resumed
    run continues the session its run folder already has: no second one, no ``hp_metric`` NaN at step 0)."""
    from lightning.pytorch.loggers import TensorBoardLogger

    params = flat_hyperparameters(cfg)
    for logger in trainer.loggers:
        if isinstance(logger, TensorBoardLogger) and not resumed:
            logger.log_hyperparams(params, metrics={"hp_metric": float("nan")})
        else:
            logger.log_hyperparams(params)


def record_choices(cfg: DictConfig) -> None:
    """Write the config-group choices of this Hydra run (``experiment``, ``smoke``, ``debug``, ``hparams_search``) into
    ``cfg``,
    so the saved config.yaml names them (their files are ``@package _global_`` overlays that set no key of their own)."""
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return
    choices = HydraConfig.get().runtime.choices
    for key in ("experiment", "smoke", "debug", "hparams_search"):
        if key in cfg and cfg.get(key) is None and choices.get(key) is not None:
            cfg[key] = choices[key]


# ------------------------------------------------------------------------------------------- DDP under Hydra
#: environment variable holding the running Hydra job (run folder and overrides) for Lightning's DDP children
DDP_JOB_ENV = "FOURD_HYDRA_JOB"


def remember_job_for_ddp_children() -> None:
    """Record this Hydra job's run folder and overrides in the environment that Lightning's DDP children inherit."""
    from hydra.core.hydra_config import HydraConfig

    if HydraConfig.initialized():
        hc = HydraConfig.get()
        os.environ[DDP_JOB_ENV] = json.dumps({"run_dir": hc.runtime.output_dir, "overrides": list(hc.overrides.task)})


#: what Lightning's DDP launcher sets in the launching process and leaves behind
_DDP_LAUNCH_ENV = ("LOCAL_RANK", "NODE_RANK", "WORLD_SIZE", "MASTER_ADDR", "MASTER_PORT")


@contextmanager
def isolated_ddp_launch():
    """Run one job, then undo what Lightning's DDP launcher left in this process (its process group, ``LOCAL_RANK``
    and the other variables above), so the next job of an in-process Hydra multirun starts its own ranks instead of
    taking ``LOCAL_RANK`` for ranks started externally and waiting on the previous job's exited children.
    A process that already had ``LOCAL_RANK`` (a DDP child, torchrun) is left alone."""
    before = {k: os.environ.get(k) for k in _DDP_LAUNCH_ENV}
    try:
        yield
    finally:
        if before["LOCAL_RANK"] is None:
            if torch.distributed.is_available() and torch.distributed.is_initialized():
                torch.distributed.destroy_process_group()
            for key, value in before.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value


def ddp_child_argv(argv: list, environ=os.environ) -> Optional[list]:
    """For a DDP child process that Lightning started (``LOCAL_RANK`` > 0), the command line of its parent's job.

    Lightning re-runs ``sys.argv`` in each child: with ``-m`` (or a sweeper that sets ``hydra.mode=MULTIRUN``) that
    would launch the whole sweep again on every rank. The child instead runs exactly its parent's job: the same
    overrides (a sweeper's chosen values included), in the same run folder, in RUN mode. ``None`` for any other
    process.
    """
    job = environ.get(DDP_JOB_ENV)
    if job is None or environ.get("LOCAL_RANK", "0") == "0":
        return None
    job = json.loads(job)
    rank = environ["LOCAL_RANK"]
    return [argv[0], *job["overrides"], "hydra.mode=RUN", f'hydra.run.dir="{job["run_dir"]}"',
            "hydra.output_subdir=null", f"hydra.job.name=train_ddp_process_{rank}"]


def configure_torch(hardware) -> None:
    """This process's torch settings from ``hardware``: intra-op threads (``threads``, null keeps torch's) and
    flushing denormal floats to zero on the CPU (``flush_denormal``)."""
    if hardware.threads is not None:
        if isinstance(hardware.threads, bool) or int(hardware.threads) < 1:
            raise ConfigError("hardware.threads", hardware.threads, "must be >= 1 (or null: torch's default)")
        torch.set_num_threads(int(hardware.threads))
    torch.set_flush_denormal(bool(hardware.get("flush_denormal", True)))


def train(cfg: DictConfig, run_dir: Optional[Path] = None, *, callbacks=()) -> dict:
    """Train ``cfg.model`` on ``cfg.dataset``; returns ``{"run_dir", "last", "best", "metrics", "global_step",
    "epochs", "optimized_metric", "optimized_metric_name", "test_metrics"}`` (absolute paths; ``optimized_metric``:
    the last value of ``cfg.optimized_metric``, by default the model's validation metric, or None if it was never
    logged; ``test_metrics``: those of ``train.test_after_fit``, else None). ``callbacks``: more Lightning callbacks
    for the Trainer (the quickstart's progress lines).

    Everything the config and a resume checkpoint can get wrong is checked before the run folder is written: the
    settings, the checkpoint (`read_resume_checkpoint`; what of it reaches Lightning: `fourd.pipeline.resume`),
    the network, optimiser, loggers, callbacks and Trainer, then the data splits. A NaN or infinite loss raises
    `NonFiniteLossError` (with the path of the last good checkpoint in the log).
    """
    from fourd.checkpoints import set_checkpoint_limit
    from fourd.config import check_train_config
    from fourd.pipeline import quiet
    from fourd.pipeline.config_tree import print_config_tree, write_config_tree

    quiet.configure(cfg.get("verbose", False))
    check_train_config(cfg)
    set_checkpoint_limit(cfg.limits.checkpoint_gib)
    run_dir = Path(os.path.realpath(run_dir if run_dir is not None else run_directory(cfg)))
    record_choices(cfg)
    ckpt = resolve_checkpoint(cfg.ckpt_path, cfg)
    resumed = read_resume_checkpoint(ckpt, cfg) if ckpt is not None else None
    configure_torch(cfg.hardware)
    for key in ("optimizer", "scheduler"):
        check_factory_settings(cfg.model.get(key), f"model.{key}")
    L.seed_everything(cfg.seed, workers=True, verbose=False)
    module = build_module(cfg, resumed, ckpt or "")
    optimizers, schedulers = fresh_optimizers(module)
    check_sampler_setting(cfg, module)
    if resumed is not None:
        check_weights_fit(module, resumed, ckpt)
        check_epochs_left(resumed, ckpt, cfg)
        if Path(ckpt).parent.name == "checkpoints":
            # resume inside the checkpoint's own run folder: TensorBoard curves and best-checkpoint tracking continue
            run_dir = Path(os.path.realpath(Path(ckpt).parent.parent))
            log.info("resuming %s in its run folder %s", ckpt, run_dir)
    io = None
    if resumed is not None:
        from fourd.pipeline.resume import ResumeCheckpointIO

        io = ResumeCheckpointIO()
    trainer = build_trainer(cfg, run_dir, module.monitor, callbacks, plugins=[io] if io is not None else ())
    if resumed is not None:
        io.hand_over(ckpt, resume_state(resumed, ckpt, trainer, optimizers, schedulers))
        del resumed
    del optimizers, schedulers
    encoding = None
    if hasattr(module, "latents_file"):  # stage 2: encode the dataset with the frozen stage 1 first
        from fourd.data.datamodule import FourDDataModule

        module.latents_file = module.latents_file or str(run_dir / "latents.npz")
        encoding = FourDDataModule(cfg.dataset, seed=cfg.seed, progress=False)
        check_splits(cfg, encoding)
    datamodule = build_datamodule(cfg, module)
    if encoding is None:
        check_splits(cfg, datamodule)
    # ---- nothing above wrote into the run folder; from here on the run exists
    run_dir.mkdir(parents=True, exist_ok=True)
    name = "config.yaml" if ckpt is None else f"config-resumed-{time.strftime('%Y%m%d-%H%M%S')}.yaml"
    config_file = run_dir / name
    for k in range(1, 1000):  # two resumes started in one second keep both configs
        if not config_file.exists():
            break
        config_file = run_dir / f"{Path(name).stem}_{k}.yaml"
    config_file.write_text(OmegaConf.to_yaml(cfg, resolve=True))
    tree = write_config_tree(cfg, run_dir / config_file.name.replace("config", "config_tree", 1).replace(".yaml", ".txt"))
    if cfg.get("print_config", True):
        print_config_tree(tree)
    log.info("%s", quiet.model_summary(module))
    if encoding is not None:
        from fourd.pipeline.encoding import ensure_latents

        ensure_latents(module.latents_file, module.stage1, encoding)
    log_hyperparameters(trainer, cfg, resumed=ckpt is not None)
    last = run_dir / "checkpoints" / "last.ckpt"
    try:
        with quiet.fit_warnings(module, resumed=ckpt is not None):
            trainer.fit(module, datamodule=datamodule, ckpt_path=ckpt, weights_only=True)
    except NonFiniteLossError:
        log.error("stopped: non-finite loss; last good checkpoint: %s", last if last.exists() else "none yet")
        raise
    best = next((cb.best_model_path for cb in trainer.checkpoint_callbacks if cb.monitor is not None), None)
    n = cfg.trainer.last_every_n_epochs
    saved_at_end = trainer.current_epoch == trainer.max_epochs and trainer.max_epochs % n == 0
    if trainer.global_step > 0 and not cfg.trainer.fast_dev_run and not saved_at_end:
        trainer.save_checkpoint(last)  # stopped mid-epoch (max_steps) or after an epoch that was not a multiple of n
    metrics = scalar_metrics(trainer)
    name = optimized_metric_name(cfg, module.monitor)
    if cfg.get("optimized_metric") and name not in metrics and not cfg.trainer.fast_dev_run:
        raise ConfigError("optimized_metric", name, f"was never logged; logged metrics: {sorted(metrics)}")
    test_metrics = None
    if cfg.get("train", {}).get("test_after_fit", False):
        test_metrics = test_after_fit(trainer, module, datamodule, best or None)
    return {"run_dir": str(run_dir), "last": str(last) if last.exists() else None,
            "best": os.path.realpath(best) if best else None, "metrics": metrics,
            "global_step": trainer.global_step, "epochs": trainer.current_epoch,
            "optimized_metric": metrics.get(name), "optimized_metric_name": name, "test_metrics": test_metrics}


def scalar_metrics(trainer: L.Trainer) -> dict:
    """The trainer's logged scalar metrics as floats."""
    return {k: float(v) for k, v in trainer.callback_metrics.items() if torch.is_tensor(v) and v.numel() == 1}


def test_after_fit(trainer: L.Trainer, module: L.LightningModule, datamodule, best: Optional[str]) -> dict:
    """``train.test_after_fit``: ``trainer.test`` on the test split, with the weights of the best checkpoint (read
    back through `fourd.checkpoints.read_checkpoint`, as any checkpoint is) or, without one, the final weights;
    returns the ``test/<name>`` metrics."""
    if best:
        module.load_state_dict(read_checkpoint(best)["state_dict"])
        log.info("testing the best checkpoint %s on the test split", best)
    else:
        log.info("testing the final weights on the test split (no best checkpoint)")
    trainer.test(module, datamodule=datamodule, verbose=False)
    return {k: v for k, v in scalar_metrics(trainer).items() if k.startswith("test/")}


def done_line(result: dict) -> str:
    """The one line train.py logs at the end: the run folder, its optimized metric, steps, the checkpoints (the whole
    result is in the run folder's config and loggers)."""
    value = result.get("optimized_metric")
    metric = f"{result.get('optimized_metric_name')} {value:.4g}" if value is not None else "no validation metric"
    parts = [str(result["run_dir"]), metric, f"{result.get('global_step')} steps"]
    if result.get("test_metrics"):
        parts.append(", ".join(f"{k} {v:.4g}" for k, v in sorted(result["test_metrics"].items())))
    parts.append(f"best {result['best']}" if result.get("best") else f"last {result.get('last')}")
    return "; ".join(parts)


def check_sampler_setting(cfg: DictConfig, module) -> None:
    """Stage 2: the model's sampler (previews during training) within ``limits.sampler_steps`` and its schedule."""
    if getattr(module, "sampler", None) is None or getattr(module, "diffusion", None) is None:
        return
    from fourd.pipeline.generate import check_sampler

    check_sampler(module.sampler, module.diffusion, "model.sampler", max_steps=int(cfg.limits.sampler_steps))


def check_splits(cfg: DictConfig, datamodule) -> None:
    """Set up the dataset (preprocessing its cache when missing) and refuse an empty training split, or an empty
    validation split while validation runs, before the run folder is made."""
    from fourd.data.split import DatasetError

    datamodule.setup()
    parts = ["train"] + ([] if cfg.trainer.limit_val_batches == 0 else ["val"])
    if cfg.get("train", {}).get("test_after_fit", False):
        parts.append("test")
    for part in parts:
        if len(datamodule.dataset(part)) == 0:
            raise DatasetError(f"dataset {cfg.dataset.name!r}: its {part!r} split is empty (dataset.split, "
                               f"{cfg.dataset.cache_dir}/split.json)")
