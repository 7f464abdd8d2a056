"""Benchmark: threads on a busy machine -- 1, 2 and auto threads, with and without a wait policy.

On a loaded machine two torch threads ran a rollout step 4-5x slower than one (issue
27). This measures, for ``--threads`` 1, 2 and ``auto`` (:func:`reachbench.core.threads.choose`)
and with the OpenMP wait policy left at libgomp's default or set to PASSIVE
(:func:`reachbench.core.threads.apply_wait_policy`):

* ``step``: one rollout step of a 3 x 512 network, ``NeuralValue.gradient`` on
  ``--states`` states (a synthetic Air3D 3 x 512 DeepReach checkpoint; the cost does not
  depend on the weights), median and best wall seconds of ``--repeats`` calls;
* ``grid``: a small grid solve (Air3D on ``--grid`` nodes per axis, compilation
  excluded: the solver's own ``wall_time_s``), median of ``--grid-repeats``.

Each variant runs in a fresh subprocess (libgomp reads its environment when torch or
numba loads it). The variants run twice: on the machine as it is, then with ``--load``
busy-looping processes of its own (killed at the end). Each number has the 1-minute
load (``os.getloadavg``) beside it, and each is also given as a ratio to the best
fixed choice (1 or 2 threads, either policy) of the same phase: the rule to keep is the
one within 1.2x of it in both phases. Prints a table and JSON (also ``--json``)::

    python benchmarks/bench_threads.py --load 1 --json results/bench-threads.json
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
POLICIES = ("default", "passive")
THREADS = ("1", "2", "auto")
#: Environment a variant must not inherit: the user's (or the test runner's) thread and wait
#: settings would make every variant the same.
CLEARED = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS", "OMP_WAIT_POLICY",
           "GOMP_SPINCOUNT", "KMP_BLOCKTIME", "REACHBENCH_WAIT_POLICY")


def _spin(stop) -> None:
    """A busy loop until ``stop`` is set: one core's worth of load."""
    x = 0
    while not stop.is_set():
        for _ in range(100_000):
            x += 1


