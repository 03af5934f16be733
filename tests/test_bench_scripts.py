"""benchmarks/: every figure is one line naming the machine (CPU model and flags); the metrics and extraction
benchmarks run at tiny sizes and check what they claim."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from conftest import load_script

ROOT = Path(__file__).resolve().parent.parent
BENCH = ROOT / "benchmarks"
#: the scripts whose figures go through benchmarks/_timing.py
SCRIPTS = ["bench_diffusion.py", "bench_extract.py", "bench_metrics.py", "bench_preprocess.py", "bench_stage1_ops.py",
           "bench_synthetic.py", "device_check.py", "generation_speed.py", "io_export_preview.py"]


@pytest.fixture()
def timing():
    module = load_script(BENCH / "_timing.py")
    module.cpu.cache_clear()
    return module


def test_cpu_names_the_model_and_the_flags_that_matter(timing, monkeypatch):
    monkeypatch.setattr(timing, "_cpuinfo", lambda: ("Test CPU 9000", {"fma", "avx2", "amx_tile", "sse4_2"}))
    assert timing.cpu().startswith("Test CPU 9000, ")
    assert timing.cpu().endswith(", AVX2 yes, AVX-512 no, avx512_bf16 no, AMX yes")


def test_figure_is_one_line_ending_with_the_machine(timing, capsys):
    line = timing.figure("chamfer [16 x 16]", 1.234567, "ms per frame pair", "workers=2")
    assert capsys.readouterr().out == line + "\n"
    assert line.startswith("chamfer [16 x 16]: 1.235 ms per frame pair (workers=2) | ")
    assert line.endswith(f"torch threads {torch.get_num_threads()}") and timing.cpu() in line
    assert timing.figure("n", 3).startswith("n: 3 | ")  # ints print as they are
    assert timing.figure("t", 36742.4, "ms").startswith("t: 36742 ms | ")  # no exponent for large floats


def test_every_benchmark_script_reports_through_the_shared_helper():
    for name in SCRIPTS:
        source = (BENCH / name).read_text()
        assert "from _timing import" in source, name
    stale = [p.name for p in BENCH.glob("*.py") if p.stem in ("metrics", "preprocess")]
    assert not stale, f"benchmarks/{stale} would shadow a package module"


def figure_lines(stdout: str) -> list:
    return [x for x in stdout.splitlines() if " | " in x and not x.startswith("machine: ")]


@pytest.mark.slow
def test_bench_metrics_runs_tiny_beside_a_second_job():
    proc = subprocess.run([sys.executable, str(BENCH / "bench_metrics.py"), "--sizes", "2", "--frames", "2",
                           "--points", "64", "--baseline-pairs", "2", "--clouds", "surface", "--second-job",
                           "--no-compile-cost", "--no-warm"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = figure_lines(proc.stdout)
    assert lines and all(x.count(" | ") == 1 and "AVX2" in x.split(" | ")[1] for x in lines)
    names = [x.split(":")[0] for x in lines]
    for cond in ("idle", "beside a second job"):
        assert f"RATIO loop / generation_metrics, fresh process [2 x 2 sequences x 2 frames x 64 surface points, " \
               f"{cond}]" in names
    assert any(n.startswith("slowdown beside a second job, generation_metrics") for n in names)
    exact = [x for x in lines if x.startswith("max relative difference to the kd-tree loop")]
    assert exact and float(exact[0].split(": ")[1].split(" |")[0]) < 1e-5


def test_bench_metrics_loop_is_the_chamfer_distance():
    bench = load_script(BENCH / "bench_metrics.py")
    a = bench.make_sequences(3, 2, 50, 0, "gaussian").reshape(-1, 50, 3).double().numpy()
    b = bench.make_sequences(3, 2, 40, 1, "surface").reshape(-1, 40, 3).double().numpy()
    d = ((a[:, :, None] - b[:, None]) ** 2).sum(-1)
    np.testing.assert_allclose(bench.kdtree_loop(a, b, 1), d.min(2).mean(1) + d.min(1).mean(1), rtol=1e-12)
    assert bench.frame_pairs(16, 16) == (256 + 240) * 16


@pytest.mark.slow
def test_bench_extract_quick_compares_both_band_tests_and_dense():
    proc = subprocess.run([sys.executable, str(BENCH / "bench_extract.py"), "--quick", "--device", "cpu"], cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    lines = figure_lines(proc.stdout)
    assert all("AVX2" in x.split(" | ")[1] for x in lines)
    text = "\n".join(lines)
    for corner in ("nearest", "farthest"):
        assert f"points evaluated, {corner}-corner test" in text
        assert f"{corner}-corner test vs dense, mesh" in text
    assert "x the fp32 floor of" in text and "field Lipschitz constant near the surface" in text
    assert "farthest vs nearest corner, mesh [tiny random SDFNet (seed 0) + sphere, 33^3]: identical" in text


def test_bench_extract_loads_an_sdf_checkpoint_and_its_items(tmp_path):
    """The checkpoint path of bench_extract builds the stored network with its weights and encodes each item's
    frame-0 vertices, as the pipeline would."""
    from fourd.nn.shape import SDFNet

    bench = load_script(BENCH / "bench_extract.py")
    kwargs = dict(latent_dim=8, plane_channels=4, plane_resolution=8, encoder_hidden=8, encoder_blocks=1,
                  encoder_unet=False, ae_channels=[8], decoder_layers=2, decoder_hidden=16)
    torch.manual_seed(0)
    net = SDFNet(**kwargs).eval()
    config = {"model": {"_target_": "fourd.systems.sdf.SDFModule", "net": {"_target_": "fourd.nn.shape.SDFNet",
                                                                          **kwargs},
                        "optimizer": {"_target_": "torch.optim.Adam", "_partial_": True}}}
    run = tmp_path / "sdf"
    (run / "checkpoints").mkdir(parents=True)
    torch.save({"fourd_config": config, "state_dict": {f"net.{k}": v for k, v in net.state_dict().items()}},
               run / "checkpoints" / "last.ckpt")
    items = tmp_path / "items"
    items.mkdir()
    v0 = (torch.rand(2, 100, 3) - 0.5) * 0.6
    for i in range(2):
        np.savez(items / f"item{i}.npz", mesh_vertices=v0[i : i + 1].numpy())

    args = SimpleNamespace(sdf_checkpoint=str(run), items=[str(items)], num_items=5)
    fields = bench.checkpoint_fields(args, "cpu")
    assert [f[0] for f in fields] == ["last.ckpt on item0.npz", "last.ckpt on item1.npz"]
    q = torch.rand(64, 3) - 0.5
    with torch.inference_mode():
        for i, (_, fn, flops, width) in enumerate(fields):
            want = net.sdf(net.decode_planes(net.encode(v0[i : i + 1])), q[None])[0]
            torch.testing.assert_close(fn(q), want)
            assert flops == bench.linear_flops(net.decoder) and width == 16
    with pytest.raises(SystemExit, match="no .npz items"):
        bench.item_files([str(tmp_path / "sdf")], 3)
