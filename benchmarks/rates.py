"""The yardsticks a speed number is held against, measured in the same run.

A time in seconds says little across machines (an AVX2 core runs the network's matmuls at
about half an AVX-512 core's rate); a time divided by the sgemm bound measured on the same
machine, in the same process, a moment before, does. Used by the benchmark suites
(``benchmarks/test_*.py``) and the scripts beside them.
"""

from __future__ import annotations

import os
import platform
import time


def flops_per_state(layer_shapes) -> int:
    """Multiply-adds x 2 of a forward pass and its input gradient (the matmuls only).

    Parameters
    ----------
    layer_shapes : sequence of (int, int)
        ``(out, in)`` of every linear layer, input layer first.

    Returns
    -------
    int
        The forward pass costs ``2 * out * in`` per layer; the input gradient ``2 * out * in``
        per hidden layer again (``delta @ W``), the output layer's being a broadcast.
    """
    fwd = sum(2 * o * i for o, i in layer_shapes)
    back = sum(2 * o * i for o, i in layer_shapes[:-1])
    return int(fwd + back)


def sgemm_gflops(threads: int, rows: int = 4096, width: int = 512, repeats: int = 7,
                 clock=time.perf_counter) -> float:
    """The best sustained float32 ``addmm`` rate of ``rows x width @ width x width``, GFLOP/s.

    Parameters
    ----------
    threads : int
        torch threads for the measurement (restored afterwards).
    rows, width : int
        The shape of a rollout step's hidden-layer matmul (a batch of states, 512 wide).
    repeats : int
        Timed repetitions of 8 matmuls each; the best is kept (the bound, not the average).
    clock : callable
        The timer: wall time by default; ``time.process_time`` gives GFLOP per CPU second,
        the bound for a process CPU time taken on a loaded machine.

    Returns
    -------
    float
        GFLOP per second of ``clock``.
    """
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        gen = torch.Generator().manual_seed(0)
        a = torch.randn(rows, width, generator=gen)
        w = torch.randn(width, width, generator=gen)
        b = torch.randn(width, generator=gen)
        out = torch.empty(rows, width)
        for _ in range(3):  # warm-up: thread pool, page faults
            torch.addmm(b, a, w, out=out)
        best = float("inf")
        for _ in range(repeats):
            t0 = clock()
            for _ in range(8):
                torch.addmm(b, a, w, out=out)
            best = min(best, (clock() - t0) / 8)
        return 2.0 * rows * width * width / best / 1e9
    finally:
        torch.set_num_threads(before)


def cpu_flags() -> list[str]:
    """The vector extensions that set the matmul rate (``avx2``, ``avx512f``, ...), from /proc."""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("flags"):
                    have = set(line.split(":", 1)[1].split())
                    return sorted(f for f in have if f.startswith(("avx", "fma", "amx")))
    except OSError:
        pass
    return []


def machine_info() -> dict:
    """What a benchmark number depends on: CPU model and flags, cores, load, library versions."""
    import numba
    import numpy
    import torch

    model = platform.processor()
    try:
        with open("/proc/cpuinfo") as fh:
            model = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")),
                         model)
    except OSError:
        pass
    return {"cpu": model, "cpu_flags": cpu_flags(), "cores": os.cpu_count(),
            "affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
            "load_1min": os.getloadavg()[0], "python": platform.python_version(),
            "torch": torch.__version__, "numba": numba.__version__, "numpy": numpy.__version__,
            "torch_threads": torch.get_num_threads()}
