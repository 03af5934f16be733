"""What the benchmark scripts share: the machine a figure came from, and one printed line per figure.

Every figure is printed by :func:`figure` as one line that ends with :func:`machine`, the CPU model and the
instruction sets that decide CPU speed here (AVX2, AVX-512, avx512_bf16, AMX), the CPUs this process may use and
torch's thread count (and the GPU, for a figure measured on one), so that a figure copied into the docs carries
the machine it came from.
"""

from __future__ import annotations

import functools
import os
import platform
import time

#: the flags named in every figure line, as /proc/cpuinfo spells them, and how they print
FLAGS = (("avx2", "AVX2"), ("avx512f", "AVX-512"), ("avx512_bf16", "avx512_bf16"), ("amx_tile", "AMX"))


def timeit(fn, repeats: int) -> float:
    """Mean seconds of ``fn()`` over ``repeats`` calls, after one warm-up call."""
    fn()
    t0 = time.perf_counter()
    for _ in range(repeats):
        fn()
    return (time.perf_counter() - t0) / repeats


def _cpuinfo() -> tuple[str, set]:
    """(model name, flags) from /proc/cpuinfo; ('', empty) where there is none."""
    try:
        text = open("/proc/cpuinfo", encoding="utf-8", errors="replace").read()
    except OSError:
        return "", set()
    model, flags = "", set()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = set(value.split())
    return model, flags


@functools.lru_cache(maxsize=None)
def cpu() -> str:
    """'AMD EPYC 7B13, 2 CPUs, AVX2 yes, AVX-512 no, avx512_bf16 no, AMX no'."""
    model, flags = _cpuinfo()
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    count = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if flags:
        isa = ", ".join(f"{label} {'yes' if flag in flags else 'no'}" for flag, label in FLAGS)
    else:  # no /proc/cpuinfo: what torch dispatches to
        import torch

        isa = f"torch CPU capability {torch.backends.cpu.get_cpu_capability()}"
    return f"{model}, {count} CPUs, {isa}"


def machine(device=None) -> str:
    """:func:`cpu`, torch's threads, and the GPU's name when ``device`` is a CUDA device."""
    import torch

    out = f"{cpu()}, torch threads {torch.get_num_threads()}"
    if device is not None and torch.device(device).type == "cuda":
        out += f", GPU {torch.cuda.get_device_name(torch.device(device))}"
    return out


def figure(name: str, value, unit: str = "", note: str = "", *, device=None, digits: int = 4) -> str:
    """Print (and return) one figure's line: ``name: value unit (note) | machine``.

    ``value`` is printed with ``digits`` significant digits when it is a float (whole numbers from 10^digits on),
    as it is otherwise.
    """
    if isinstance(value, float):
        text = f"{value:.{digits}g}" if abs(value) < 10**digits else f"{value:.0f}"
    else:
        text = str(value)
    line = f"{name}: {text}{' ' + unit if unit else ''}{f' ({note})' if note else ''} | {machine(device)}"
    print(line, flush=True)
    return line
