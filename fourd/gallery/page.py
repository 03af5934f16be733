"""Writing a run's gallery: ``index.html`` beside the run's files, and ``gallery/`` with the viewer and the models.

Layout written into the run folder (``out``)::

    index.html                the page (static HTML: every card, table and config is readable without JavaScript)
    gallery/three.min.js      the vendored viewer (three.js, see viewer/README.md), gallery.js, gallery.css
    gallery/models/<id>.js    one classic script per model: fourdGallery.register(id, kind, base64, meta)
    gallery/strips/<id>.png   frame strips the gallery rendered where the run had none

Chromium refuses fetch() and module scripts on file:// pages, so each model is a script the page inserts when its
card nears the screen. ``gallery/`` is built beside the old one and swapped in, and index.html is written
atomically, so an interrupted build leaves the previous gallery whole.
"""

from __future__ import annotations

import base64
import html
import json
import logging
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional
from urllib.parse import quote

import numpy as np

from fourd.data.formats import atomic_path, current_umask
from fourd.gallery.cards import ROLES, Card, RunPage, View

log = logging.getLogger(__name__)

PACKAGE = Path(__file__).resolve().parent
ASSETS = {"three.min.js": PACKAGE / "viewer" / "three.min.js", "THREE-LICENSE": PACKAGE / "viewer" / "LICENSE",
          "gallery.js": PACKAGE / "static" / "gallery.js", "gallery.css": PACKAGE / "static" / "gallery.css"}
FOLDER = "gallery"


@dataclass
class GalleryOptions:
    """The page's settings (``conf/command/gallery.yaml`` documents each)."""

    strip_frames: int = 6
    strip_size: int = 160
    fps: float = 10.0
    live_models: int = 48
    parallel_loads: int = 2
    preload_margin: int = 600
    point_size: float = 0.015
    fov: float = 35.0
    camera_direction: List[float] = field(default_factory=lambda: [1.0, 0.55, 1.6])
    margin: float = 1.15
    max_pixel_ratio: float = 2.0
    antialias: Any = "auto"
    colors: Dict[str, str] = field(default_factory=lambda: {
        "default": "#9fb3d9", "sample": "#8fb0e0", "result": "#8fb0e0", "train": "#e0a86f", "condition": "#3f9c5a",
        "truth": "#b9b9b9", "input": "#3f9c5a", "motion": "#b59ad6", "shape": "#d8c08f"})

    def check(self) -> None:
        for key in ("strip_frames", "strip_size", "live_models", "parallel_loads"):
            if not isinstance(getattr(self, key), int) or getattr(self, key) < 1:
                raise ValueError(f"gallery option {key} must be an integer >= 1, got {getattr(self, key)!r}")
        for key in ("fps", "point_size", "fov", "margin", "max_pixel_ratio"):
            if not (float(getattr(self, key)) > 0):
                raise ValueError(f"gallery option {key} must be > 0, got {getattr(self, key)!r}")
        if not 1 <= self.fov < 180:
            raise ValueError(f"gallery option fov must be in [1, 180) degrees, got {self.fov}")
        if self.preload_margin < 0:
            raise ValueError(f"gallery option preload_margin must be >= 0 pixels, got {self.preload_margin}")
        if len(self.camera_direction) != 3 or not any(float(x) for x in self.camera_direction):
            raise ValueError(f"gallery option camera_direction must be a non-zero [x, y, z], got {self.camera_direction}")
        if self.antialias not in (True, False, "auto"):
            raise ValueError(f"gallery option antialias must be true, false or auto, got {self.antialias!r}")
        missing = sorted(set(ROLES) - set(self.colors))
        if missing:
            raise ValueError(f"gallery option colors: no colour for the view role(s) {missing}")


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return {True: "yes", False: "no", None: "-"}[value]
    if isinstance(value, (float, np.floating)):
        return f"{float(value):.4g}"
    return str(value)


def _href(path: Path, out: Path) -> str:
    return quote(Path(os.path.relpath(path, out)).as_posix())


def _e(text: Any) -> str:
    return html.escape(str(text), quote=True)


