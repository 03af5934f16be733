"""The README's picture: what a quickstart run generated, as one animated GIF and one PNG strip in docs/.

    python docs/make_readme_picture.py                               # the newest outputs/quickstart/<time>/
    python docs/make_readme_picture.py outputs/quickstart/<time> --samples 4 --size 128

Reads the unconditional samples the quickstart exported (``samples/sample_*.npz``: vertices (T, N, 3), faces) and
writes ``docs/quickstart_samples.gif`` (every frame, the samples side by side, one camera per sample fitted to all
its frames) and ``docs/quickstart_samples.png`` (one row per sample, ``--frames`` frames evenly spaced). It draws
only what a run made: a run folder without samples is an error, never a placeholder picture.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from fourd.data.formats import MeshSequence

ROOT = Path(__file__).resolve().parents[1]


def newest_run(outputs: Path) -> Path:
    runs = sorted(p for p in (outputs / "quickstart").glob("*") if (p / "samples").is_dir())
    if not runs:
        raise FileNotFoundError(f"no quickstart run with samples under {outputs / 'quickstart'}; run the quickstart first")
    return runs[-1]


def load_samples(run: Path, count: int) -> list:
    files = sorted((run / "samples").glob("sample_*.npz"))
    if not files:
        raise FileNotFoundError(f"{run / 'samples'}: no sample_*.npz (the quickstart writes them with samples.formats: npz)")
    out = []
    for f in files[:count]:
        with np.load(f, allow_pickle=False) as data:
            out.append((f.stem, MeshSequence(data["vertices"].astype(np.float32), data["faces"].astype(np.int64))))
    return out


def make_picture(run: Path, out_dir: Path, *, count: int = 6, frames: int = 6, size: int = 128, fps: float = 8.0):
    """Write ``quickstart_samples.gif`` and ``.png`` into ``out_dir``; returns their paths."""
    import imageio.v3 as iio

    from fourd.io.preview import Camera, render_frames, save_comparison

    samples = load_samples(Path(run), count)
    out_dir.mkdir(parents=True, exist_ok=True)
    columns = [render_frames(seq, size=size, camera=Camera.fit(seq.vertices)) for _, seq in samples]
    num_t = min(len(c) for c in columns)
    tiles = np.stack([np.concatenate([c[t] for c in columns], axis=1) for t in range(num_t)])  # (T, H, W * S, 3)
    gif = out_dir / "quickstart_samples.gif"
    iio.imwrite(gif, tiles, extension=".gif", duration=1000.0 / fps, loop=0)
    png = save_comparison(out_dir / "quickstart_samples.png", [(name.replace("_", " "), seq) for name, seq in samples],
                          num_frames=frames, size=size)
    return gif, png


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", nargs="?", type=Path, default=None, help="a quickstart run folder (default: the newest)")
    ap.add_argument("--out", type=Path, default=ROOT / "docs")
    ap.add_argument("--samples", type=int, default=6)
    ap.add_argument("--frames", type=int, default=6, help="frames per row of the PNG strip")
    ap.add_argument("--size", type=int, default=128, help="pixels per picture")
    args = ap.parse_args()
    run = args.run or newest_run(ROOT / "outputs")
    for path in make_picture(run, args.out, count=args.samples, frames=args.frames, size=args.size):
        print(path)


if __name__ == "__main__":
    main()
