"""Driver of benchmarks/device_check.sh: the checks to run when a GPU is lent, printed as one table.

Parts (each row says ok / FAIL / SKIP and what it measured):

1. the CUDA-marked tests (``pytest -m gpu``);
2. the generation metrics per frame pair: the scipy kd-tree loop and the ``kdtree`` backend on the CPU, the
   ``matmul`` backend on the GPU (benchmarks/bench_metrics.py's data);
3. generation speed: ``benchmarks/generation_speed.py`` on the CPU (``--quick``) and on the GPU (paper sizes,
   resolutions 128 and 256, T = 16), its own printout saved beside the table;
4. ``--steps`` training steps of each stage (sdf, deformation, then diffusion on those two) at the paper's network
   sizes (conf/model defaults) in bf16-mixed on the GPU (``hardware=gpu``), on the tiny synthetic preset.

Without CUDA every GPU part prints one ``SKIP`` line saying so and the rest still runs; ``--tiny`` makes every part
seconds long (tiny networks and sizes, CPU training), for the test that runs this driver.

    python benchmarks/device_check.py [--tiny] [--steps 300] [--out DIR] [--budget 480]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # this checkout's fourd, also for the subprocesses (PYTHONPATH below)
import torch  # noqa: E402

sys.path.insert(0, str(ROOT / "benchmarks"))
from _timing import machine  # noqa: E402  (benchmarks/ is the script folder)

# tiny networks for --tiny (tests/conftest.py's TINY_* sizes)
TINY_NET = ["model.net.plane_channels=8", "model.net.plane_resolution=8", "model.net.encoder_hidden=16",
            "model.net.encoder_blocks=1", "model.net.encoder_unet=false"]
TINY = {
    "sdf": TINY_NET + ["model.net.latent_dim=16", "model.net.ae_channels=[16]", "model.net.decoder_layers=2",
                       "model.net.decoder_hidden=16"],
    "deformation": TINY_NET + ["model.net.num_parts=4", "model.net.motion.latent_dim=8",
                               "model.net.classifier_hidden=[16]"],
    "diffusion": ["model.prior.width=32",
                  "model.prior.depth=2", "model.prior.heads=2", "model.sampler.steps=4"],
}


class Table:
    def __init__(self):
        self.rows = []

    def add(self, part: str, status: str, result: str, device=None) -> None:
        """One row; its printed line ends with the machine it ran on (the table has it in the environment row)."""
        self.rows.append((part, status, result))
        print(f"[device_check] {part}: {status} {result} | {machine(device)}", flush=True)

    def skip(self, part: str, why: str) -> None:
        self.add(part, "SKIP", why)

    def render(self) -> str:
        w = [max(len(r[i]) for r in self.rows + [("part", "status", "result")]) for i in range(3)]
        line = lambda r: "| " + " | ".join(c.ljust(n) for c, n in zip(r, w)) + " |"  # noqa: E731
        return "\n".join([line(("part", "status", "result")), "|" + "|".join("-" * (n + 2) for n in w) + "|"]
                         + [line(r) for r in self.rows])


def run(cmd, log: Path, timeout: float) -> tuple:
    """(return code or 'timeout', seconds); stdout and stderr go to ``log``."""
    t0 = time.perf_counter()
    with open(log, "w") as fh:
        try:
            env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]))
            rc = subprocess.run(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, timeout=timeout,
                                env=env).returncode
        except subprocess.TimeoutExpired:
            rc = "timeout"
    return rc, time.perf_counter() - t0


def last_line(log: Path, contains: str = "") -> str:
    lines = [x.strip() for x in log.read_text(errors="replace").splitlines() if x.strip() and contains in x]
    return lines[-1][:160] if lines else ""


def gpu_tests(table: Table, out: Path, cuda: bool, timeout: float) -> None:
    if not cuda:
        return table.skip("CUDA-marked tests", "no CUDA device: pytest -m gpu not run")
    rc, dt = run([sys.executable, "-m", "pytest", "-q", "-m", "gpu", "-p", "no:cacheprovider"], out / "gpu_tests.log",
                 timeout)
    table.add("CUDA-marked tests", "ok" if rc == 0 else "FAIL", f"{last_line(out / 'gpu_tests.log')} ({dt:.0f} s)")


def time_metrics(samples, refs, device: str, backend: str) -> float:
    """Seconds of one `generation_metrics` call (raw distances, no progress bar)."""
    from fourd.eval.metrics import generation_metrics

    t0 = time.perf_counter()
    generation_metrics(samples, refs, normalization="none", progress=False, device=device, backend=backend)
    if device == "cuda":
        torch.cuda.synchronize()
    return time.perf_counter() - t0


def metrics(table: Table, cuda: bool, tiny: bool) -> None:
    from bench_metrics import frame_pairs, kdtree_loop, make_sequences

    S, T, P = (3, 2, 128) if tiny else (16, 16, 2048)
    a, b = make_sequences(S, T, P, seed=0), make_sequences(S, T, P, seed=1)
    m = min(64, S * T)
    workers = torch.get_num_threads()
    kdtree_loop(a.reshape(-1, P, 3)[:2].double().numpy(), b.reshape(-1, P, 3)[:2].double().numpy(), workers)
    t0 = time.perf_counter()
    kdtree_loop(a.reshape(-1, P, 3)[:m].double().numpy(), b.reshape(-1, P, 3)[:m].double().numpy(), workers)
    base = (time.perf_counter() - t0) / m
    time_metrics(a[:2, :1], b[:2, :1], "cpu", "kdtree")  # numba start and the cache load
    ours = time_metrics(a, b, "cpu", "kdtree") / frame_pairs(S, T)
    table.add("metrics, CPU", "ok", f"kd-tree loop {base * 1e3:.3f} ms, kdtree backend {ours * 1e3:.4f} ms per "
              f"frame pair ({base / ours:.1f}x; S={S}, T={T}, P={P})")
    if not cuda:
        return table.skip("metrics, GPU", "no CUDA device: the matmul backend on the GPU not timed")
    S2 = 4 if tiny else 64
    a, b = make_sequences(S2, T, P, seed=0), make_sequences(S2, T, P, seed=1)
    time_metrics(a[:2], b[:2], "cuda", "matmul")  # warm-up
    gpu = time_metrics(a, b, "cuda", "matmul") / frame_pairs(S2, T)
    table.add("metrics, GPU", "ok", f"matmul backend {gpu * 1e3:.4f} ms per frame pair (S={S2}, T={T}, P={P}): "
              f"{base / gpu:.1f}x the CPU kd-tree loop, {ours / gpu:.1f}x the CPU kdtree backend",
              device="cuda")


def generation_speed(table: Table, out: Path, cuda: bool, tiny: bool, timeout: float) -> None:
    script = [sys.executable, "benchmarks/generation_speed.py"]
    quick = ["--quick", "--resolutions", "32", "--frames", "4"] if tiny else ["--quick"]
    rc, dt = run(script + quick + ["--device", "cpu"], out / "generation_speed_cpu.log", timeout)
    table.add("generation speed, CPU (--quick)", "ok" if rc == 0 else f"FAIL ({rc})",
              f"{dt:.0f} s; printout in generation_speed_cpu.log")
    if not cuda:
        return table.skip("generation speed, GPU", "no CUDA device: generation_speed.py --device cuda not run")
    args = quick if tiny else ["--resolutions", "128", "256", "--frames", "16", "--dense-max", "256"]
    rc, dt = run(script + args + ["--device", "cuda"], out / "generation_speed_gpu.log", timeout)
    table.add("generation speed, GPU", "ok" if rc == 0 else f"FAIL ({rc})",
              f"{dt:.0f} s; printout in generation_speed_gpu.log")


def training(table: Table, out: Path, cuda: bool, tiny: bool, steps: int, timeout: float) -> None:
    if not cuda and not tiny:
        return table.skip("training, 3 stages", "no CUDA device: paper-size bf16-mixed training steps not run")
    data = out / "data"
    # the tiny preset's animals have 8 to 12 frames: tiny runs sample 8, paper-size runs get animals of 16 or more
    frames = (["dataset.preprocess.num_frames=8"] if tiny else
              ["+dataset.generate.overrides.min_frames=16", "+dataset.generate.overrides.max_frames=20"])
    common = ["dataset=synthetic", "dataset.generate.preset=tiny", *frames, f"dataset.data_dir={data / 'raw'}",
              f"dataset.cache_dir={data / 'cache'}", "dataset.num_workers=0", f"trainer.max_steps={steps}",
              "trainer.max_epochs=100000", "trainer.val_every_n_epochs=100000", "trainer.last_every_n_epochs=100000",
              "trainer.progress_bar=false", f"hardware={'gpu' if cuda else 'cpu'}"]
    last = {}
    for stage in ("sdf", "deformation", "diffusion"):
        run_dir = out / "runs" / stage
        extra = TINY[stage] if tiny else []
        if stage == "diffusion":
            if not last.get("sdf") or not last.get("deformation"):
                table.add("training, diffusion", "SKIP", "a stage-1 run failed; nothing to chain from")
                continue
            extra = extra + [f"model.stage1.sdf={last['sdf']}", f"model.stage1.deformation={last['deformation']}"]
        cmd = [sys.executable, "train.py", f"model={stage}", f"output_dir={out / 'runs'}", f"run_name={stage}",
               f"hydra.run.dir={run_dir}"] + common + extra
        rc, dt = run(cmd, out / f"train_{stage}.log", timeout)
        ckpt = run_dir / "checkpoints" / "last.ckpt"
        ok = rc == 0 and ckpt.is_file()
        last[stage] = str(ckpt) if ok else None
        precision = "bf16-mixed" if cuda else "cpu fp32"
        table.add(f"training, {stage}", "ok" if ok else f"FAIL ({rc})",
                  f"{steps} steps in {dt:.0f} s incl. start-up ({precision}, "
                  f"{'tiny' if tiny else 'paper'} sizes){'' if ok else '; see train_' + stage + '.log'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="seconds-long parts, CPU training (the test's mode)")
    ap.add_argument("--steps", type=int, default=300, help="training steps per stage")
    ap.add_argument("--out", default=None, help="folder of the logs and runs (default: a temporary folder)")
    ap.add_argument("--budget", type=float, default=480, help="seconds; each part gets a share as its timeout")
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="device_check_"))
    out.mkdir(parents=True, exist_ok=True)
    cuda = torch.cuda.is_available()
    table = Table()
    name = torch.cuda.get_device_name(0) if cuda else "none"
    table.add("environment", "ok", f"torch {torch.__version__}, CUDA device: {name}, {machine()}, logs in {out}")
    t0 = time.perf_counter()
    share = lambda f: max(30.0, f * args.budget)  # noqa: E731
    gpu_tests(table, out, cuda, share(0.15))
    metrics(table, cuda, args.tiny)
    generation_speed(table, out, cuda, args.tiny, share(0.3))
    training(table, out, cuda, args.tiny, 2 if args.tiny and args.steps == 300 else args.steps, share(0.12))
    print(f"\ndevice check ({time.perf_counter() - t0:.0f} s):\n" + table.render())
    (out / "device_check.md").write_text(table.render() + "\n")
    return 1 if any(r[1].startswith("FAIL") for r in table.rows) else 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    sys.exit(main())
