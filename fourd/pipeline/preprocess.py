"""The preprocessing command line, ``python -m fourd.pipeline.preprocess [dataset=...] [key=value ...]``
(conf/preprocess.yaml): generate the synthetic data when its folder is empty, preprocess into the cache
(`fourd.data.preprocess`), write the split and a preview strip into the run folder."""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import numpy as np

from fourd.config import ConfigError
from fourd.data.formats import FormatError, MeshSequence
from fourd.data.preprocess import as_dataset_config, load_item, preprocess_dataset
from fourd.data.split import DatasetError, load_or_make_split

__all__ = ["run", "main"]

log = logging.getLogger(__name__)


def run(cfg) -> dict:
    """Generate (if configured), preprocess, split, and write a preview strip into the current run folder."""
    from fourd.pipeline import quiet

    quiet.configure(cfg.get("verbose", False))
    ds = as_dataset_config(cfg.dataset)
    root = preprocess_dataset(ds)
    index = json.loads((root / "index.json").read_text())
    split = load_or_make_split(ds, index)
    report = json.loads((root / "report.json").read_text())
    out = {"cache": str(root), "split": {k: len(v) for k, v in split.items()}, **report["summary"]}
    if cfg.preview_sequences > 0 and index["sequences"]:
        from fourd.io.preview import save_strip

        picks = np.linspace(0, len(index["sequences"]) - 1, min(cfg.preview_sequences, len(index["sequences"])))
        names = [index["sequences"][int(i)]["items"][0] for i in np.unique(np.round(picks).astype(int))]
        seqs = [MeshSequence(*(load_item(root / "items" / f"{n}.npz", ["mesh_vertices", "faces"]).values())) for n in names]
        run_dir = _run_dir()
        out["preview"] = str(run_dir / "preview.png")
        save_strip(out["preview"], seqs, num_frames=cfg.preview_frames, titles=names)
    log.info("%s", json.dumps(out))
    print(json.dumps(out, indent=1))
    return out


def _run_dir() -> Path:
    from hydra.core.hydra_config import HydraConfig

    return Path(HydraConfig.get().runtime.output_dir) if HydraConfig.initialized() else Path.cwd()


def _run_or_exit(cfg) -> dict:
    """`run`, with a bad setting (exit 2), or unusable data or a folder that cannot be read or written (exit 1),
    reported as one line instead of a traceback."""
    try:
        return run(cfg)
    except ConfigError as exc:
        log.error("configuration error: %s", exc)
        print(f"configuration error: {exc}", file=sys.stderr)
        raise SystemExit(2)
    except (OSError, DatasetError, FormatError) as exc:
        message = " ".join(str(exc).split())  # one line, whatever the message holds
        log.error("%s", message)
        print(f"error: {message}", file=sys.stderr)
        raise SystemExit(1)


def main() -> None:
    import hydra

    import fourd.config  # (registers the schemas)

    fourd.config.load_project_env()  # <project>/.env, before the config is composed
    hydra.main(config_path="../../conf", config_name="preprocess", version_base="1.3")(_run_or_exit)()


if __name__ == "__main__":
    main()
