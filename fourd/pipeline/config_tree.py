"""The composed config as a tree (lightning-hydra-template's ``print_config_tree``): each top-level section a branch
holding its YAML, in the order a reader looks for them; written into the run folder (``config_tree.txt``) and
printed at the start of a run (``print_config=true``)."""

from __future__ import annotations

from pathlib import Path
from typing import List

from omegaconf import DictConfig, OmegaConf

#: sections shown first, in this order; the others follow in the config's own order
FIRST = ("run_name", "tags", "model", "dataset", "task", "trainer", "callbacks", "logger", "hardware", "paths")


def config_tree(cfg: DictConfig) -> str:
    """The resolved ``cfg`` as a rich tree rendered to plain text (no colour codes)."""
    from rich.console import Console
    from rich.syntax import Syntax
    from rich.tree import Tree

    plain = OmegaConf.to_container(cfg, resolve=True)
    order: List[str] = [k for k in FIRST if k in plain] + [k for k in plain if k not in FIRST]
    tree = Tree("config", guide_style="dim")
    scalars = {}
    for key in order:
        value = plain[key]
        if isinstance(value, dict):
            branch = tree.add(key)
            text = OmegaConf.to_yaml(OmegaConf.create(value)).rstrip() if value else "{}"
            branch.add(Syntax(text, "yaml", theme="ansi_light", background_color="default"))
        else:
            scalars[key] = value
    if scalars:
        tree.add("run").add(Syntax(OmegaConf.to_yaml(OmegaConf.create(scalars)).rstrip(), "yaml",
                                   theme="ansi_light", background_color="default"))
    console = Console(width=120, record=True, color_system=None, force_terminal=False, file=_Null())
    console.print(tree)
    return console.export_text()


class _Null:
    def write(self, text: str) -> int:
        return len(text)

    def flush(self) -> None:
        pass


def write_config_tree(cfg: DictConfig, path: Path) -> str:
    """Write `config_tree` of ``cfg`` to ``path``; returns the text."""
    text = config_tree(cfg)
    Path(path).write_text(text)
    return text


def print_config_tree(text: str) -> None:
    """Print a rendered tree to stdout (not the log file: the run folder holds it already)."""
    import sys

    sys.stdout.write(text)
    sys.stdout.flush()
