"""Air3D grid solve: reachbench's numba solver, and hj_reachability beside it when installed.

Both solve the same discretisation (same grid, accuracy preset, CFL 0.75, global
Lax-Friedrichs, VI clamp ``V <- min(V, l)`` after each full RK step) to T = 1, compilation
kept out of both timings (a warm-up solve first). small: 21^3, the WENO5 preset; paper:
101^3, every preset. hj_reachability (``pip install -e '.[peers]'``) runs in a subprocess
per round, because JAX's x64 switch is process-wide; it times its own march
(:func:`reachbench.harness.runners.hj_worker.solve`) and the benchmark's clock is that time
(:class:`ReportedClock`). reachbench's case then records ``x_hj_reachability`` (its best
time over the peer's), the RMS / max difference of the two solutions and both BRT volumes
(what ``benchmarks/bench_grid_vs_hj.py`` printed; the suite replaced it).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

PRESETS = ("low", "medium", "high", "very_high")
DTYPES = ("float64", "float32")
SIZE = {"small": (21, ("very_high",)), "paper": (101, PRESETS)}
HORIZON = 1.0
ROUNDS = {"small": 3, "paper": 1}


def pytest_generate_tests(metafunc):
    if "preset" in metafunc.fixturenames:
        metafunc.parametrize("preset", SIZE[metafunc.config.getoption("--size")][1])


def _peer_missing() -> str | None:
    from reachbench.harness.solvers import SOLVERS

    return SOLVERS["hj"].unavailable()  # found without importing JAX here


class ReportedClock:
    """A benchmark timer that reads the seconds a subprocess reported, not the wall clock.

    pytest-benchmark calls the timer before and after the timed function; the function adds
    the march time its subprocess measured (import and compile excluded) with :meth:`add`.
    """

    def __init__(self):
        self.elapsed = 0.0

    def __call__(self) -> float:
        return self.elapsed

    def add(self, seconds: float) -> None:
        self.elapsed += seconds


def _peer_solve(dtype: str, preset: str, n: int, out: Path) -> float:
    """One hj_reachability solve in a fresh process: its march seconds; V(T) saved to ``out``."""
    proc = subprocess.run([sys.executable, __file__, dtype, preset, str(n), str(out)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"hj_reachability worker failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])["wall_time_s"]


def _peer_main(dtype: str, preset: str, n: str, out: str) -> None:
    """The subprocess: x64 set before any JAX array, then one solve; prints its timings."""
    from reachbench.harness.runners import hj_worker

    hj_worker.configure(dtype)
    from reachbench import Grid, make_system

    system = make_system("air3d")
    grid = Grid.for_system(system, int(n))
    values, timings = hj_worker.solve(system, grid, [0.0, HORIZON], accuracy=preset,
                                      problem="brt")
    np.save(out, values[-1].astype(np.float64))
    print(json.dumps(timings))


@pytest.fixture(scope="module")
def peer_runs():
    """``(dtype, preset) -> {"min_s", "values"}`` of the hj_reachability cases that ran."""
    return {}


@pytest.mark.parametrize("dtype", DTYPES)
def test_grid_solve_hj_reachability(benchmark, size, dtype, preset, peer_runs, tmp_path):
    missing = _peer_missing()
    if missing is not None:
        pytest.skip(f"hj_reachability {missing}")
    n = SIZE[size][0]
    clock = ReportedClock()
    benchmark._timer = clock  # the march time the subprocess measured (see ReportedClock)
    out = tmp_path / "hj.npy"
    benchmark.pedantic(lambda: clock.add(_peer_solve(dtype, preset, n, out)),
                       rounds=ROUNDS[size], iterations=1)
    benchmark.extra_info.update(grid=n, preset=preset, dtype=dtype, solver="hj_reachability")
    best = benchmark.stats.stats.min if benchmark.stats is not None else None
    peer_runs[dtype, preset] = {"min_s": best, "values": np.load(out)}


@pytest.mark.parametrize("dtype", DTYPES)
def test_grid_solve_reachbench(benchmark, size, yardstick, dtype, preset, peer_runs):
    import gridsolver as gs
    from reachbench import Grid, make_system

    n = SIZE[size][0]
    system = make_system("air3d")
    grid = Grid.for_system(system, n)
    settings = gs.SolverSettings.with_accuracy(preset, dtype=dtype,
                                               threads=yardstick["threads"])
    gs.solve(system, Grid.for_system(system, 9), [0.0, 0.01], settings)  # compile
    vf = benchmark.pedantic(gs.solve, args=(system, grid, [0.0, HORIZON], settings),
                            rounds=ROUNDS[size], iterations=1, warmup_rounds=0)
    final = vf.final.astype(np.float64)
    info = benchmark.extra_info
    info.update(grid=n, preset=preset, dtype=dtype, solver="reachbench",
                brt_pct=float(100 * (final <= 0).mean()))
    peer = peer_runs.get((dtype, preset))
    if peer is None:
        info["hj_reachability"] = _peer_missing() or "not run"
        return
    diff = final - peer["values"]
    info.update(rms_diff_hj=float(np.sqrt(np.mean(diff ** 2))),
                max_diff_hj=float(np.abs(diff).max()),
                brt_pct_hj=float(100 * (peer["values"] <= 0).mean()))
    if peer["min_s"] and benchmark.stats is not None:
        info["hj_reachability_s"] = peer["min_s"]
        info["x_hj_reachability"] = benchmark.stats.stats.min / peer["min_s"]


if __name__ == "__main__":
    _peer_main(*sys.argv[1:])
