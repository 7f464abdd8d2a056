"""Benchmark: DeepReach (``quick`` profile) on Air3D against the grid solver's 101^3 truth.

Trains the neural solver on Air3D with the paper's parameters (v_e = v_p = 0.75,
omega = 3, beta = 0.25, T = 1) on the CPU, then scores V(., T) on every node of
the 101^3 grid against the WENO5/RK3 (``very_high``) grid solution, and measures
inference throughput (V and grad V, points per second).

Goal (issue 3): training <= 10 min wall on 2 threads, MSE <= 1.0e-4, BRT volume
error <= 0.40 %, false-safe <= 0.08 %.

Run it alone on the machine (it measures time)::

    flock /tmp/reachbench-cpu.lock python benchmarks/bench_neural_air3d.py --threads 2

``--neural-set NAME=VALUE`` overrides profile settings (tuning proxies);
``--json FILE`` writes the numbers. The ground truth is cached in
``results/cache`` (the same entry ``reachbench run air3d --solvers grid`` uses).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
import time
from pathlib import Path

import numpy as np

GOALS = {"training_time_s": 600.0, "mse": 1.0e-4, "volume_error_pct": 0.40, "false_safe_pct": 0.08}


def ground_truth(system, grid, results: Path):
    """The very_high grid solution at tau in {0, T}, from the result cache when possible."""
    import gridsolver

    from reachbench.harness.runners.grid import cached_solve
    from reachbench.harness.store import ResultStore

    settings = gridsolver.SolverSettings.with_accuracy("very_high")
    print("grid ground truth (cached, or about 25 s on 2 cores) ...", file=sys.stderr)
    vf, _, _ = cached_solve(ResultStore(results / "cache"), system, grid, [0.0, system.horizon],
                            settings, "brt")
    return vf


def scores(reference: np.ndarray, approx: np.ndarray) -> dict:
    """MSE and BRT volume errors, the definitions every run report uses."""
    from reachbench.evaluation.scoring.metrics import brt_errors, value_errors

    return {**value_errors(reference, approx), **brt_errors(reference, approx)}


def throughput(nv, system, n: int = 1 << 17, repeats: int = 3) -> dict:
    """Points per second of batched V and grad V queries (best of ``repeats``)."""
    rng = np.random.default_rng(0)
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    x = lo + rng.random((n, system.state_dim)) * (hi - lo)
    out = {}
    for name, fn in (("value", nv.value), ("gradient", nv.gradient)):
        fn(x[:1024], system.horizon)
        best = min(_timed(fn, x, system.horizon) for _ in range(repeats))
        out[f"{name}_points_per_s"] = n / best
    return out


def _timed(fn, x, tau) -> float:
    t = time.perf_counter()
    fn(x, tau)
    return time.perf_counter() - t


class _Pause(Exception):
    """Raised at a checkpoint once a chunk's time is up (see ``--chunk-minutes``)."""


def _scorer(args, config, grid, truth, system):
    """``on_step`` callback: score on the 51^3 sub-grid every ``--eval-every`` steps, and
    stop at a checkpoint after ``--chunk-minutes``."""
    import neural
    from reachbench.core.grid import Grid

    sub = tuple(slice(None, None, 2) for _ in range(3))
    coarse = Grid.from_axes([a[::2] for a in grid.axes], grid.periodic)
    curve_file = args.workdir / "curve.jsonl"
    started = time.perf_counter()

    def on_step(step: int, model) -> None:
        if args.eval_every and step % args.eval_every == 0 and step < config.total_steps:
            v = neural.NeuralValue(model).on_grid(coarse, [system.horizon]).final
            model.train()
            s = scores(truth[sub], v)
            row = {"step": step, **{k: s[k] for k in ("mse", "volume_error_pct", "false_safe_pct")}}
            with open(curve_file, "a") as fh:
                fh.write(json.dumps(row) + "\n")
            print(f"step {step}: " + ", ".join(f"{k}={v:.4g}" for k, v in row.items()),
                  file=sys.stderr, flush=True)
        chunk = args.chunk_minutes
        if chunk and step % config.checkpoint_every == 0 and step < config.total_steps \
                and time.perf_counter() - started > 60 * chunk:
            raise _Pause

    return on_step


