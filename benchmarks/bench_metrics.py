"""`generation_metrics` per frame pair against a plain scipy kd-tree loop, side by side in one run, idle and with a
second job on the machine.

The baseline is the simplest exact method: for each frame pair, build a `scipy.spatial.cKDTree` on both clouds and
query both ways (float64, ``workers`` = the thread count). It is timed on ``--baseline-pairs`` frame pairs before
and again after each `generation_metrics` run (their mean is used, so load drift hits both sides).
`generation_metrics` runs end to end on S vs S sequences (S*S + 2 * S(S-1)/2 sequence pairs of T frame pairs each,
preparation included) in a fresh Python process, so its time includes numba's start and the load of its compiled
kernels from the on-disk cache; a second call in that process gives the warm time. What a first run ever (an
empty cache) pays to compile is measured once, in its own process with an empty ``NUMBA_CACHE_DIR``.

``--second-job`` repeats everything while another process multiplies matrices on every CPU (a training job's
load), and prints how much each side slowed down.

Clouds: ``surface``, points on randomly stretched, moving ellipsoids (different shapes, so nearest neighbours are
far: the hard case), and ``gaussian``, N(0, 1) points in every frame.

    python benchmarks/bench_metrics.py [--sizes 16 64] [--frames 16] [--points 2048] [--clouds surface gaussian]
        [--threads N] [--second-job] [--baseline-pairs 128]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import figure, machine  # noqa: E402  (benchmarks/ is the script folder)

CLOUDS = ("surface", "gaussian")


def make_sequences(count: int, frames: int, points: int, seed: int, cloud: str = "surface") -> torch.Tensor:
    """(count, frames, points, 3) float32 point-cloud sequences of one kind (``CLOUDS``)."""
    g = torch.Generator().manual_seed(seed)
    if cloud == "gaussian":
        return torch.randn(count, frames, points, 3, generator=g)
    if cloud != "surface":
        raise ValueError(f"cloud must be one of {CLOUDS}, got {cloud!r}")
    d = torch.randn(count, frames, points, 3, generator=g)
    d = d / d.norm(dim=-1, keepdim=True)  # unit sphere
    axes = 0.2 + 0.3 * torch.rand(count, 1, 1, 3, generator=g)
    motion = 0.05 * torch.randn(count, frames, 1, 3, generator=g).cumsum(dim=1)
    return d * axes + motion


def kdtree_loop(x: np.ndarray, y: np.ndarray, workers: int) -> np.ndarray:
    """x (M, P, 3), y (M, Q, 3) float64 -> (M,) CD, one pair at a time: build both trees, query both ways."""
    from scipy.spatial import cKDTree

    return np.array([(cKDTree(b).query(a, workers=workers)[0] ** 2).mean()
                     + (cKDTree(a).query(b, workers=workers)[0] ** 2).mean() for a, b in zip(x, y)])


def frame_pairs(sequences: int, frames: int) -> int:
    return (sequences * sequences + 2 * (sequences * (sequences - 1) // 2)) * frames


# ------------------------------------------------------------------------------------------------ child process


def child(spec: str) -> None:
    """``S,T,P,cloud,threads,warm``: time generation_metrics in this fresh process, print one JSON line."""
    S, T, P, cloud, threads, warm = spec.split(",")
    S, T, P, threads, warm = int(S), int(T), int(P), int(threads), warm == "1"
    torch.set_num_threads(threads)
    from fourd.eval.metrics import generation_metrics

    samples = make_sequences(S, T, P, 0, cloud)
    refs = make_sequences(S, T, P, 1, cloud)
    out = {}
    for key in ("first", "warm") if warm else ("first",):
        t0 = time.perf_counter()
        generation_metrics(samples, refs, normalization="none", progress=False, device="cpu", backend="kdtree")
        out[key] = time.perf_counter() - t0
    print("RESULT " + json.dumps(out), flush=True)


def run_child(spec: str, env=None) -> dict:
    proc = subprocess.run([sys.executable, __file__, "--child", spec], capture_output=True, text=True,
                          env=env, check=False)
    lines = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
    if proc.returncode or not lines:
        raise SystemExit(f"bench_metrics: the timed child process failed ({spec}):\n{proc.stdout}\n{proc.stderr}")
    return json.loads(lines[-1][len("RESULT "):])


# ------------------------------------------------------------------------------------------------ second job

SECOND_JOB = """
import torch, time
torch.set_num_threads({threads})
a = torch.randn(1024, 1024); b = torch.randn(1024, 1024)
while True:
    a @ b