class _Writer:
    """Writes one page's models and strips into the staging folder and renders the HTML."""

    def __init__(self, page: RunPage, out: Path, stage: Path, opts: GalleryOptions):
        self.page, self.out, self.stage, self.opts = page, out, stage, opts
        self.models: Dict[str, str] = {}
        self.model_bytes = 0
        self.strips = 0

    # ------------------------------------------------------------------------------------------- payloads
    def payload(self, view: View) -> str:
        from fourd.io.gltf import write_animated_glb

        model_id = f"m{len(self.models):04d}"
        m = view.model
        if m.points is not None:
            kind, data = "points", m.points.astype("<f4").tobytes()
            meta = {"frames": int(m.points.shape[0]), "count": int(m.points.shape[1]), "fps": float(self.opts.fps)}
        else:
            kind, meta = "glb", {}
            if m.glb is not None:
                data = Path(m.glb).read_bytes()
            else:
                tmp = self.stage / f"{model_id}.glb"
                write_animated_glb(tmp, m.sequence, fps=float(self.opts.fps), name=view.label[:60])
                data = tmp.read_bytes()
                tmp.unlink()
        script = (f"fourdGallery.register({json.dumps(model_id)},{json.dumps(kind)},"
                  f"\"{base64.b64encode(data).decode('ascii')}\",{json.dumps(meta)});\n")
        (self.stage / "models" / f"{model_id}.js").write_text(script)
        self.model_bytes += len(script)
        self.models[model_id] = f"{FOLDER}/models/{model_id}.js"
        return model_id

    def strip(self, card: Card) -> Optional[str]:
        if card.strip is not None and card.strip.is_file():
            return _href(card.strip, self.out)
        if card.strip_rows is None:
            return None
        from fourd.io.preview import save_comparison

        rows = card.strip_rows()
        if not rows:
            return None
        name = f"s{self.strips:04d}.png"
        self.strips += 1
        save_comparison(self.stage / "strips" / name, rows, num_frames=self.opts.strip_frames,
                        size=self.opts.strip_size)
        return f"{FOLDER}/strips/{name}"

    # ------------------------------------------------------------------------------------------- html
    def view_html(self, view: View) -> str:
        if view.model is None:
            return (f'<figure class="fd-view" data-state="missing" data-role="{view.role}"><div class="fd-stage">'
                    f'<div class="fd-status">{_e(view.missing)}</div></div><figcaption>{_e(view.label)}</figcaption>'
                    f'</figure>')
        model_id = self.payload(view)
        return (f'<figure class="fd-view" data-model="{model_id}" data-role="{view.role}"><div class="fd-stage">'
                f'<div class="fd-status"></div></div><figcaption>{_e(view.label)}</figcaption></figure>')

    def card_html(self, card: Card, n: int) -> str:
        views = "".join(self.view_html(v) for v in card.views)
        parts = [f'<article class="fd-card{" fd-failed" if card.failed else ""}" id="card-{n}">',
                 f"<h3>{_e(card.title)}</h3>", '<div class="fd-body">', f'<div class="fd-views">{views}</div>',
                 '<div class="fd-side">']
        if card.metrics:
            rows = "".join(f'<tr><th>{_e(k)}</th><td class="fd-num">{_e(_fmt(v))}</td></tr>'
                           for k, v in card.metrics.items())
            parts.append(f'<table class="fd-metrics">{rows}</table>')
        if card.files:
            links = " ".join(f'<a href="{_href(p, self.out)}">{_e(k)}</a>' for k, p in card.files.items())
            parts.append(f'<p class="fd-files">files: {links}</p>')
        parts.append("</div></div>")
        strip = self.strip(card)
        if strip:
            parts.append(f'<img class="fd-strip" loading="lazy" src="{strip}" alt="frame strip of {_e(card.title)}">')
        else:
            parts.append('<p class="fd-dim">no frame strip (the sequence is not readable)</p>')
        parts.append("</article>")
        return "".join(parts)

    def run_html(self) -> str:
        p = self.page
        out = ['<section id="run"><h2>The run</h2>']
        for title, header, rows in p.tables:
            body = "".join("<tr>" + "".join(f'<td class="{"fd-num" if isinstance(c, (int, float)) else ""}">'
                                            f"{_e(_fmt(c))}</td>" for c in row) + "</tr>" for row in rows)
            out.append(f"<h3>{_e(title)}</h3><table><tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) +
                       f"</tr>{body}</table>")
        if p.summary is not None:
            out.append("<details><summary>summary.json</summary><pre>" +
                       _e(json.dumps(p.summary, indent=1, default=str)) + "</pre></details>")
        else:
            out.append('<p class="fd-dim">No summary.json in this run folder.</p>')
        for name, text in p.configs:
            out.append(f"<details><summary>{_e(name)}</summary><pre>{_e(text)}</pre></details>")
        out.append("</section>")
        return "".join(out)

    def tensorboard_html(self) -> str:
        p = self.page
        if p.tensorboard is None:
            return '<span class="fd-dim">No TensorBoard event files in this run folder.</span>'
        return "TensorBoard: <code>tensorboard --logdir " + _e(_shell_quote(str(p.tensorboard.resolve()))) + "</code>"

    def html(self) -> str:
        p = self.page
        sections, nav, n = [], [], 0
        for k, sec in enumerate(p.sections):
            cards = []
            for card in sec.cards:
                cards.append(self.card_html(card, n))
                n += 1
            empty = "" if sec.cards else '<p class="fd-dim">Nothing of this kind in the run folder.</p>'
            sections.append(f'<section id="sec-{k}"><h2>{_e(sec.title)} ({len(sec.cards)})</h2>'
                            f'<p class="fd-dim">{_e(sec.intro)}</p>{empty}{"".join(cards)}</section>')
            nav.append(f'<a href="#sec-{k}">{_e(sec.title)}</a>')
        o = self.opts
        config = {"models": self.models, "liveModels": o.live_models, "parallelLoads": o.parallel_loads,
                  "preloadMargin": o.preload_margin, "antialias": o.antialias,
                  "pointSize": o.point_size, "fov": o.fov, "cameraDirection": [float(x) for x in o.camera_direction],
                  "margin": o.margin, "maxPixelRatio": o.max_pixel_ratio, "colors": dict(o.colors)}
        title = f"fourd {p.kind}: {p.run_dir.name}"
        return "\n".join([
            "<!doctype html>", '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>{_e(title)}</title>", f'<link rel="stylesheet" href="{FOLDER}/gallery.css">', "</head><body>",
            f"<header><h1>{_e(title)}</h1>",
            '<div class="fd-bar"><button id="fd-play" type="button">Pause</button><span class="fd-dim">Drag a view to '
            "turn its card's views; click it, then scroll to zoom; double-click to reset; space pauses.</span></div>",
            '<div id="fd-banner" hidden></div>',
            f'<p>{_e(p.kind)} run folder <code>{_e(p.run_dir.resolve())}</code>. {self.tensorboard_html()}</p>',
            f'<nav>{"".join(nav)}<a href="#run">The run: summary, config</a></nav></header>',
            f"<main>{''.join(sections)}{self.run_html()}</main>",
            f'<script type="application/json" id="fd-config">{_json_for_script(config)}</script>',
            f'<script src="{FOLDER}/three.min.js"></script>', f'<script src="{FOLDER}/gallery.js"></script>',
            "</body></html>", ""])


