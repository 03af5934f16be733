"""What a gallery page shows: sections of cards, each card a sequence with the views it is compared with."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from fourd.data.formats import MeshSequence

#: the roles of a view; each has its colour in the gallery options (``colors``)
ROLES = ("sample", "result", "train", "condition", "truth", "input", "motion", "shape")


@dataclass
class Model:
    """What one view plays: an existing ``.glb`` file (sent as written), a `MeshSequence` the gallery writes with
    `fourd.io.gltf.write_animated_glb`, or a point sequence ``points`` (T, P, 3) float32 drawn as points."""

    glb: Optional[Path] = None
    sequence: Optional[MeshSequence] = None
    points: Optional[np.ndarray] = None

    def __post_init__(self):
        given = [x is not None for x in (self.glb, self.sequence, self.points)]
        if sum(given) != 1:
            raise ValueError("Model: give exactly one of glb, sequence, points")
        if self.points is not None:
            p = np.asarray(self.points, dtype=np.float32)
            if p.ndim == 2:
                p = p[None]
            if p.ndim != 3 or p.shape[-1] != 3 or p.shape[0] < 1 or p.shape[1] < 1:
                raise ValueError(f"Model.points must be (T, P, 3) or (P, 3), got {np.shape(self.points)}")
            self.points = np.ascontiguousarray(p)


@dataclass
class View:
    """One 3D panel of a card: ``label`` under it, ``role`` (one of `ROLES`) for its colour, and either a ``model``
    or ``missing``, the sentence shown in its place (why the comparison is absent)."""

    label: str
    role: str
    model: Optional[Model] = None
    missing: Optional[str] = None

    def __post_init__(self):
        if self.role not in ROLES:
            raise ValueError(f"View.role must be one of {ROLES}, got {self.role!r}")
        if (self.model is None) == (self.missing is None):
            raise ValueError(f"View {self.label!r}: give a model or say why it is missing, not both or neither")


#: rows of a frame strip the gallery renders itself (`fourd.io.preview.save_comparison`): (label, MeshSequence or
#: points (T, P, 3)); made only when the page is written, so a run's meshes are read once
StripRows = Callable[[], List[Tuple[str, Any]]]


@dataclass
class Card:
    """One sequence: its views (the sequence first, then what it is compared with), its frame strip (an existing
    PNG, or rows the gallery renders), its metrics (name -> number or text) and links to its files."""

    title: str
    views: List[View]
    strip: Optional[Path] = None
    strip_rows: Optional[StripRows] = None
    metrics: Dict[str, Any] = field(default_factory=dict)
    files: Dict[str, Path] = field(default_factory=dict)
    failed: bool = False


@dataclass
class Section:
    """A titled group of cards (samples, conditional samples, retargeting ...) with a sentence or two above it."""

    title: str
    cards: List[Card]
    intro: str = ""


@dataclass
class RunPage:
    """Everything on one run's page: its kind and folder, the summary (``summary.json``), tables (title, header,
    rows), config files (name, text), the TensorBoard log folder (None when it has no event files) and sections."""

    kind: str
    run_dir: Path
    summary: Optional[dict] = None
    tables: List[Tuple[str, List[str], List[List[Any]]]] = field(default_factory=list)
    configs: List[Tuple[str, str]] = field(default_factory=list)
    tensorboard: Optional[Path] = None
    sections: List[Section] = field(default_factory=list)