def _train(args, system, grid, truth, config):
    """Train in ``--workdir``; ``None`` when a ``--chunk-minutes`` pause stopped it."""
    import neural

    if not args.resume:
        shutil.rmtree(args.workdir, ignore_errors=True)
    args.workdir.mkdir(parents=True, exist_ok=True)
    try:
        return neural.train(system, config, args.workdir, seed=args.seed, threads=args.threads,
                            progress=not args.no_progress, resume=args.resume,
                            on_step=_scorer(args, config, grid, truth, system))
    except _Pause:
        return None


def _trained(model_pt: Path):
    """A finished model from disk, with the training time and steps it recorded."""
    from types import SimpleNamespace

    import neural

    meta = json.loads((model_pt.parent / "config.json").read_text())
    config = neural.TrainingConfig.from_dict(meta["training"])
    return SimpleNamespace(model=neural.load_native(model_pt), config=config,
                           training_time=float(meta["training_time_s"]),
                           steps=int(meta["steps_done"]), final_loss=float(meta["final_loss"]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profile", default="quick")
    p.add_argument("--neural-set", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workdir", type=Path, default=Path("results/bench-neural-air3d"))
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--json", type=Path, default=None, help="write the numbers to this file")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--eval-every", type=int, default=0,
                   help="also score every N steps on the 51^3 sub-grid (tuning; not timed)")
    p.add_argument("--chunk-minutes", type=float, default=0,
                   help="tuning: stop at a checkpoint after this long and exit 75; "
                        "continue with --resume (so a long run can share the CPU lock)")
    p.add_argument("--resume", action="store_true", help="continue the run in --workdir")
    p.add_argument("--model", type=Path, default=None, metavar="MODEL_PT",
                   help="score this trained model.pt (e.g. from the results cache of a "
                        "`reachbench run`) instead of training; its recorded training time counts")
    args = p.parse_args(argv)

    import torch

    import neural
    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system

    torch.set_num_threads(args.threads)
    system = make_system("air3d")
    grid = Grid.for_system(system, 101)
    truth = ground_truth(system, grid, args.results).final
    overrides = dict(item.split("=", 1) for item in args.neural_set)
    config = neural.resolve_profile(args.profile, overrides)
    load_before = os.getloadavg()
    if args.model is not None:
        result = _trained(args.model)
        config = result.config
    else:
        result = _train(args, system, grid, truth, config)
        if result is None:
            print("paused at a checkpoint; continue with --resume", file=sys.stderr)
            return 75
    load_after = os.getloadavg()
    nv = neural.NeuralValue(result.model)
    started = time.perf_counter()
    approx = nv.on_grid(grid, [system.horizon]).final
    eval_time = time.perf_counter() - started
    numbers = {"training_time_s": result.training_time, "steps": result.steps,
               "final_loss": result.final_loss, "grid_eval_time_s": eval_time,
               **scores(truth, approx), **throughput(nv, system)}
    # The goals score the clamped value (NeuralValue's default, what a run reports);
    # the network as is, for the record:
    raw = neural.NeuralValue(result.model, project=False).on_grid(grid, [system.horizon]).final
    numbers["unclamped"] = scores(truth, raw)
    curve_file = (args.model.parent if args.model else args.workdir) / "curve.jsonl"
    curve = [json.loads(line) for line in curve_file.read_text().splitlines()] \
        if curve_file.exists() else []
    report = {"profile": args.profile, "overrides": overrides,
              "model": None if args.model is None else str(args.model), "seed": args.seed,
              "threads": args.threads, "resumed": args.resume, "config": config.to_dict(),
              "numbers": numbers, "curve": curve, "goals": GOALS,
              "load_average_before_after": [load_before, load_after],
              "machine": f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs",
              "torch": torch.__version__, "date": time.strftime("%Y-%m-%d %H:%M")}
    for key in ("training_time_s", "mse", "volume_error_pct", "false_safe_pct",
                "false_unsafe_pct", "value_points_per_s", "gradient_points_per_s"):
        goal = GOALS.get(key)
        flag = "" if goal is None else ("  ok" if numbers[key] <= goal else f"  MISSES goal {goal:g}")
        print(f"{key:24s} {numbers[key]:.4g}{flag}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2, default=str) + "\n")
    print("network as is (no min(V, l) clamp): " + ", ".join(
        f"{k} {numbers['unclamped'][k]:.4g}" for k in ("mse", "volume_error_pct", "false_safe_pct")))
    met = all(numbers[k] <= v for k, v in GOALS.items())
    print("all goals met" if met else "some goals missed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