"""


class SecondJob:
    """A background process multiplying matrices on ``threads`` threads, for the length of a ``with`` block."""

    def __init__(self, threads: int):
        self.threads = threads
        self.proc = None

    def __enter__(self):
        self.proc = subprocess.Popen([sys.executable, "-c", SECOND_JOB.format(threads=self.threads)])
        time.sleep(2.0)  # let it start and spin up its threads
        return self

    def __exit__(self, *exc):
        self.proc.terminate()
        self.proc.wait(timeout=30)


# ------------------------------------------------------------------------------------------------ main


def measure(args, S: int, cloud: str, label: str) -> dict:
    T, P, threads = args.frames, args.points, args.threads
    samples = make_sequences(S, T, P, 0, cloud)
    refs = make_sequences(S, T, P, 1, cloud)
    m = min(args.baseline_pairs, S * T)
    bx = samples.reshape(-1, P, 3)[:m].double().numpy()
    by = refs.reshape(-1, P, 3)[:m].double().numpy()
    kdtree_loop(bx[:2], by[:2], threads)  # scipy's import and first call
    t0 = time.perf_counter()
    kdtree_loop(bx, by, threads)
    before = (time.perf_counter() - t0) / m
    ours = run_child(f"{S},{T},{P},{cloud},{threads},{int(not args.no_warm)}")
    t0 = time.perf_counter()
    kdtree_loop(bx, by, threads)
    after = (time.perf_counter() - t0) / m
    base = 0.5 * (before + after)
    n_fp = frame_pairs(S, T)
    first = ours["first"] / n_fp
    what = f"{S} x {S} sequences x {T} frames x {P} {cloud} points, {label}"
    figure(f"scipy kd-tree loop [{what}]", base * 1e3, "ms per frame pair",
           f"before {before * 1e3:.3f}, after {after * 1e3:.3f}, {m} frame pairs each, workers={threads}")
    figure(f"generation_metrics, fresh process [{what}]", first * 1e3, "ms per frame pair",
           f"{ours['first']:.2f} s for {n_fp} frame pairs, numba start and cache load included")
    figure(f"RATIO loop / generation_metrics, fresh process [{what}]", base / first, "x", "aim: >= 20x")
    row = {"base": base, "first": first}
    if "warm" in ours:
        warm = ours["warm"] / n_fp
        figure(f"generation_metrics, second call [{what}]", warm * 1e3, "ms per frame pair")
        figure(f"RATIO loop / generation_metrics, second call [{what}]", base / warm, "x")
        row["warm"] = warm
    return row


def exactness(args, cloud: str) -> None:
    from fourd.eval.metrics import pairwise_chamfer

    k, P = 32, args.points
    a = make_sequences(k, 1, P, 0, cloud)
    b = make_sequences(k, 1, P, 1, cloud)
    ref = kdtree_loop(a[:, 0].double().numpy(), b[:, 0].double().numpy(), args.threads)
    got = pairwise_chamfer(a, b, progress=False, device="cpu", backend="kdtree").diagonal().numpy()
    figure(f"max relative difference to the kd-tree loop [{k} frame pairs, {P} {cloud} points, float32 input]",
           float(np.max(np.abs(got - ref) / ref)), digits=2)


def compile_cost(args) -> None:
    """Seconds of a tiny generation_metrics call in a fresh process: with an empty numba cache, then warm."""
    spec = f"2,2,64,surface,{args.threads},0"
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        cold = run_child(spec, env)["first"]
        warm = run_child(spec, env)["first"]
    figure("numba compile, first run ever (empty cache)", cold, "s", "a tiny generation_metrics call in a fresh "
           "process; paid once per install, cached on disk (cache=True)")
    figure("numba start + cache load, every fresh process", warm, "s", "the same call with the cache filled")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[16, 64], help="S = R sequences per set")
    ap.add_argument("--frames", type=int, default=16)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--clouds", nargs="+", default=list(CLOUDS), choices=CLOUDS)
    ap.add_argument("--baseline-pairs", type=int, default=128, help="frame pairs the kd-tree loop is timed on")
    ap.add_argument("--threads", type=int, default=torch.get_num_threads(),
                    help="generation_metrics' threads and the loop's query workers (default: torch's)")
    ap.add_argument("--second-job", action="store_true", help="also measure beside a matmul job on every CPU")
    ap.add_argument("--no-warm", action="store_true", help="skip the second, warm generation_metrics call")
    ap.add_argument("--no-compile-cost", action="store_true", help="skip the empty-cache compile measurement")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        return child(args.child)
    torch.set_num_threads(args.threads)
    print(f"machine: {machine()}", flush=True)
    run_child(f"2,2,64,surface,{args.threads},0")  # fills the on-disk cache if this install never ran
    if not args.no_compile_cost:
        compile_cost(args)
    for cloud in args.clouds:
        exactness(args, cloud)
    conditions = [("idle", None)] + ([("beside a second job", os.cpu_count())] if args.second_job else [])
    rows = {}
    for label, job_threads in conditions:
        if job_threads:
            with SecondJob(job_threads):
                rows[label] = {(c, S): measure(args, S, c, label) for c in args.clouds for S in args.sizes}
        else:
            rows[label] = {(c, S): measure(args, S, c, label) for c in args.clouds for S in args.sizes}
    if args.second_job:
        idle, loaded = rows["idle"], rows["beside a second job"]
        for key in idle:
            cloud, S = key
            what = f"{S} x {S} sequences, {cloud} points"
            figure(f"slowdown beside a second job, scipy kd-tree loop [{what}]",
                   loaded[key]["base"] / idle[key]["base"], "x")
            figure(f"slowdown beside a second job, generation_metrics fresh process [{what}]",
                   loaded[key]["first"] / idle[key]["first"], "x", "aim: no more than the loop's")


if __name__ == "__main__":
    main()
