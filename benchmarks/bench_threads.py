"""Benchmark: threads on a busy machine -- 1, 2 and auto threads, with and without a wait policy.

On a loaded machine two torch threads ran a rollout step 4-5x slower than one (issue
27). This measures, for ``--threads`` 1, 2 and ``auto`` (:func:`reachbench.core.threads.choose`)
and with the OpenMP wait policy left at libgomp's default, set to PASSIVE, or decided by
reachbench's rule (``auto``: :func:`reachbench.core.threads.apply_wait_policy`, PASSIVE only
where another job holds a core as the phase starts; the row ``auto``/``auto`` is what a run
without ``--threads`` gets):

* ``step``: one rollout step of a 3 x 512 network, ``NeuralValue.gradient`` on
  ``--states`` states (a synthetic Air3D 3 x 512 DeepReach checkpoint; the cost does not
  depend on the weights), median and best wall seconds of ``--repeats`` calls;
* ``grid``: a small grid solve (Air3D on ``--grid`` nodes per axis, compilation
  excluded: the solver's own ``wall_time_s``), median of ``--grid-repeats``.

Each policy runs in fresh subprocesses (libgomp reads its environment when torch or
numba loads it), ``--rounds`` of them per phase, the thread counts measured in turn
inside each (torch and numba resize their pools; side by side, they see the same load),
the order rotated between rounds. Both phases run: the machine as it is, then with
``--load`` busy-looping processes of its own (killed at the end). Each number is the
median over the rounds, with the 1-minute load (``os.getloadavg``) beside it, and a
ratio to the best fixed choice (1 or 2 threads, either policy) of the same phase: the
rule to keep is the one within 1.2x of it in both phases. Prints a table and JSON (also
``--json``); about 4 minutes on 2 cores::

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
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
#: ``auto`` is reachbench's rule (:func:`reachbench.core.threads.apply_wait_policy`: PASSIVE
#: only where another job holds a core when the run starts), ``passive`` always PASSIVE.
POLICIES = ("default", "passive", "auto")
#: ``--policies ... spin``: libgomp spinning ~10k rounds before it sleeps, a middle way
#: to try where PASSIVE's wake-ups cost on an idle machine (not run by default).
SPIN = {"GOMP_SPINCOUNT": "10000"}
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


def _measure(nv, x, tau, gs, system, grid, settings, args) -> dict:
    """The step's and the grid solve's times on the threads already set."""
    nv.gradient(x, tau)  # warm-up: the (resized) thread pool, the allocator
    wall, cpu = [], []
    for _ in range(args.repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        nv.gradient(x, tau)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    step_load = os.getloadavg()[0]
    solves = [gs.solve(system, grid, [0.0, args.grid_horizon], settings,
                       save_times="last").metadata["wall_time_s"]
              for _ in range(args.grid_repeats)]
    return {"step_s": statistics.median(wall), "step_s_best": min(wall),
            "step_cpu_s": statistics.median(cpu), "step_load": step_load,
            "grid_s": statistics.median(solves), "grid_load": os.getloadavg()[0]}


def worker(args) -> list[dict]:
    """One policy in this (fresh) process: every thread count of ``--threads-list`` in turn.

    The wait policy must be in the environment before torch and numba load libgomp (the
    parent set it); the thread count can change in the process (torch and numba resize
    their pools), so the counts are measured side by side, under the same load.
    """
    sys.path[:0] = [str(ROOT), str(HERE)]
    from reachbench.core import threads as policy

    import numba
    import numpy as np
    import torch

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
    x = np.random.default_rng(0).uniform(system.domain.lo, system.domain.hi,
                                         (args.states, system.state_dim))
    tau = 0.5 * system.horizon
    grid = Grid.for_system(system, args.grid)
    rows = []
    for asked in args.threads_list:
        choice = policy.choose(None if asked == "auto" else int(asked))
        n = choice.threads
        torch.set_num_threads(n)
        numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
        settings = gs.SolverSettings.with_accuracy("very_high", threads=n)
        gs.solve(system, Grid.for_system(system, 9), [0.0, 0.01], settings)  # compile / cache
        nv = NeuralValue(model, threads=n, batch_size=args.states, grad_batch=args.states)
        rows.append({"threads_asked": asked, "threads": n, "policy": args.policy,
                     "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "unset"),
                     "gomp_spincount": os.environ.get("GOMP_SPINCOUNT", "unset"),
                     "choice": choice.to_dict(),
                     **_measure(nv, x, tau, gs, system, grid, settings, args)})
    return rows


def run_policy(policy: str, order: list[str], args) -> list[dict]:
    """One policy in a fresh interpreter, with only its own wait policy in the environment."""
    sys.path.insert(0, str(ROOT))
    from reachbench.core.threads import WAIT_POLICY, apply_wait_policy

    env = {k: v for k, v in os.environ.items() if k not in CLEARED}
    if policy == "passive":
        env.update(WAIT_POLICY)
    elif policy == "auto":
        apply_wait_policy(env)  # decided now, under this phase's load
    elif policy == "spin":
        env.update(SPIN)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    cmd = [sys.executable, __file__, "--worker", "--policy", policy, "--threads-list", *order,
           "--states", str(args.states), "--repeats", str(args.repeats), "--grid", str(args.grid),
           "--grid-repeats", str(args.grid_repeats), "--grid-horizon", str(args.grid_horizon),
           "--results", str(args.results)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
    if done.returncode != 0:
        raise RuntimeError(f"policy {policy} failed:\n{done.stderr}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def summarise(samples: list[dict]) -> list[dict]:
    """Median over the rounds of each (policy, threads), and its ratio to the best fixed one."""
    rows = []
    for pol in dict.fromkeys(s["policy"] for s in samples):
        for asked in THREADS:
            mine = [s for s in samples if s["policy"] == pol and s["threads_asked"] == asked]
            if not mine:
                continue
            rows.append({"policy": pol, "threads_asked": asked,
                         "threads": sorted({s["threads"] for s in mine}),
                         **{k: statistics.median(s[k] for s in mine)
                            for k in ("step_s", "step_cpu_s", "step_load", "grid_s",
                                      "grid_load")}})
    for key in ("step_s", "grid_s"):
        best = min(r[key] for r in rows if r["threads_asked"] != "auto")
        for r in rows:
            r[key.replace("_s", "_vs_best_fixed")] = r[key] / best
    return rows


def phase(name: str, extra: int, args) -> dict:
    stop = mp.Event()
    spinners = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(extra)]
    for p in spinners:
        p.start()
    samples = []
    try:
        if extra:
            time.sleep(args.settle)  # let the 1-minute load average see the spinners
        load0 = os.getloadavg()[0]
        for r in range(args.rounds):
            # rotate the order: a load that drifts during a round is spread over the variants
            order = args.threads_list[r % len(args.threads_list):] + \
                args.threads_list[:r % len(args.threads_list)]
            pols = args.policies if r % 2 == 0 else args.policies[::-1]
            for pol in pols:
                samples += [{**s, "round": r} for s in run_policy(pol, order, args)]
    finally:
        stop.set()
        for p in spinners:
            p.join(5)
            if p.is_alive():
                p.kill()
    return {"phase": name, "extra_busy_processes": extra, "load_at_start": load0,
            "rows": summarise(samples), "samples": samples}


def table(phases: list[dict]) -> str:
    lines = ["| phase | policy | threads | step s | vs best fixed | load | grid s | "
             "vs best fixed | load | step CPU s |", "|---|---|---|---|---|---|---|---|---|---|"]
    for ph in phases:
        for r in ph["rows"]:
            asked = r["threads_asked"] + (f" (={'/'.join(map(str, r['threads']))})"
                                          if r["threads_asked"] == "auto" else "")
            cells = [ph["phase"], r["policy"], asked]
            for what in ("step", "grid"):
                cells += [f"{r[what + '_s']:.3f}", f"{r[what + '_vs_best_fixed']:.2f}",
                          f"{r[what + '_load']:.2f}"]
            cells.append(f"{r['step_cpu_s']:.3f}")  # spinning shows here, whatever the load
            lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--load", type=int, default=1,
                   help="busy-looping processes of the loaded phase (0: the machine as it is only)")
    p.add_argument("--states", type=int, default=4096, help="states per rollout step")
    p.add_argument("--repeats", type=int, default=3, help="timed steps per variant and round")
    p.add_argument("--rounds", type=int, default=2, help="fresh processes per policy and phase")
    p.add_argument("--grid", type=int, default=31, help="nodes per axis of the grid solve")
    p.add_argument("--grid-horizon", type=float, default=0.5)
    p.add_argument("--grid-repeats", type=int, default=2)
    p.add_argument("--policies", nargs="+", default=list(POLICIES), choices=POLICIES + ("spin",))
    p.add_argument("--threads-list", nargs="+", default=list(THREADS), choices=THREADS)
    p.add_argument("--settle", type=float, default=20.0,
                   help="seconds the spinners run before the loaded phase starts")
    p.add_argument("--results", type=Path,
                   default=Path(tempfile.gettempdir()) / "reachbench-bench-threads",
                   help="where the synthetic checkpoint is written")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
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