def _shell_quote(text: str) -> str:
    import shlex

    return shlex.quote(text)


def _json_for_script(value) -> str:
    """JSON that is safe inside a <script> element (no '</' sequence can close it)."""
    return json.dumps(value).replace("</", "<\\/")


def write_page(page: RunPage, out=None, options: Optional[GalleryOptions] = None) -> Path:
    """Write ``page`` as ``<out>/index.html`` and ``<out>/gallery/`` (``out``: default the run folder); returns the
    path of index.html."""
    opts = options or GalleryOptions()
    opts.check()
    out = Path(out) if out is not None else page.run_dir
    out.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=".gallery-new-", dir=out))
    os.chmod(stage, 0o777 & ~current_umask())  # mkdtemp makes 0700; the folder gets what mkdir would give it
    try:
        (stage / "models").mkdir()
        (stage / "strips").mkdir()
        for name, src in ASSETS.items():
            shutil.copyfile(src, stage / name)
        writer = _Writer(page, out, stage, opts)
        text = writer.html()
        old = out / FOLDER
        trash = None
        if old.exists():
            trash = Path(tempfile.mkdtemp(prefix=".gallery-old-", dir=out))
            os.replace(old, trash / FOLDER)
        os.replace(stage, old)
        with atomic_path(out / "index.html", suffix=".html") as tmp:
            tmp.write_text(text)
        if trash is not None:
            shutil.rmtree(trash, ignore_errors=True)
    finally:
        if stage.exists():
            shutil.rmtree(stage, ignore_errors=True)
    log.info("gallery: %s (%d models, %.1f MB of model scripts)", out / "index.html", len(writer.models),
             writer.model_bytes / 1e6)
    return out / "index.html"
