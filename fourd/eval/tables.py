"""The paper's Tables 1 and 2 as markdown, from the metrics' dicts (`fourd.eval.metrics.generation_metrics`,
`fourd.eval.reconstruction.completion_metrics`)."""

from __future__ import annotations

import math
from typing import Mapping

__all__ = ["format_table1", "format_table2"]


def _cell(row: Mapping, key: str, scale: float, digits: int) -> str:
    value = row.get(key)
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{float(value) * scale:.{digits}f}"


def format_table1(rows: Mapping[str, Mapping], *, mmd_scale: float = 1e3, digits: int = 1) -> str:
    """Markdown table laid out like the paper's Table 1.

    Args:
        rows: method name -> dict with ``mmd`` (raw), ``cov`` and ``1nna`` (fractions, as returned by
            :func:`generation_metrics`) and optionally ``time`` (seconds); missing values print ``-``.
        mmd_scale: factor MMD is printed with, named in the header. The paper prints MMD without a stated
            unit (16.4 for Ours); with the paper's normalisation raw 4D Chamfer distances are of order
            1e-2, so the default prints MMD x 10^3.
        digits: decimals, 1 as in the paper.
    """
    exp = math.log10(mmd_scale) if mmd_scale > 0 else 0.5
    if mmd_scale == 1:
        unit = ""
    elif abs(exp - round(exp)) < 1e-9:
        unit = f" (×10^{int(round(exp))})"
    else:
        unit = f" (×{mmd_scale:g})"
    lines = [
        f"| Method | MMD{unit} ↓ | COV (%) ↑ | 1-NNA (%) ↓ | Time (s) ↓ |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for name, row in rows.items():
        lines.append(
            f"| {name} | {_cell(row, 'mmd', mmd_scale, digits)} | {_cell(row, 'cov', 100.0, digits)} "
            f"| {_cell(row, '1nna', 100.0, digits)} | {_cell(row, 'time', 1.0, digits)} |"
        )
    return "\n".join(lines)


def format_table2(rows: Mapping[str, Mapping], *, digits: int = 3) -> str:
    """Markdown table laid out like the paper's Table 2: IoU (%), Chamfer-L1 and correspondence error.

    Args:
        rows: method name -> dict with ``iou`` (fraction), ``chamfer_l1`` and ``correspondence`` (raw, in the
            data's units), as returned by :func:`completion_metrics`; missing values print ``-``.
        digits: decimals of Chamfer-L1 and correspondence (3 as in the paper); IoU prints with 1.
    """
    lines = [
        "| Method | IoU (%) ↑ | Chamfer-L1 ↓ | Correspondence ↓ |",
        "| --- | ---: | ---: | ---: |",
    ]
    for name, row in rows.items():
        lines.append(
            f"| {name} | {_cell(row, 'iou', 100.0, 1)} | {_cell(row, 'chamfer_l1', 1.0, digits)} "
            f"| {_cell(row, 'correspondence', 1.0, digits)} |"
        )
    return "\n".join(lines)
