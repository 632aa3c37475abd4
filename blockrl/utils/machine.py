"""What machine a number was measured on: CPU model, cores, vector extensions, torch, load.

Timings here differ by 2-4x between machines of the same "2 cores" kind (an AMX Xeon against an AVX-512 Skylake
at 2 GHz gave EIT updates of about 90 and 360 ms), so every benchmark JSON and every training run records this
beside its numbers; a ratio measured in one run (an update against the plain TD3 step) carries over, an absolute
time does not.
"""
from __future__ import annotations

import os
import platform
from pathlib import Path

# x86 extensions that change what a float32/bf16 matmul costs, as /proc/cpuinfo names them
ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16", "amx_tile")


def cpu_model(cpuinfo: str | None = None) -> str:
    """The CPU's model name (``/proc/cpuinfo``), or ``platform.processor()`` where that file does not exist."""
    text = _cpuinfo() if cpuinfo is None else cpuinfo
    for line in text.splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def isa_flags(cpuinfo: str | None = None) -> list[str]:
    """Which of :data:`ISA_FLAGS` the CPU reports, in that order."""
    text = _cpuinfo() if cpuinfo is None else cpuinfo
    flags: set[str] = set()
    for line in text.splitlines():
        if line.startswith("flags"):
            flags = set(line.split(":", 1)[1].split())
            break
    return [f for f in ISA_FLAGS if f in flags]


def machine_info() -> dict:
    """A JSON-ready description of this machine, for benchmark outputs and run folders."""
    import torch

    text = _cpuinfo()
    return {"cpu_model": cpu_model(text), "cpu_count": os.cpu_count(), "isa": isa_flags(text),
            "torch": torch.__version__, "torch_threads": torch.get_num_threads(),
            "load_avg_1min": round(os.getloadavg()[0], 2)}


def _cpuinfo() -> str:
    try:
        return Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""


def matmul_peak(size: int = 2048) -> dict:
    """GFLOP/s of a ``size x size`` float32 matmul on one thread (best of 3 CPU-timed calls, after a warm-up): the
    arithmetic peak the benchmarks measure a step's distance from (``floor_ratio``), measured in the same run
    because machines of one kind differ 2-5x."""
    import time

    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a, b = torch.randn(size, size), torch.randn(size, size)
        torch.mm(a, b)
        best = float("inf")
        for _ in range(3):
            c = time.process_time()
            torch.mm(a, b)
            best = min(best, time.process_time() - c)
    finally:
        torch.set_num_threads(threads)
    return {"size": size, "threads": 1, "gflops": 2 * size ** 3 / best / 1e9}
