"""Headless previews of mesh and point-cloud sequences: frames as RGB arrays, PNG strips, GIFs.

A small painter's-algorithm renderer on matplotlib's Agg canvas (no display, no OpenGL): vertices are projected
orthographically by a fixed camera (``elev`` / ``azim`` in degrees, ``+y`` up), faces are sorted far-to-near once per
frame with one ``argsort`` and drawn as a single 2D ``PolyCollection``, shaded by the face normal against a light
fixed to the camera (two-sided, so open meshes look right). The camera centre and the axis limits are fixed over the
whole sequence, so global motion (a walk, a jump) shows as motion across the frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

from fourd.data.formats import MeshSequence, atomic_path

__all__ = [
    "Camera",
    "render_frames",
    "render_points",
    "save_strip",
    "save_point_strip",
    "save_comparison",
    "save_gif",
    "color_by_part",
    "part_palette",
    "comparison_image",
]

_DPI = 100.0
DEFAULT_COLOR = (0.62, 0.72, 0.88)
DEFAULT_BACKGROUND = (1.0, 1.0, 1.0)

RowItem = Union[MeshSequence, np.ndarray]


# --------------------------------------------------------------------------------------------------- camera
@dataclass
class Camera:
    """Orthographic camera looking at ``center`` from direction (elev, azim); ``half`` = half the view width.

    Screen axes: ``right`` and ``up`` (world ``+y`` projects upwards whenever |elev| < 90); ``toward`` points from
    the scene to the camera, so a larger ``depth`` is nearer.
    """

    right: np.ndarray
    up: np.ndarray
    toward: np.ndarray
    center: np.ndarray
    half: float

    @classmethod
    def fit(cls, points: np.ndarray, *, elev: float = 20.0, azim: float = 30.0, margin: float = 1.08) -> "Camera":
        """Camera framing every point of ``points`` (..., 3) float (all frames of a sequence at once)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(p) == 0 or not np.isfinite(p).all():
            raise ValueError(f"Camera.fit: points must be finite and non-empty, got shape {np.shape(points)}")
        e, a = np.deg2rad(elev), np.deg2rad(azim)
        toward = np.array([np.cos(e) * np.sin(a), np.sin(e), np.cos(e) * np.cos(a)])
        world_up = np.array([0.0, 1.0, 0.0])
        right = np.cross(-toward, world_up)
        if np.linalg.norm(right) < 1e-8:  # looking straight down / up: pick +x as right
            right = np.array([1.0, 0.0, 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, -toward)
        lo, hi = p.min(axis=0), p.max(axis=0)
        center = 0.5 * (lo + hi)
        q = p - center
        extent = max(np.abs(q @ right).max(), np.abs(q @ up).max(), 1e-6)
        return cls(right=right, up=up, toward=toward, center=center, half=float(extent * margin))

    def project(self, points: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
        """points (..., 3) -> (screen xy (..., 2) in [-1, 1] inside the view, depth (...,), larger = nearer)."""
        q = np.asarray(points, dtype=np.float64) - self.center
        xy = np.stack([q @ self.right, q @ self.up], axis=-1) / self.half
        return xy, q @ self.toward


class _Canvas:
    """One Agg figure of a fixed pixel size with a single axes spanning it, limits [-1, 1]^2."""

    def __init__(self, size: Tuple[int, int], background):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        self.width, self.height = size
        self.fig = Figure(figsize=(self.width / _DPI, self.height / _DPI), dpi=_DPI, facecolor=background)
        self.canvas = FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0, 0, 1, 1))
        self.ax.set_axis_off()
        self.ax.set_facecolor(background)
        aspect = self.width / self.height
        self.ax.set_xlim(-max(aspect, 1.0), max(aspect, 1.0))
        self.ax.set_ylim(-max(1.0 / aspect, 1.0), max(1.0 / aspect, 1.0))

    def grab(self) -> np.ndarray:
        self.canvas.draw()
        rgba = np.asarray(self.canvas.buffer_rgba())
        if rgba.shape[:2] != (self.height, self.width):  # guard against rounding of figsize * dpi
            out = np.zeros((self.height, self.width, 3), dtype=np.uint8)
            h, w = min(self.height, rgba.shape[0]), min(self.width, rgba.shape[1])
            out[:h, :w] = rgba[:h, :w, :3]
            return out
        return rgba[..., :3].copy()


