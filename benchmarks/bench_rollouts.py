"""Benchmark: vectorised Air3D rollouts with the grid controller (target: 100k in <= 60 s).

Rolls out ``--samples`` states the grid solution marks safe over T = 1 with
forward Euler (dt = 0.0025, 400 steps): control and disturbance both from the
grid value function (the reference's own controller), gradients from the fused
two-slice numba kernel. The grid solution comes from (or goes to) the results
cache, exactly as ``reachbench run air3d --solvers grid`` computes it.

Run it under the shared CPU lock::

    flock /tmp/reachbench-cpu.lock python benchmarks/bench_rollouts.py

Prints one JSON object (also written to ``--json``): wall time of the rollouts
after a warm-up call (numba compile excluded), throughput, violations.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


def reference(grid_n: int, accuracy: str, n_times: int, results: Path):
    """The cached (or freshly solved) Air3D grid value function."""
    from gridsolver import SolverSettings

    from reachbench import Grid, make_system
    from reachbench.harness.runners.grid import cached_solve
    from reachbench.harness.store import ResultStore

    system = make_system("air3d")
    grid = Grid.for_system(system, grid_n)
    times = np.linspace(0.0, system.horizon, n_times)
    vf, _, _ = cached_solve(ResultStore(results / "cache"), system, grid, times,
                            SolverSettings.with_accuracy(accuracy), "brt")
    return system, vf


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--samples", type=int, default=100_000, help="marked-safe states. Default: %(default)r")
    p.add_argument("--dt", type=float, default=0.0025, help="Euler step. Default: %(default)r")
    p.add_argument("--grid", type=int, default=101, help="nodes per axis. Default: %(default)r")
    p.add_argument("--accuracy", default="very_high", help="grid preset. Default: %(default)r")
    p.add_argument("--times", type=int, default=11, help="saved times. Default: %(default)r")
    p.add_argument("--results", type=Path, default=Path(os.environ.get("REACHBENCH_RESULTS", "results")),
                   help="results folder with the cache. Default: %(default)s")
    p.add_argument("--seed", type=int, default=0, help="sampling seed. Default: %(default)r")
    p.add_argument("--json", type=Path, default=None, help="also write the result here")
    args = p.parse_args(argv)

    import numba

    from reachbench.evaluation.rollouts.sampling import sample_marked_safe
    from reachbench.evaluation.rollouts.simulation import simulate

    system, vf = reference(args.grid, args.accuracy, args.times, args.results)
    rng = np.random.default_rng(args.seed)
    x0, _, drawn = sample_marked_safe(system, vf, args.samples, vf.horizon, rng)
    simulate(system, x0[:25_000], vf, vf, horizon=vf.horizon, dt=0.1)  # compile both kernels
    simulate(system, x0[:100], vf, vf, horizon=vf.horizon, dt=0.1)
    started = time.perf_counter()
    res = simulate(system, x0, vf, vf, horizon=vf.horizon, dt=args.dt)
    wall = time.perf_counter() - started
    steps = int(round(vf.horizon / args.dt))
    out = {
        "benchmark": "air3d_rollouts", "samples": res.n, "steps": steps, "dt": args.dt,
        "grid": args.grid, "accuracy": args.accuracy, "saved_times": args.times,
        "wall_s": round(wall, 3), "state_steps_per_s": round(res.n * steps / wall),
        "violations": res.violations, "violation_rate_pct": 100.0 * res.violations / res.n,
        "left_domain_pct": 100.0 * float(res.left_domain.mean()), "drawn": int(len(drawn)),
        "numba_threads": numba.get_num_threads(), "cpu_count": os.cpu_count(),
        "processor": platform.processor() or platform.machine(), "python": platform.python_version(),
    }
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
