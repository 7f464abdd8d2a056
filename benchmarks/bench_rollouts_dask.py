"""Benchmark: one verification's rollouts in this process against N dask worker processes.

Rolls out the same uniform Air3D states with a synthetic ``depth x width`` sine network
(steering and playing the disturbance; the cost does not depend on the weights) with
:func:`reachbench.evaluation.rollouts.simulation.simulate` in this process, then with
:class:`reachbench.evaluation.distributed.pool.RolloutPool` on ``--workers`` local worker
processes: once cold (the cluster's start and the shipping of the weights included,
what ``reachbench run --rollout-workers N`` pays) and once warm. Checks that every
outcome is the same, and prints one JSON object with ``uptime``'s load before and after::

    python benchmarks/bench_rollouts_dask.py --states 20000 --width 128 --workers 2

Wall times only mean something on idle cores; on a shared machine the process CPU time
of the in-process run is printed beside its wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def _load() -> str:
    """``uptime``'s load averages (1, 5, 15 minutes)."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=20000)
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--depth", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--horizon", type=float, default=1.0)
    ap.add_argument("--dt", type=float, default=0.0025)
    args = ap.parse_args()

    import torch

    from neural.network.forms import ModelSpec, ValueModel
    from neural.inference import NeuralValue
    from reachbench import make_system
    from reachbench.evaluation.distributed.pool import RolloutPool
    from reachbench.evaluation.rollouts.sampling import sample_uniform
    from reachbench.evaluation.rollouts.simulation import simulate

    torch.manual_seed(0)
    torch.set_num_threads(1)
    system = make_system("air3d")
    nv = NeuralValue(ValueModel(system, "brt", ModelSpec(width=args.width, depth=args.depth)),
                     threads=1)
    x0 = sample_uniform(system, args.states, np.random.default_rng(0))
    kw = dict(horizon=args.horizon, dt=args.dt, early_stop=True)
    out = {"states": args.states, "network": f"{args.depth}x{args.width}", "dt": args.dt,
           "horizon": args.horizon, "workers": args.workers, "cores": os.cpu_count(),
           "load_before": _load()}
    t, c = time.perf_counter(), time.process_time()
    one = simulate(system, x0, nv, nv, **kw)
    out["one_process_s"] = time.perf_counter() - t
    out["one_process_cpu_s"] = time.process_time() - c
    t = time.perf_counter()
    with RolloutPool(workers=args.workers) as pool:
        cold = pool.simulate(system, x0, nv, nv, **kw)
        out["workers_cold_s"] = time.perf_counter() - t
        out["workers_cold_cpu_s"] = pool.worker_cpu_s
        t = time.perf_counter()
        warm = pool.simulate(system, x0, nv, nv, **kw)
        out["workers_warm_s"] = time.perf_counter() - t
        out["workers_warm_cpu_s"] = pool.worker_cpu_s - out["workers_cold_cpu_s"]
        out["blocks"], out["worker_processes_used"] = pool.blocks // 2, len(pool.worker_pids)
    for name in ("failed", "unverified", "min_target", "target_time", "steps_simulated"):
        a = getattr(one, name)
        for other in (cold, warm):
            assert np.array_equal(a, getattr(other, name), equal_nan=a.dtype.kind == "f"), name
    out["same_outcomes"] = True
    out["failures"] = int(one.failed.sum())
    out["load_after"] = _load()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