def _size(size) -> Tuple[int, int]:
    if np.isscalar(size):
        w = h = int(size)
    else:
        w, h = (int(s) for s in size)
    if w < 8 or h < 8:
        raise ValueError(f"size must be at least 8 pixels per side, got {size}")
    return w, h


def _rgb(color, name: str) -> np.ndarray:
    c = np.asarray(color, dtype=np.float64)
    if c.shape != (3,) or not np.isfinite(c).all():
        raise ValueError(f"{name} must be an RGB triple in [0, 1], got {color!r}")
    return np.clip(c, 0.0, 1.0)


def _vertex_colors(colors, num_v: int, name: str = "colors") -> np.ndarray:
    """None | (3,) | (N, 3) floats in [0, 1] -> (N, 3) float64."""
    if colors is None:
        return np.broadcast_to(np.asarray(DEFAULT_COLOR, dtype=np.float64), (num_v, 3))
    c = np.asarray(colors, dtype=np.float64)
    if c.shape == (3,):
        return np.broadcast_to(_rgb(c, name), (num_v, 3))
    if c.shape != (num_v, 3):
        raise ValueError(f"{name} must be (3,) or (N, 3) = ({num_v}, 3), got {c.shape}")
    return np.clip(c, 0.0, 1.0)


def _frame_indices(num_t: int, frames) -> np.ndarray:
    if frames is None:
        return np.arange(num_t)
    idx = np.asarray(frames, dtype=np.int64).reshape(-1)
    if idx.size and (idx.min() < -num_t or idx.max() >= num_t):
        raise ValueError(f"frames must index [0, {num_t}), got {idx.tolist()}")
    return idx % num_t


def _check_points(points, name: str) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim == 2 and p.shape[1] == 3:
        p = p[None]
    if p.ndim != 3 or p.shape[-1] != 3 or p.shape[1] == 0:
        raise ValueError(f"{name} must be (T, P, 3) (or (P, 3)) with P > 0, got {np.shape(points)}")
    if not np.isfinite(p).all():
        raise ValueError(f"{name} (shape {p.shape}) contain NaN or infinite values")
    return p


