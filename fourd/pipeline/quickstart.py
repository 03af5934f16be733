"""The quickstart: every stage of the method on the embedded synthetic dataset, in one run folder.

    python -m fourd.pipeline.quickstart [experiment=smoke] [key=value ...]   (keys of conf/quickstart.yaml)

Each training stage is a normal train.py run composed from conf/train.yaml through Hydra's compose API, so what
the quickstart does is exactly what the command lines do; the run folders are
``<paths.output_dir>/quickstart/<time>/{sdf,deformation,diffusion}``, the samples and the retargeting example beside
them. ``experiment=<name>`` merges ``conf/quickstart/<name>.yaml`` over conf/quickstart.yaml first:
``experiment=smoke`` is the smoke run (every stage and output in about a minute, ``outputs/smoke/<time>/``).
"""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

import lightning as L
from omegaconf import OmegaConf

CONF_DIR = Path(__file__).resolve().parents[2] / "conf"
log = logging.getLogger("fourd.quickstart")


STAGES = ("sdf", "deformation", "diffusion", "diffusion_conditional")


def stage_overrides(cfg, stage: str) -> list:
    """The Hydra overrides of conf/train.yaml that make quickstart stage ``stage`` (one of `STAGES`), without the
    stage-1 checkpoint paths that stage 2 adds. One home for the composition: the quickstart, its tests and the
    benchmarks that train "the quickstart's SDF" all call this."""
    if stage not in STAGES:
        raise ValueError(f"quickstart stage must be one of {STAGES}, got {stage!r}")
    common = [f"dataset={cfg.dataset}"] + ([f"output_dir={cfg.output_dir}"] if cfg.get("output_dir") else [])
    return common + list(cfg.common) + list(cfg.conditional.overrides if stage == "diffusion_conditional"
                                            else cfg[stage])


def use_checkpoints(cfg) -> dict:
    """``cfg.use_checkpoint``: for each of `STAGES`, which of its checkpoints the later stages read, "best" (its
    validation monitor's) or "last"; a stage left out reads "best"."""
    given = dict(cfg.get("use_checkpoint") or {})
    unknown = sorted(set(given) - set(STAGES))
    if unknown:
        raise ValueError(f"use_checkpoint: unknown stage(s) {unknown}; stages are {list(STAGES)}")
    bad = {k: v for k, v in given.items() if v not in ("best", "last")}
    if bad:
        raise ValueError(f"use_checkpoint: each stage reads 'best' or 'last', got {bad}")
    return {stage: given.get(stage, "best") for stage in STAGES}


class StageProgress(L.Callback):
    """Logs a line every ``max_epochs // lines`` epochs (and at the last) while a stage trains: epoch, step, the
    training loss, the stage's validation metric when one is known, the time elapsed and the time left estimated
    from the epochs so far."""

    def __init__(self, stage: str, *, lines: int = 20, write=None):
        self.stage, self.lines = stage, max(1, int(lines))
        self.write = write or log.info
        self.start = None

    def on_train_start(self, trainer, module) -> None:
        self.start = time.perf_counter()

    def on_train_epoch_end(self, trainer, module) -> None:
        done, total = trainer.current_epoch + 1, trainer.max_epochs
        if done % max(1, total // self.lines) and done != total:
            return
        metrics = trainer.callback_metrics
        elapsed = time.perf_counter() - self.start
        left = elapsed / done * (total - done)
        parts = [f"[{self.stage}] epoch {done}/{total}", f"step {trainer.global_step}"]
        for key in ("train/loss_epoch", module.monitor):
            if key in metrics:
                parts.append(f"{key.replace('_epoch', '')} {float(metrics[key]):.4g}")
        parts += [f"{_clock(elapsed)} elapsed", f"~{_clock(left)} left"]
        self.write("  ".join(parts))


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m}:{s:02d}"


