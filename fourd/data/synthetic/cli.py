"""Command line of the synthetic generator (run as ``python -m fourd.data.synthetic``)."""

from __future__ import annotations

import argparse
import ast
import json
from typing import Optional, Sequence

from fourd.data.synthetic.config import SyntheticConfig
from fourd.data.synthetic.generate import generate_dataset


def _description() -> str:
    """First line of the package docstring (the ``--help`` description)."""
    import fourd.data.synthetic as package

    return package.__doc__.split("\n")[0]


# ------------------------------------------------------------------------------------------------------- CLI
def _parse_value(text: str):
    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        low = text.lower()
        if low in ("true", "false"):
            return low == "true"
        return text



def main(argv: Optional[Sequence[str]] = None) -> dict:
    ap = argparse.ArgumentParser(prog="python -m fourd.data.synthetic", description=_description())
    ap.add_argument("--out", required=True, help="dataset root to write into")
    ap.add_argument("--preset", default="quickstart", help="tiny | quickstart | dt4d")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-humans", action="store_true")
    ap.add_argument("--no-animals", action="store_true")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="SyntheticConfig field overrides")
    args = ap.parse_args(argv)
    overrides = {}
    for item in args.set:
        if "=" not in item:
            ap.error(f"--set expects key=value, got {item!r}")
        key, value = item.split("=", 1)
        overrides[key] = _parse_value(value)
    overrides.setdefault("seed", args.seed)
    if args.no_humans:
        overrides["humans"] = False
    if args.no_animals:
        overrides["animals"] = False
    cfg = SyntheticConfig.preset(args.preset, **overrides)
    summary = generate_dataset(args.out, cfg)
    print(json.dumps(summary, indent=1))
    return summary