# ---------------------------------------------------------------------------------------------------- meshes
def render_frames(
    seq: MeshSequence,
    frames: Optional[Sequence[int]] = None,
    *,
    colors=None,
    elev: float = 20.0,
    azim: float = 30.0,
    size: Union[int, Tuple[int, int]] = 256,
    background=DEFAULT_BACKGROUND,
    ambient: float = 0.35,
    camera: Optional[Camera] = None,
) -> List[np.ndarray]:
    """Render frames of ``seq`` (vertices (T, N, 3) float32, faces (F, 3) int64) to RGB images.

    frames: indices to render (default all). colors: None, one RGB triple, or per-vertex (N, 3) floats in [0, 1]
    (e.g. :func:`color_by_part`); face colour = mean of its vertices'. size: pixels, ``s`` or ``(width, height)``.
    camera: a fixed `Camera` (default: fitted to every frame of ``seq``, so limits never change between frames).
    Returns a list of (H, W, 3) uint8 arrays.
    """
    from matplotlib.collections import PolyCollection

    if not isinstance(seq, MeshSequence):
        raise ValueError(f"render_frames: seq must be a MeshSequence, got {type(seq).__name__}")
    if len(seq.faces) == 0:
        raise ValueError(f"render_frames: seq.faces is empty, shape {seq.faces.shape}")
    w, h = _size(size)
    bg = _rgb(background, "background")
    cam = camera or Camera.fit(seq.vertices, elev=elev, azim=azim)
    face_rgb = _vertex_colors(colors, seq.num_vertices)[seq.faces].mean(axis=1)  # (F, 3)
    light = cam.toward + 0.6 * cam.up - 0.4 * cam.right  # fixed in camera space: upper left, behind the viewer
    light /= np.linalg.norm(light)

    canvas = _Canvas((w, h), bg)
    # No antialiasing and no edge strokes: aliased fills of shared edges leave no seams (measured: 0 background
    # pixels inside a shaded sphere, against thousands with antialiasing) and draw twice as fast as stroked edges.
    coll = PolyCollection(np.zeros((0, 3, 2)), closed=True, antialiased=False, linewidths=0.0, edgecolors="none")
    canvas.ax.add_collection(coll)
    images = []
    for t in _frame_indices(seq.num_frames, frames):
        xy, depth = cam.project(seq.vertices[t])  # (N, 2), (N,)
        tri = xy[seq.faces]  # (F, 3, 2)
        order = np.argsort(depth[seq.faces].mean(axis=1), kind="stable")  # far to near
        p3 = seq.vertices[t].astype(np.float64)[seq.faces]  # (F, 3, 3)
        n = np.cross(p3[:, 1] - p3[:, 0], p3[:, 2] - p3[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-20)
        shade = ambient + (1.0 - ambient) * np.abs(n @ light)  # (F,)
        rgb = np.clip(face_rgb * shade[:, None], 0.0, 1.0)[order]
        coll.set_verts(tri[order])
        coll.set_facecolor(rgb)
        images.append(canvas.grab())
    return images


def render_points(
    points,
    frames: Optional[Sequence[int]] = None,
    *,
    colors=None,
    elev: float = 20.0,
    azim: float = 30.0,
    size: Union[int, Tuple[int, int]] = 256,
    background=DEFAULT_BACKGROUND,
    point_size: float = 4.0,
    camera: Optional[Camera] = None,
) -> List[np.ndarray]:
    """Render a point-cloud sequence ``points`` (T, P, 3) float (or one cloud (P, 3)) to RGB images.

    Points are drawn far-to-near and darkened with depth. colors: None, an RGB triple, or per-point (P, 3).
    Returns a list of (H, W, 3) uint8 arrays, one per rendered frame.
    """
    p = _check_points(points, "render_points: points")
    w, h = _size(size)
    bg = _rgb(background, "background")
    cam = camera or Camera.fit(p, elev=elev, azim=azim)
    base = _vertex_colors(colors if colors is not None else (0.85, 0.35, 0.2), p.shape[1])  # (P, 3)
    canvas = _Canvas((w, h), bg)
    scat = canvas.ax.scatter([], [], s=point_size, linewidths=0, antialiased=False)
    images = []
    for t in _frame_indices(p.shape[0], frames):
        xy, depth = cam.project(p[t])  # (P, 2), (P,)
        order = np.argsort(depth, kind="stable")
        rel = (depth - depth.min()) / max(np.ptp(depth), 1e-12)  # 0 far, 1 near
        rgb = np.clip(base * (0.45 + 0.55 * rel)[:, None], 0.0, 1.0)
        scat.set_offsets(xy[order])
        scat.set_facecolor(rgb[order])
        images.append(canvas.grab())
    return images


def part_palette(count: int) -> np.ndarray:
    """``count`` distinct RGB colours (count, 3) float32: matplotlib's tab10 / tab20, then golden-ratio hues."""
    from matplotlib import colormaps
    from matplotlib.colors import hsv_to_rgb

    if count < 0:
        raise ValueError(f"part_palette: count must be >= 0, got {count}")
    if count <= 10:
        return np.asarray(colormaps["tab10"].colors[:count], dtype=np.float32).reshape(count, 3)
    tab20 = colormaps["tab20"].colors
    base = [tab20[2 * i] for i in range(10)] + [tab20[2 * i + 1] for i in range(10)]  # dark shades first
    extra = max(count - 20, 0)
    hues = (np.arange(extra) * 0.618033988749895 + 0.11) % 1.0
    more = hsv_to_rgb(np.stack([hues, np.full(extra, 0.75), np.full(extra, 0.85)], axis=-1)) if extra else []
    return np.concatenate([np.asarray(base, dtype=np.float32), np.asarray(more, dtype=np.float32).reshape(-1, 3)])[
        :count
    ]


def color_by_part(weights, *, blend: bool = False) -> np.ndarray:
    """Per-vertex colours (N, 3) float32 in [0, 1] from skinning weights ``weights`` (N, K) float.

    Each vertex takes the colour of its strongest part (argmax over K); with ``blend`` the weight-averaged colour
    instead (weights are normalised to sum 1 per vertex). Accepts numpy arrays or torch tensors.
    """
    if hasattr(weights, "detach"):
        weights = weights.detach().cpu().numpy()
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2 or w.shape[1] == 0:
        raise ValueError(f"color_by_part: weights must be (N, K) with K >= 1, got {w.shape}")
    if not np.isfinite(w).all():
        raise ValueError(f"color_by_part: weights (shape {w.shape}) contain NaN or infinite values")
    palette = part_palette(w.shape[1]).astype(np.float64)  # (K, 3)
    if blend:
        s = np.clip(w, 0.0, None)
        s = s / np.maximum(s.sum(axis=1, keepdims=True), 1e-12)
        return (s @ palette).astype(np.float32)
    return palette[np.argmax(w, axis=1)].astype(np.float32)


# ------------------------------------------------------------------------------------------ strips and GIFs
def _label_band(text: str, width: int, height: int, background, fontsize: float) -> np.ndarray:
    canvas = _Canvas((width, height), _rgb(background, "background"))
    canvas.fig.text(0.005, 0.5, text, ha="left", va="center", fontsize=fontsize, color="black")
    return canvas.grab()


def _write_png(path, image: np.ndarray) -> Path:
    import imageio.v3 as iio

    path = Path(path)
    with atomic_path(path, suffix=".png") as tmp:
        iio.imwrite(tmp, image, extension=".png")
    return path


def comparison_image(
    rows: Sequence[Tuple[Optional[str], RowItem]],
    *,
    num_frames: int = 6,
    colors: Optional[Sequence] = None,
    elev: float = 20.0,
    azim: float = 30.0,
    size: int = 160,
    background=DEFAULT_BACKGROUND,
    share_camera: bool = False,
    label_height: int = 18,
    point_size: float = 4.0,
) -> np.ndarray:
    """The grid image of :func:`save_comparison`: (H, W, 3) uint8.

    H = sum over rows of (size + label_height if the row has a label else size); W = num_frames * size.
    """
    if num_frames < 1:
        raise ValueError(f"num_frames must be >= 1, got {num_frames}")
    if not rows:
        raise ValueError("no rows to draw")
    if colors is not None and len(colors) != len(rows):
        raise ValueError(f"colors must give one entry per row ({len(rows)}), got {len(colors)}")
    items = []
    for i, (label, item) in enumerate(rows):
        if isinstance(item, MeshSequence):
            items.append((label, item, item.num_frames))
        else:
            p = _check_points(item, f"rows[{i}] points")
            items.append((label, p, p.shape[0]))
    shared = None
    if share_camera:
        every = np.concatenate(
            [(it.vertices if isinstance(it, MeshSequence) else it).reshape(-1, 3) for _, it, _ in items]
        )
        shared = Camera.fit(every, elev=elev, azim=azim)
    width = num_frames * size
    bg_u8 = (np.asarray(_rgb(background, "background")) * 255).round().astype(np.uint8)
    blocks = []
    for i, (label, item, num_t) in enumerate(items):
        cols = np.unique(np.linspace(0, num_t - 1, min(num_frames, num_t)).round().astype(np.int64))
        c = None if colors is None else colors[i]
        kw = dict(elev=elev, azim=azim, size=size, background=background, camera=shared)
        if isinstance(item, MeshSequence):
            imgs = render_frames(item, cols, colors=c, **kw)
        else:
            imgs = render_points(item, cols, colors=c, point_size=point_size, **kw)
        row = np.empty((size, width, 3), dtype=np.uint8)
        row[:] = bg_u8
        row[:, : len(imgs) * size] = np.concatenate(imgs, axis=1)
        if label:
            blocks.append(_label_band(str(label), width, label_height, background, fontsize=0.5 * label_height))
        blocks.append(row)
    return np.concatenate(blocks, axis=0)


def save_comparison(path, rows: Sequence[Tuple[Optional[str], RowItem]], **kwargs) -> Path:
    """PNG grid, one row per ``(label, item)``: item a `MeshSequence` or points (T, P, 3) float (e.g. a condition
    or completion input beside the generated meshes). Columns are ``num_frames`` frames evenly spaced over each
    row's own T (fewer when T is smaller; the rest stays background). A row with a label gets a text band above.
    Keyword options as :func:`comparison_image` (``share_camera=True`` gives all rows one camera and scale).
    """
    return _write_png(path, comparison_image(rows, **kwargs))


def save_strip(
    path,
    sequences: Union[MeshSequence, Sequence[MeshSequence]],
    *,
    num_frames: int = 6,
    titles: Optional[Sequence[str]] = None,
    colors: Optional[Sequence] = None,
    points: Optional[Sequence] = None,
    point_titles: Optional[Sequence[str]] = None,
    **kwargs,
) -> Path:
    """PNG grid: one row per sequence (``num_frames`` evenly spaced columns), then one row per point sequence in
    ``points`` (each (T, P, 3) float). titles / point_titles: one label per row (text band above it).
    colors: one entry per mesh row (None, RGB triple, or per-vertex (N, 3)). Other keywords: :func:`comparison_image`.
    """
    seqs = [sequences] if isinstance(sequences, MeshSequence) else list(sequences)
    pts = [] if points is None else ([points] if isinstance(points, np.ndarray) and points.ndim == 3 else list(points))
    for name, labels, count in (("titles", titles, len(seqs)), ("point_titles", point_titles, len(pts))):
        if labels is not None and len(labels) != count:
            raise ValueError(f"save_strip: {name} must have {count} entries, got {len(labels)}")
    rows = [(None if titles is None else titles[i], s) for i, s in enumerate(seqs)]
    rows += [(None if point_titles is None else point_titles[i], p) for i, p in enumerate(pts)]
    if colors is not None:
        if len(colors) != len(seqs):
            raise ValueError(f"save_strip: colors must have {len(seqs)} entries (one per sequence), got {len(colors)}")
        colors = list(colors) + [None] * len(pts)
    return save_comparison(path, rows, num_frames=num_frames, colors=colors, **kwargs)


def save_point_strip(path, points, *, num_frames: int = 6, title: Optional[str] = None, **kwargs) -> Path:
    """PNG strip of one point-cloud sequence ``points`` (T, P, 3) float; keywords as :func:`comparison_image`."""
    return save_comparison(path, [(title, _check_points(points, "save_point_strip: points"))],
                           num_frames=num_frames, **kwargs)


def save_gif(
    path,
    seq: Union[MeshSequence, np.ndarray],
    *,
    fps: float = 10.0,
    loop: int = 0,
    **kwargs,
) -> Path:
    """Animated GIF of every frame of ``seq`` (a `MeshSequence`, or points (T, P, 3) float) at ``fps``.

    loop: GIF loop count (0 = forever). Other keywords go to :func:`render_frames` / :func:`render_points`.
    """
    import imageio.v3 as iio

    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"save_gif: fps must be positive, got {fps}")
    if isinstance(seq, MeshSequence):
        images = render_frames(seq, **kwargs)
    else:
        images = render_points(seq, **kwargs)
    path = Path(path)
    with atomic_path(path, suffix=".gif") as tmp:
        iio.imwrite(tmp, np.stack(images), extension=".gif", duration=1000.0 / fps, loop=loop)
    return path