def compose_stage(overrides):
    """The train.py config of a quickstart stage (`stage_overrides`), composed through Hydra's compose API."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(str(CONF_DIR), version_base="1.3"):
        return compose("train", list(overrides))


def _train(stage_overrides, run_dir: Path, use: str = "best", lines: int = 20) -> dict:
    from fourd.pipeline.training import train

    cfg = compose_stage(stage_overrides)
    t0 = time.perf_counter()
    log.info("%s: training %s epochs (%s)", run_dir.name, cfg.trainer.max_epochs, cfg.model._target_.rsplit(".", 1)[-1])
    result = train(cfg, run_dir, callbacks=[StageProgress(run_dir.name, lines=lines)])
    result["use"] = (result["best"] or result["last"]) if use == "best" else result["last"]  # no best before validation
    result["seconds"] = round(time.perf_counter() - t0, 1)
    log.info("%s: done in %.1f s; the next stages read %s", run_dir.name, result["seconds"], result["use"])
    return result


def run(cfg) -> dict:
    from fourd.data.datamodule import FourDDataModule
    from fourd.io.export import export_sequence
    from fourd.io.preview import save_comparison, save_gif
    from fourd.pipeline.commands.gallery import write_run_gallery
    from fourd.pipeline.generate import generate
    from fourd.pipeline.retarget import retarget
    from fourd.systems.diffusion import LatentDiffusionModule

    from fourd.config import claim_run_dir

    use = use_checkpoints(cfg)
    first = compose_stage(stage_overrides(cfg, "sdf"))  # the paths and the dataset every stage shares
    output_dir = cfg.get("output_dir") or first.paths.output_dir
    root = Path(claim_run_dir(output_dir, cfg.get("run_name") or "quickstart")).resolve()  # <time>, or <time>_1 ...
    summary = {"run_dir": str(root)}
    t_start = time.perf_counter()
    lines = int(cfg.get("progress_lines", 20))
    sdf = _train(stage_overrides(cfg, "sdf"), root / "sdf", use["sdf"], lines)
    deformation = _train(stage_overrides(cfg, "deformation"), root / "deformation", use["deformation"], lines)
    stage1 = [f"model.stage1.sdf={sdf['use']}", f"model.stage1.deformation={deformation['use']}"]
    diffusion = _train(stage_overrides(cfg, "diffusion") + stage1, root / "diffusion", use["diffusion"], lines)
    summary["stages"] = {"sdf": sdf, "deformation": deformation, "diffusion": diffusion}
    if cfg.conditional.enabled:
        summary["stages"]["diffusion_conditional"] = _train(
            stage_overrides(cfg, "diffusion_conditional") + stage1,
            root / "diffusion_conditional", use["diffusion_conditional"], lines)

    module = LatentDiffusionModule.load_from_checkpoint(diffusion["use"])
    s = cfg.samples
    samples = generate(module, s.num_samples, num_frames=s.num_frames, resolution=s.resolution, seed=s.seed)
    out = root / "samples"
    good = []
    for i, sample in enumerate(samples):
        if sample.sequence is None:
            log.warning("sample %d: %s", i, sample.error)
            continue
        export_sequence(sample.sequence, out, f"sample_{i:03d}", formats=list(s.formats), rig=sample.rig)
        save_gif(out / f"sample_{i:03d}.gif", sample.sequence)
        good.append((f"sample {i}", sample.sequence))
    if good:
        summary["samples_preview"] = str(save_comparison(out / "samples.png", good, num_frames=6, size=160))
    summary["samples"] = {"generated": len(samples), "with_surface": len(good),
                          "extract_seconds_mean": float(sum(x.extract_seconds for x in samples) / len(samples))}

    dm = FourDDataModule(first.dataset, progress=False)
    if cfg.conditional.enabled:
        summary["conditional"] = _conditional_samples(cfg.conditional, summary["stages"]["diffusion_conditional"],
                                                      dm.dataset("test"), root / "conditional")

    # retargeting: one test sequence's motion on two other shapes
    r = cfg.retarget
    test = dm.dataset(r.split)
    motion_name = str(r.motion)
    motion = test.get_mesh(_item_index(test, motion_name, f"retarget.motion (split {r.split})"))
    rows = [(f"motion: {motion_name}", motion)]
    for name in r.shapes:
        shape = test.get_mesh(_item_index(test, str(name), f"retarget.shapes (split {r.split})"))
        moved = retarget(module.stage1, shape_source=shape, motion_source=motion, resolution=r.resolution)
        export_sequence(moved, root / "retarget", f"{name}__with__{motion_name}", formats=["glb", "npz"])
        rows += [(f"shape: {name}", shape.select_frames([0] * motion.num_frames)), ("retargeted", moved)]
    summary["retarget_preview"] = str(save_comparison(root / "retarget" / "retarget.png", rows, num_frames=6, size=140))
    summary["seconds"] = round(time.perf_counter() - t_start, 1)
    (root / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    summary["gallery"] = str(write_run_gallery(root))  # index.html: every sequence playable beside its comparisons
    print(json.dumps({k: summary[k] for k in ("run_dir", "samples", "samples_preview", "conditional",
                                              "retarget_preview", "gallery", "seconds") if k in summary}, indent=1))
    return summary


def _conditional_samples(c, stage: dict, test, out: Path) -> dict:
    """Samples of the point-cloud-conditional model for the first ``c.num_conditions`` test items, each shown below
    its condition points and the item's ground truth (``conditional/conditional.png``), and whether they follow
    their conditions: the frame-0 Chamfer-L1 to the condition points of each sample, of the model's unconditional
    output and of the stage-1 reconstruction (``condition_fidelity``, `fourd.eval.condition`)."""
    import numpy as np

    from fourd.eval.condition import condition_references, summarise, surface_chamfer

    from fourd.io.export import export_sequence
    from fourd.io.preview import save_comparison
    from fourd.pipeline.generate import generate
    from fourd.systems.diffusion import LatentDiffusionModule

    module = LatentDiffusionModule.load_from_checkpoint(stage["use"])
    count = min(int(c.num_conditions), len(test))
    points = np.stack([test.get_arrays(i)["condition_points"].astype(np.float32) for i in range(count)])
    samples = generate(module, count, num_frames=int(c.num_frames), resolution=int(c.resolution), seed=int(c.seed),
                       condition_points=points)
    rows, made, figures = [], 0, []
    for i, sample in enumerate(samples):
        name = test.names[i]
        rows.append((f"condition: {name} (frame-0 points)", np.repeat(points[i][None], 6, 0)))
        if sample.sequence is None:
            log.warning("conditional sample for %s: %s", name, sample.error)
            figures.append(None)
            continue
        figures.append(surface_chamfer(sample.sequence.vertices[0], sample.sequence.faces, points[i],
                                       num_points=int(c.metric_points), seed=int(c.seed)))
        export_sequence(sample.sequence, out, f"{name}__sample", formats=["glb", "npz"])
        rows += [("sample", sample.sequence), ("ground truth", test.get_mesh(i))]
        made += 1
    preview = save_comparison(out / "conditional.png", rows, num_frames=6, size=140)
    items = [test.get_arrays(i) for i in range(count)]
    references = condition_references(module, points, seed=int(c.seed), sampler={}, resolution=int(c.resolution),
                                      num_points=int(c.metric_points),
                                      items=[a["mesh_vertices"][0, a["vertex_indices"]] for a in items])
    fidelity = summarise(figures, references)
    fidelity["per_condition"] = [{"condition": test.names[i], "conditional": figures[i], **references[i]}
                                 for i in range(count)]
    return {"conditions": count, "with_surface": made, "preview": str(preview), "condition_fidelity": fidelity}


def _item_index(dataset, name: str, key: str) -> int:
    if name not in dataset.names:
        raise ValueError(f"{key}: no item {name!r}; the split has {', '.join(dataset.names)}")
    return dataset.names.index(name)


def load_config(argv):
    """conf/quickstart.yaml, then ``conf/quickstart/<experiment>.yaml`` when ``experiment=<name>`` is given, then the
    other ``key=value`` arguments. A misspelled key, a value that does not parse or an unknown experiment is a
    `ConfigError` naming it."""
    from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

    from fourd.config import ConfigError

    base = OmegaConf.load(CONF_DIR / "quickstart.yaml")
    OmegaConf.set_struct(base, True)  # a misspelled key is an error that names it
    try:
        given = OmegaConf.from_dotlist(list(argv))
    except Exception as exc:  # noqa: BLE001 - YAML's errors of a value that does not parse
        raise ConfigError("quickstart arguments", list(argv), f"do not parse as key=value "
                                                              f"({str(exc).splitlines()[0]})") from None
    name = given.get("experiment")
    layers = [base]
    if name is not None:
        overlay = CONF_DIR / "quickstart" / f"{name}.yaml"
        if not overlay.is_file():
            names = sorted(p.stem for p in (CONF_DIR / "quickstart").glob("*.yaml"))
            raise ConfigError("experiment", name, f"no conf/quickstart/{name}.yaml; the quickstart's experiments are "
                                                  f"{', '.join(names)}")
        layers.append(OmegaConf.load(overlay))
    try:
        return OmegaConf.merge(*layers, given)
    except ConfigKeyError as exc:
        raise ConfigError(str(exc.full_key), None, "is not a key of conf/quickstart.yaml") from None
    except OmegaConfBaseException as exc:
        raise ConfigError(str(exc.full_key), None, str(exc.msg).splitlines()[0]) from None


def main(argv=None) -> None:
    import fourd.config  # (schemas and resolvers)
    from fourd.pipeline import quiet
    from fourd.pipeline.cli import run_entry

    fourd.config.load_project_env()
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s] %(message)s")
    cfg = run_entry(load_config, sys.argv[1:] if argv is None else argv)
    quiet.configure(cfg.get("verbose", False))
    run_entry(run, cfg)


if __name__ == "__main__":
    main()
