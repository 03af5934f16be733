"""A gallery page for a run folder: ``index.html`` that plays every sequence (turn, zoom) beside what it is compared
with, from file:// with no network (the viewer, three.js, is vendored in ``viewer/``).

    from fourd.gallery import write_gallery
    write_gallery("outputs/quickstart/<time>")          # -> outputs/quickstart/<time>/index.html

or ``python evaluate.py command=gallery command.run=<run folder>`` (conf/command/gallery.yaml).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

from fourd.gallery.cards import Card, Model, RunPage, Section, View
from fourd.gallery.page import GalleryOptions, write_page
from fourd.gallery.runs import RUN_KINDS, collect, detect_kind

__all__ = ["RUN_KINDS", "GalleryOptions", "Card", "Model", "RunPage", "Section", "View", "collect", "detect_kind",
           "write_gallery", "write_page"]


def write_gallery(run_dir, *, out=None, options: Optional[GalleryOptions] = None, dataset=None) -> Path:
    """Write ``index.html`` (and ``gallery/``) for the run folder ``run_dir`` of the quickstart or of evaluate.py
    command=sample, generation_metrics, retarget or completion, into ``out`` (default: the run folder).

    dataset: a dataset config to read comparison items from (ground truth, condition points, retargeting sources);
    None: the one the run recorded. Returns the path of index.html. A ValueError names the folder when it is no
    such run; an absent comparison is said on its card, never an error.
    """
    page = collect(Path(run_dir), dataset=dataset)
    return write_page(page, out, options)
