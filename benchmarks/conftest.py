"""The speed suites (``benchmarks/test_*.py``): sizes, the machine's yardsticks, the ratios.

Collected only by ``pytest benchmarks/`` (the main ``pytest`` collects ``tests/``)::

    pytest benchmarks/ --benchmark-only [--size paper] [--benchmark-autosave]

* ``--size small`` (default): each case well under 20 s on one core (what CI runs);
  ``--size paper``: the sizes the paper's numbers are quoted at (Air3D 101^3 WENO5 to T = 1,
  a 3 x 512 network on 29,632 states, ...): minutes a case.
* The root pytest options say ``--benchmark-disable`` (the main suite times nothing);
  ``--benchmark-only`` here turns timing back on (:func:`pytest_configure`), as
  ``--benchmark-enable`` would: pytest-benchmark refuses the pair otherwise.
* Every benchmark's ``extra_info`` gets the size, the torch threads and the sgemm rate
  (:func:`rates.sgemm_gflops`) at one thread and at the threads in use, measured once at the
  start of the session; a network case adds its FLOPs and ``x_sgemm_bound`` (its time over
  FLOPs / sgemm rate) through :func:`record_flops`. The saved JSON's ``machine_info`` gets
  :func:`rates.machine_info` (CPU model and flags, cores, load, torch/numba versions).
  ``benchmarks/compare.py`` holds a run against a committed baseline with those numbers.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
for _path in (HERE, HERE.parent):  # rates.py and the scripts beside it; ``benchmarks.*``
    if str(_path) not in sys.path:
        sys.path.insert(0, str(_path))

import rates  # noqa: E402  (needs the path above)

SIZES = ("small", "paper")
REPEATS = 15  #: timed windows of the sgemm rate (each 8 matmuls, 17 GFLOP)
_YARDSTICK = pytest.StashKey[dict]()


def pytest_addoption(parser):
    group = parser.getgroup("reachbench speed suites")
    group.addoption("--size", choices=SIZES, default="small",
                    help="problem sizes: small (seconds a case, CI) or paper (the published "
                         "sizes, minutes a case). Default: small")


def pytest_configure(config):
    # pytest-benchmark's own configure runs last (trylast) and reads these options; the root
    # addopts' --benchmark-disable together with --benchmark-only would be a usage error.
    if config.getoption("benchmark_only", False):
        config.option.benchmark_enable = True


@pytest.fixture(scope="session")
def size(request) -> str:
    """``"small"`` or ``"paper"`` (``--size``)."""
    return request.config.getoption("--size")


@pytest.fixture(scope="session")
def yardstick(request) -> dict:
    """The sgemm rate at one thread and at the threads in use, measured once this session.

    Keys: ``threads`` (torch's intra-op threads, from ``OMP_NUM_THREADS``),
    ``sgemm_gflops_1thread``, ``sgemm_gflops`` (at ``threads``), ``load_1min`` (at the
    measurement).
    """
    import torch

    threads = torch.get_num_threads()
    # the best of 15 windows rather than 7: on a shared machine the bound is the window
    # nobody else ran in, and every case's normalised time divides by it
    one = rates.sgemm_gflops(1, repeats=REPEATS)
    info = {"threads": threads, "sgemm_gflops_1thread": round(one, 2),
            "sgemm_gflops": round(rates.sgemm_gflops(threads, repeats=REPEATS)
                                  if threads > 1 else one, 2),
            "load_1min": os.getloadavg()[0]}
    request.config.stash[_YARDSTICK] = info
    return info


@pytest.fixture(autouse=True)
def _stamp(request):
    """Every benchmark at the session's threads, its ``extra_info`` with the size and yardstick.

    torch and numba both get the threads the sgemm rate was measured at (a case that left
    another count behind, or numba's default of every core, would not match the rate).
    """
    if "benchmark" not in request.fixturenames:
        return
    import numba
    import torch

    bench = request.getfixturevalue("benchmark")
    stick = request.getfixturevalue("yardstick")
    torch.set_num_threads(stick["threads"])
    numba.set_num_threads(min(stick["threads"], numba.config.NUMBA_NUM_THREADS))
    bench.extra_info.update(size=request.config.getoption("--size"), **stick)


def record_flops(benchmark, flops: float) -> None:
    """Record a network case's FLOPs and its time over the sgemm bound, ``x_sgemm_bound``.

    Parameters
    ----------
    benchmark : pytest_benchmark.fixture.BenchmarkFixture
        After it ran (its ``stats`` hold the times; nothing is added when timing is off).
    flops : float
        The matmul FLOPs of one timed call (:func:`rates.flops_per_state` x state-steps).
    """
    info = benchmark.extra_info
    info["flops"] = float(flops)
    bound = flops / (info["sgemm_gflops"] * 1e9)
    info["sgemm_bound_s"] = bound
    if benchmark.stats is not None:
        info["x_sgemm_bound"] = benchmark.stats.stats.min / bound


@pytest.fixture
def flops_recorder(benchmark):
    """:func:`record_flops` bound to this test's ``benchmark``: ``flops_recorder(flops)``."""
    return lambda flops: record_flops(benchmark, flops)


def pytest_benchmark_update_machine_info(config, machine_info):
    """The saved JSON's machine info: CPU flags, library versions, the session's sgemm rates."""
    machine_info.update(rates.machine_info())
    machine_info["yardstick"] = config.stash.get(_YARDSTICK, None)
    machine_info["size"] = config.getoption("--size")


@pytest.fixture(scope="session")
def results_dir() -> Path:
    """The results folder whose ``cache/`` holds grid solutions (``REACHBENCH_RESULTS``, else
    ``results/`` of the checkout): a paper-size 101^3 reference is solved once, then read."""
    return Path(os.environ.get("REACHBENCH_RESULTS", HERE.parent / "results"))


@pytest.fixture(scope="session")
def checkpoint_3x512(tmp_path_factory) -> Path:
    """A DeepReach-layout 3 x 512 sine state dict (Air3D's inputs): the published networks'
    cost, whatever their weights (``bench_verify_checkpoint.synthetic_checkpoint``)."""
    from bench_verify_checkpoint import synthetic_checkpoint

    path = tmp_path_factory.mktemp("checkpoint") / "3x512.pth"
    synthetic_checkpoint(path)
    return path


def layer_shapes(state_dict) -> list[tuple[int, int]]:
    """``(out, in)`` of every linear layer of a state dict, input layer first."""
    return [tuple(v.shape) for k, v in state_dict.items() if k.endswith("weight") and v.ndim == 2]
