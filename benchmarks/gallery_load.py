"""How fast a run's gallery page opens and plays in headless Chromium (prints; not a test).

    python benchmarks/gallery_load.py [--samples 64] [--subdiv 5] [--frames 16] [--repeats 5] [--out DIR]

Writes a command=sample run folder of ``--samples`` conditional samples (each an animated GLB of an icosphere of
``--subdiv`` subdivisions, 10,242 vertices at 5, the size of a quickstart sample at resolution 96, with its
condition points, PNG strip and samples.jsonl, through command=sample's own writers), then its gallery, and opens it
``--repeats`` times in headless Chromium (software WebGL, SwiftShader, as the test runs it). Prints, one line each:
the machine, the page's size, the load time (navigation start to every model on the first screen drawn), the frame
rate and longest frame gap while it plays, and the time to load each further screen when scrolled through.
``--out`` keeps the run folder (it is reused when it holds the same settings).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fourd.data.formats import MeshSequence  # noqa: E402
from fourd.gallery import write_gallery  # noqa: E402
from fourd.gallery.browser import Chromium, find_chromium  # noqa: E402
from fourd.gallery.page import ASSETS  # noqa: E402
from fourd.pipeline.commands import write_jsonl  # noqa: E402
from fourd.pipeline.commands.sample import write_item  # noqa: E402


def machine() -> str:
    model, flags = platform.processor() or "?", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    shown = [f for f in ("avx2", "avx512f", "avx512_bf16", "amx_tile", "fma") if f in flags]
    return f"{model}, {os.cpu_count()} logical CPUs, flags {' '.join(shown) or '-'}"


def moving(kind: int, subdiv: int, frames: int) -> MeshSequence:
    mesh = trimesh.creation.icosphere(subdivisions=subdiv, radius=0.3)
    v0 = np.asarray(mesh.vertices) * np.array([1.0, 0.7 + 0.15 * kind, 0.9])
    t = np.linspace(0, 1, frames)[:, None, None]
    a = 1.5 * t[..., 0]
    rot = np.stack([np.cos(a), np.zeros_like(a), np.sin(a)], -1)  # (T, 1, 3): x axis turned about y
    bend = 0.15 * np.sin(6 * t + v0[None, :, 1:2] * 8)
    verts = v0[None] + bend * rot + t * np.array([0.4, 0.05 * kind, 0.0])
    return MeshSequence(verts.astype(np.float32), mesh.faces)


def build_run(out: Path, samples: int, subdiv: int, frames: int) -> None:
    settings = {"samples": samples, "subdiv": subdiv, "frames": frames}
    stamp = out / "bench_settings.json"
    if stamp.is_file() and json.loads(stamp.read_text()) == settings:
        return
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    c = SimpleNamespace(subdir="samples", formats=["glb", "npz"], fps=10, preview_frames=6, preview_size=160)
    made, records = {}, []
    for i in range(samples):
        name, kind = f"sample_{i:03d}", i % 3
        seq = moving(kind, subdiv, frames)
        cond = seq.vertices[0][np.random.default_rng(kind).choice(seq.num_vertices, min(2048, seq.num_vertices), replace=False)]
        if kind not in made:  # three distinct sequences, written once; the other samples are copies of their files
            files = write_item(out, name, seq, [(name, seq), ("condition", cond[None].repeat(6, 0))], c)
            made[kind] = (name, files)
        else:
            first, src = made[kind]
            files = {key: str(Path(str(path).replace(first, name))) for key, path in src.items()}
            for key, path in src.items():
                shutil.copyfile(path, files[key])
        latent = out / "samples" / f"{name}_latent.npz"
        np.savez(latent, condition=cond)
        records.append({
            "name": name, "status": "complete", "condition": f"condition_{kind}", "extract_seconds": 0.0,
            "total_seconds": 0.0, "error": None, "files": files, "num_vertices": seq.num_vertices,
            "num_faces": int(len(seq.faces)), "num_frames": frames, "latent_file": str(latent)})
    write_jsonl(out / "samples.jsonl", records)
    stamp.write_text(json.dumps(settings))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--subdiv", type=int, default=5)
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--width", type=int, default=1280)
    ap.add_argument("--height", type=int, default=900)
    ap.add_argument("--play-seconds", type=float, default=3.0)
    ap.add_argument("--out", default=None, help="keep the run folder here (default: a temporary folder)")
    args = ap.parse_args()
    if find_chromium() is None:
        sys.exit("no Chromium at /usr/bin/chromium (Debian: apt-get install -y chromium)")
    tmp = None if args.out else tempfile.mkdtemp(prefix="fourd-gallery-bench-")
    run = Path(args.out or tmp)
    try:
        build_run(run, args.samples, args.subdiv, args.frames)
        t0 = time.perf_counter()
        index = write_gallery(run)
        write_s = time.perf_counter() - t0
        models = sorted((run / "gallery" / "models").glob("*.js"))
        model_mb = sum(p.stat().st_size for p in models) / 1e6
        viewer_kb = sum(p.stat().st_size for p in ASSETS.values()) / 1e3
        print(f"machine: {machine()}")
        with Chromium() as browser:
            print(f"browser: {browser.version}, headless, WebGL on SwiftShader (software)")
            print(f"page: {args.samples} samples x ({args.frames} frames, {moving(0, args.subdiv, 1).num_vertices} "
                  f"vertices) + condition points: {len(models)} models, {model_mb:.1f} MB of model scripts "
                  f"({model_mb / max(len(models), 1) * 1e3:.0f} kB each), viewer + page scripts {viewer_kb:.0f} kB; "
                  f"gallery written in {write_s:.1f} s")
            drawn, settled, first = [], [], None
            for _ in range(args.repeats):
                with browser.open(index.as_uri(), width=args.width, height=args.height) as page:
                    state = page.evaluate("fourdGallery.settled(60000).then(s => (s.t = performance.now(), s))",
                                          timeout=90)
                    assert not state["errors"] and not state["notLoaded"] and not page.errors, (state, page.errors)
                    drawn.append(max(v["times"]["drawn"] for v in state["screen"]))
                    settled.append(state["t"])
                    first = state
            print(f"load, navigation start to the first screen's {first['loadedOnScreen']} models drawn: median "
                  f"{statistics.median(drawn):.0f} ms (min {min(drawn):.0f}, max {max(drawn):.0f}; {len(drawn)} loads); "
                  f"to settled() (two more frames): median {statistics.median(settled):.0f} ms")
            with browser.open(index.as_uri(), width=args.width, height=args.height) as page:
                page.evaluate("fourdGallery.settled(60000)", timeout=90)
                page.evaluate("document.getElementById('card-0').scrollIntoView()", await_promise=False)
                page.evaluate("fourdGallery.settled(60000)", timeout=90)
                page.evaluate("fourdGallery.resetFrameGap()", await_promise=False)
                f0 = page.evaluate("fourdGallery.status().frames", await_promise=False)
                time.sleep(args.play_seconds)
                s = page.evaluate("fourdGallery.status()", await_promise=False)
                print(f"playing {s['onScreen']} views: {(s['frames'] - f0) / args.play_seconds:.1f} frames/s, longest "
                      f"frame gap {s['maxFrameGapMs']:.0f} ms")
                times, gaps, screens = [], [], 0
                height = page.evaluate("document.body.scrollHeight", await_promise=False)
                y = page.evaluate("window.scrollY", await_promise=False)
                while y + args.height < height:
                    y += args.height
                    page.evaluate("fourdGallery.resetFrameGap()", await_promise=False)
                    t = page.evaluate(f"(() => {{ const t0 = performance.now(); window.scrollTo(0, {y}); return "
                                      f"fourdGallery.settled(60000).then(s => [performance.now() - t0, s]) }})()",
                                      timeout=90)
                    times.append(t[0])
                    gaps.append(t[1]["maxFrameGapMs"])
                    screens += 1
                    assert not t[1]["errors"] and not t[1]["notLoaded"], t[1]
                s = page.evaluate("fourdGallery.status()", await_promise=False)
                print(f"scrolled through {screens} screens: each loaded and drawn in median "
                      f"{statistics.median(times):.0f} ms (max {max(times):.0f}), longest frame gap {max(gaps):.0f} ms; "
                      f"{s['loaded']} of {s['views']} models loaded at the end (live_models cap), "
                      f"console errors {len(page.errors)}")
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