def worker(args) -> dict:
    """One variant, in this (fresh) process: the step and the grid solve on ``args.threads``."""
    sys.path[:0] = [str(ROOT), str(HERE)]
    from reachbench.core import threads as policy

    if args.threads == "auto":
        choice = policy.choose(None)
    else:
        choice = policy.choose(int(args.threads))
    n = choice.threads

    import numba
    import numpy as np
    import torch

    torch.set_num_threads(n)
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
    import gridsolver as gs
    import neural
    from neural.inference import NeuralValue

    from bench_verify_checkpoint import synthetic_checkpoint
    from reachbench import Grid, make_system

    system = make_system("air3d")
    ckpt = Path(args.results) / "bench-threads-3x512.pth"
    ckpt.parent.mkdir(parents=True, exist_ok=True)
    if not ckpt.exists():
        synthetic_checkpoint(ckpt)
    model = neural.load_deepreach(ckpt, system)
    nv = NeuralValue(model, threads=n, batch_size=args.states, grad_batch=args.states)
    x = np.random.default_rng(0).uniform(system.domain.lo, system.domain.hi,
                                         (args.states, system.state_dim))
    tau = 0.5 * system.horizon
    nv.gradient(x, tau)  # warm-up: the thread pool, the allocator
    wall, cpu = [], []
    for _ in range(args.repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        nv.gradient(x, tau)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    step_load = os.getloadavg()[0]

    settings = gs.SolverSettings.with_accuracy("very_high", threads=n)
    grid = Grid.for_system(system, args.grid)
    gs.solve(system, Grid.for_system(system, 9), [0.0, 0.01], settings)  # compile / load cache
    solves = []
    for _ in range(args.grid_repeats):
        solves.append(gs.solve(system, grid, [0.0, args.grid_horizon], settings,
                               save_times="last").metadata["wall_time_s"])
    return {"threads_asked": args.threads, "threads": n, "policy": args.policy,
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
            "choice": choice.to_dict(),
            "step_s_median": statistics.median(wall), "step_s_best": min(wall),
            "step_cpu_s_median": statistics.median(cpu), "step_load": step_load,
            "grid_s_median": statistics.median(solves), "grid_s_best": min(solves),
            "grid_load": os.getloadavg()[0]}


def run_variant(threads: str, policy: str, args) -> dict:
    """One variant in a fresh interpreter, with only its own wait policy in the environment."""
    sys.path.insert(0, str(ROOT))
    from reachbench.core.threads import apply_wait_policy

    env = {k: v for k, v in os.environ.items() if k not in CLEARED}
    if policy == "passive":
        apply_wait_policy(env)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, __file__, "--worker", "--threads", threads, "--policy", policy,
           "--states", str(args.states), "--repeats", str(args.repeats), "--grid", str(args.grid),
           "--grid-repeats", str(args.grid_repeats), "--grid-horizon", str(args.grid_horizon),
           "--results", str(args.results)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"variant threads={threads} policy={policy} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def ratios(rows: list[dict]) -> None:
    """Each row's times over the best fixed choice's (1 or 2 threads, either policy)."""
    for key in ("step_s_median", "grid_s_median"):
        best = min(r[key] for r in rows if r["threads_asked"] != "auto")
        for r in rows:
            r[key.replace("_s_median", "_vs_best_fixed")] = r[key] / best


def phase(name: str, extra: int, args) -> dict:
    stop = mp.Event()
    spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(extra)]
    for p in spinners:
        p.start()
    try:
        if extra:
            time.sleep(args.settle)  # let the 1-minute load average see the spinners
        load0 = os.getloadavg()[0]
        rows = [run_variant(t, pol, args) for pol in args.policies for t in args.threads_list]
    finally:
        stop.set()
        for p in spinners:
            p.join(5)
            if p.is_alive():
                p.kill()
    ratios(rows)
    return {"phase": name, "extra_busy_processes": extra, "load_at_start": load0, "rows": rows}


def table(phases: list[dict]) -> str:
    lines = ["| phase | policy | threads | step s (median) | vs best fixed | load | grid s | "
             "vs best fixed | load |", "|---|---|---|---|---|---|---|---|---|"]
    for ph in phases:
        for r in ph["rows"]:
            asked = r["threads_asked"] + (f" (={r['threads']})" if r["threads_asked"] == "auto"
                                          else "")
            lines.append(f"| {ph['phase']} | {r['policy']} | {asked} | {r['step_s_median']:.3f} | "
                         f"{r['step_vs_best_fixed']:.2f} | {r['step_load']:.2f} | "
                         f"{r['grid_s_median']:.3f} | {r['grid_vs_best_fixed']:.2f} | "
                         f"{r['grid_load']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--load", type=int, default=1,
                   help="busy-looping processes of the loaded phase (0: the machine as it is only)")
    p.add_argument("--states", type=int, default=4096, help="states per rollout step")
    p.add_argument("--repeats", type=int, default=5, help="timed steps per variant")
    p.add_argument("--grid", type=int, default=31, help="nodes per axis of the grid solve")
    p.add_argument("--grid-horizon", type=float, default=0.5)
    p.add_argument("--grid-repeats", type=int, default=3)
    p.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES)
    p.add_argument("--threads-list", nargs="+", default=list(THREADS), choices=THREADS)
    p.add_argument("--settle", type=float, default=20.0,
                   help="seconds the spinners run before the loaded phase starts")
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--threads", default="1", help=argparse.SUPPRESS)
    p.add_argument("--policy", default="default", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args)))
        return 0
    sys.path[:0] = [str(HERE), str(ROOT)]
    from rates import machine_info

    started = time.perf_counter()
    phases = [phase("as is", 0, args)]
    if args.load:
        phases.append(phase(f"+{args.load} busy", args.load, args))
    out = {"machine": machine_info(), "uptime": os.getloadavg(), "phases": phases,
           "seconds": time.perf_counter() - started}
    print(table(phases))
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
