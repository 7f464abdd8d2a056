"""Benchmark: where the time of verifying a 3 x 512 DeepReach checkpoint goes.

No published Air3D checkpoint can be downloaded here, so a synthetic one with DeepReach's
layout and initialisation stands in, or ``--checkpoint PATH``, a DeepReach state dict of
the same layout (the published ``dubins3dexpertavoidtube`` network is one: 3 x 512 sine,
inputs (t, x, y, theta)). The cost of a forward pass and of its input gradient does not
depend on the weights; how many trajectories stop early does, so the rollout time of a
trained network differs. Times, with ``--threads`` torch threads:

* ``grid``: the network sampled on the ``--grid``**3 nodes at ``--times`` times (what
  ``reachbench run ... --checkpoint`` does before scoring);
* ``round``: one scenario round, ``--samples`` marked-safe states rolled out over T with
  dt = 0.0025 against the grid reference's worst-case pursuer, with early stop.

The speed suites time both for the synthetic network (``benchmarks/test_neural.py``'s
``test_network_on_grid``, ``benchmarks/test_rollout_speed.py``'s ``test_rollouts_3x512_round``);
this script stays for a real checkpoint given by path. Run it on an idle machine::

    python benchmarks/bench_verify_checkpoint.py --threads 2

Prints one JSON object (also written to ``--json``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


def synthetic_checkpoint(path: Path, width: int = 512, seed: int = 0) -> None:
    """A DeepReach (master layout) state dict: in -> width, three width -> width, -> 1."""
    import torch

    g = torch.Generator().manual_seed(seed)
    sizes = [4, width, width, width, width, 1]
    state = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        bound = 1 / a if i == 0 else math.sqrt(6 / a) / 30
        state[f"net.net.{i}.0.weight"] = (torch.rand(b, a, generator=g) * 2 - 1) * bound
        state[f"net.net.{i}.0.bias"] = (torch.rand(b, generator=g) * 2 - 1) / math.sqrt(a)
    torch.save(state, path)


def reference(grid_n: int, accuracy: str, n_times: int, results: Path):
    """``(system, vf)``: the cached (or freshly solved) Air3D grid value function.

    Read from (or written to) ``results / "cache"`` exactly as ``reachbench run air3d
    --solvers grid`` computes it, so a benchmark and a run share the entry.
    """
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
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--grid", type=int, default=101)
    p.add_argument("--times", type=int, default=2,
                   help="times the network is sampled on the grid (a run: T/2 and T)")
    p.add_argument("--samples", type=int, default=29_632)
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="a DeepReach 3-D state dict instead of the synthetic one")
    args = p.parse_args(argv)

    import neural
    from neural.device import torch_threads
    from neural.inference import NeuralValue

    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system
    from reachbench.evaluation.rollouts.sampling import sample_marked
    from reachbench.evaluation.rollouts.simulation import simulate

    system = make_system("air3d")
    ckpt = args.checkpoint
    if ckpt is None:
        ckpt = args.results / "bench-3x512.pth"
        ckpt.parent.mkdir(parents=True, exist_ok=True)
        synthetic_checkpoint(ckpt)
    model = neural.load_deepreach(ckpt, system)
    nv = NeuralValue(model, threads=args.threads)
    grid = Grid.for_system(system, args.grid)
    times = np.linspace(0.0, system.horizon, args.times)
    out = {"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
           "threads": args.threads, "load_before": os.getloadavg()[0],
           "checkpoint": str(args.checkpoint or "synthetic")}
    with torch_threads(args.threads):
        started = time.perf_counter()
        nv.on_grid(grid, times)
        out["grid_s"] = time.perf_counter() - started
        _, ref = reference(args.grid, "very_high", 11, args.results)  # a run's 11 times
        rng = np.random.default_rng(0)
        x0, _, _ = sample_marked(system, nv, args.samples, system.horizon, rng, sense="avoid")
        cpu0, started = time.process_time(), time.perf_counter()
        result = simulate(system, x0, nv, ref, horizon=system.horizon, dt=0.0025,
                          early_stop=True)
        out["round_s"] = time.perf_counter() - started
        out["round_cpu_s"] = time.process_time() - cpu0
    times_ = os.times()
    out["kernel_s_total"], out["user_s_total"] = times_.system, times_.user
    out["samples"] = int(x0.shape[0])
    out["failed"] = int(np.sum(result.failed))
    out["steps_simulated_pct"] = float(100 * np.mean(result.steps_simulated) / 400)
    out["load_after"] = os.getloadavg()[0]
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
