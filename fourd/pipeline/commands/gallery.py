"""``command=gallery``: ``index.html`` for a run folder (`fourd.gallery.write_gallery`), to open in a browser."""

from __future__ import annotations

from pathlib import Path

from omegaconf import OmegaConf

from fourd.gallery import GalleryOptions, write_gallery

CONF = Path(__file__).resolve().parents[3] / "conf" / "command" / "gallery.yaml"
_NOT_OPTIONS = ("name", "run", "out", "dataset_source")


def gallery_options(command) -> GalleryOptions:
    """`GalleryOptions` from a ``command=gallery`` config (conf/command/gallery.yaml), checked."""
    given = OmegaConf.to_container(command, resolve=True) if OmegaConf.is_config(command) else dict(command)
    unknown = sorted(set(given) - set(_NOT_OPTIONS) - set(GalleryOptions.__dataclass_fields__))
    if unknown:
        raise ValueError(f"command.{unknown[0]}: not a gallery option (conf/command/gallery.yaml lists them)")
    opts = GalleryOptions(**{k: v for k, v in given.items() if k not in _NOT_OPTIONS})
    opts.check()
    return opts


def write_run_gallery(run_dir, **overrides) -> Path:
    """index.html for ``run_dir`` with the settings of conf/command/gallery.yaml (``overrides`` replace some);
    what the quickstart calls at its end."""
    command = OmegaConf.merge(OmegaConf.load(CONF), {"run": str(run_dir)}, overrides)
    return write_gallery(run_dir, out=command.out, options=gallery_options(command))


def run(cfg, run_dir: Path) -> dict:
    c = cfg.command
    if c.dataset_source not in ("run", "config"):
        raise ValueError(f"command.dataset_source must be 'run' or 'config', got {c.dataset_source!r}")
    dataset = OmegaConf.to_container(cfg.dataset, resolve=True) if c.dataset_source == "config" else None
    index = write_gallery(Path(c.run), out=c.out, options=gallery_options(c), dataset=dataset)
    return {"run": str(c.run), "index": str(index), "url": index.resolve().as_uri()}
