"""Benchmark: the neural solver on a reach problem against the grid (issue 19).

Trains a profile (default ``quick``) on ``dubins3d`` in reach mode (the car must enter
the disc within T; ``--set NAME=VALUE`` changes the system) and scores V(., T) on
every node of a ``very_high`` grid solution (``--grid``; the issue's reference is
101^3):

* MSE, and the BRT volume error split into *false-reach* (the network marks a state
  able to reach, the grid says it cannot: the dangerous error of a reach problem) and
  *false-unreach* (the reverse), each in % of the domain;
* rollouts of the network's own controller from states it marks able to reach
  (uniform among them, Euler ``--rollout-dt``): success = inside the target within T.

Goals (issue 19, 2 idle cores): MSE <= 1e-4, volume error <= 0.5 %, false-reach <=
0.05 %, rollout success >= 99.9 %, training <= 5 minutes.

    python benchmarks/bench_reach_training.py --grid 101 --threads 2 --json out.json
    python benchmarks/bench_reach_training.py --grid 51 --neural-set reach_weighting=neutral

The ground truth is cached in ``results/cache`` (the entry ``reachbench run dubins3d
--solvers grid --set set_mode=reach`` uses). The load average is recorded beside
the times: on a shared machine they are not an idle machine's.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

GOALS = {"training_time_s": 300.0, "mse": 1.0e-4, "volume_error_pct": 0.5,
         "false_reach_pct": 0.05, "rollout_success_pct": 99.9}


def ground_truth(system, grid, results: Path):
    """The very_high grid solution at tau in {0, T}, from the result cache when possible."""
    import gridsolver

    from reachbench.harness.runners.grid import cached_solve
    from reachbench.harness.store import ResultStore

    settings = gridsolver.SolverSettings.with_accuracy("very_high")
    started = time.perf_counter()
    vf, _, hit = cached_solve(ResultStore(results / "cache"), system, grid,
                              [0.0, system.horizon], settings, "brt")
    return vf, time.perf_counter() - started, hit


def reach_scores(reference: np.ndarray, approx: np.ndarray) -> dict:
    """MSE and the volume errors named for a reach problem (% of the domain)."""
    from reachbench.evaluation.scoring.metrics import brt_errors, value_errors

    v, b = value_errors(reference, approx), brt_errors(reference, approx, "reach")
    return {"mse": v["mse"], "volume_error_pct": b["volume_error_pct"],
            "false_reach_pct": b["false_reach_pct"], "false_unreach_pct": b["false_unreach_pct"],
            "reference_volume_pct": b["reference_volume_pct"],
            "approx_volume_pct": b["approx_volume_pct"]}


def rollouts(nv, system, n: int, dt: float, seed: int, truth=None) -> dict:
    """Success of the network's controller from ``n`` states it marks able to reach.

    With ``truth`` (the grid's value function) the failures are split by the grid's
    verdict on their start: ``rollout_failures_truly_unable`` start where the grid's
    ``V(x0, T) > 0`` (false-reach starts: no controller can succeed there), the rest
    where the grid says a controller could.
    """
    from scipy.stats import beta

    from reachbench.evaluation.rollouts.simulation import simulate

    rng = np.random.default_rng(seed)
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    starts = []
    while sum(len(s) for s in starts) < n:  # rejection: uniform among the marked states
        x = lo + rng.random((8 * n, system.state_dim)) * (hi - lo)
        starts.append(x[nv.value(x, system.horizon) <= 0])
    x0 = np.concatenate(starts)[:n]
    started = time.perf_counter()
    res = simulate(system, x0, nv, nv, horizon=system.horizon, dt=dt, problem="brt",
                   early_stop=True)
    fails = int(res.failed.sum())
    extra = {}
    if truth is not None:
        unable = truth.value(x0, system.horizon, outside="clamp") > 0
        extra = {"rollout_failures_truly_unable": int((res.failed & unable).sum()),
                 "rollout_starts_truly_unable": int(unable.sum())}
    # one-sided 95 % Clopper-Pearson lower bound of the success rate
    low = 0.0 if fails == n else float(beta.ppf(0.05, n - fails, fails + 1))
    return {"rollouts": n, "rollout_failures": fails,
            "rollout_success_pct": 100.0 * (n - fails) / n,
            "rollout_success_95_lower_pct": 100.0 * low,
            "rollout_time_s": time.perf_counter() - started, **extra}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--system", default="dubins3d")
    p.add_argument("--set", action="append", default=["set_mode=reach"], metavar="NAME=VALUE",
                   help="system parameter (repeatable; default set_mode=reach)")
    p.add_argument("--grid", type=int, default=101)
    p.add_argument("--profile", default="quick")
    p.add_argument("--neural-set", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--rollout-samples", type=int, default=5000)
    p.add_argument("--rollout-dt", type=float, default=0.005)
    p.add_argument("--workdir", type=Path, default=Path("results/bench-reach-training"))
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--model", type=Path, default=None, metavar="MODEL_PT",
                   help="score this trained model.pt instead of training")
    p.add_argument("--json", type=Path, default=None, help="write the numbers to this file")
    args = p.parse_args(argv)

    import torch

    import neural
    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system

    torch.set_num_threads(args.threads)
    system = make_system(args.system, dict(item.split("=", 1) for item in args.set))
    grid = Grid.for_system(system, args.grid)
    vf, grid_time, hit = ground_truth(system, grid, args.results)
    truth = vf.final
    overrides = dict(item.split("=", 1) for item in args.neural_set)
    config = neural.resolve_profile(args.profile, overrides, system=system.name)
    load = [os.getloadavg()]
    if args.model is None:
        shutil.rmtree(args.workdir, ignore_errors=True)
        result = neural.train(system, config, args.workdir, problem="brt", seed=args.seed,
                              threads=args.threads)
        model, training_time = result.model, result.training_time
    else:
        meta = json.loads((args.model.parent / "config.json").read_text())
        model, training_time = neural.load_native(args.model), float(meta["training_time_s"])
        config = neural.TrainingConfig.from_dict(meta["training"])
    load.append(os.getloadavg())
    nv = neural.NeuralValue(model, threads=args.threads)
    numbers = {"training_time_s": training_time, "grid_time_s": grid_time, "grid_cache_hit": hit,
               **reach_scores(truth, nv.on_grid(grid, [system.horizon]).final)}
    raw = neural.NeuralValue(model, project=False).on_grid(grid, [system.horizon]).final
    numbers["unclamped"] = reach_scores(truth, raw)
    numbers.update(rollouts(nv, system, args.rollout_samples, args.rollout_dt, args.seed, vf))
    load.append(os.getloadavg())
    met = {k: (numbers[k] >= g if k == "rollout_success_pct" else numbers[k] <= g)
           for k, g in GOALS.items()}
    report = {"system": system.name, "parameters": system.parameters(), "grid": args.grid,
              "profile": args.profile, "overrides": overrides, "seed": args.seed,
              "threads": args.threads, "config": config.to_dict(), "numbers": numbers,
              "goals": GOALS, "met": met, "load_average": load,
              "date": time.strftime("%Y-%m-%d %H:%M")}
    text = json.dumps(report, indent=1, default=float)
    if args.json:
        args.json.write_text(text)
    print(json.dumps({"numbers": numbers, "met": met, "load_average": load}, indent=1,
                     default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
