"""Benchmark: the cost of one rollout step of a 3 x 512 network, against its FLOP bound.

One Euler step of a neural rollout asks the network for ``grad_x V`` at every live
state: a forward pass and the input gradient, six ``width x width`` matmuls for three
hidden layers of 512, about ``FLOPS = 2 * (2 * depth - ... )`` -- counted exactly by
:func:`flops_per_state` -- plus the elementwise sine/cosine work. This measures the
seconds per state-step of ``NeuralValue.gradient`` (what ``simulate`` calls) for a
few batch sizes, on ``--threads`` threads, both wall time and process CPU time (on a
loaded machine the CPU time is the honest per-core cost; the wall time is not), and
the sustained GFLOP/s that implies.

The model is the published 9-D DeepReach run folder when it is there
(``../shared/models/deepreach-verification/multivehiclecollisionavoidtube``), else a
synthetic Air3D 3 x 512 network (the cost does not depend on the weights); ``$DEEPREACH_RUN``
names another run folder::

    python benchmarks/bench_rollout_step.py --threads 1 --batch 1024 4096 65536
    python benchmarks/bench_rollout_step.py --threads 1 --states 2000 --breakdown 1.0

Prints one JSON object (also written to ``--json``) with ``uptime``'s load beside
every number.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from rates import flops_per_state  # noqa: E402

#: The published 9-D run folder (``$DEEPREACH_RUN`` names another).
RUN_9D = Path(os.environ.get("DEEPREACH_RUN") or Path(__file__).resolve().parents[1] / ".." /
              "shared" / "models" / "deepreach-verification" / "multivehiclecollisionavoidtube")


def load_model(results: Path):
    """``(model, system, label)``: the 9-D run folder's network, else a synthetic 3 x 512."""
    from reachbench.core.systems import make_system

    if RUN_9D.is_dir():
        from neural.io.deepreach.folder import load_run_folder

        run = load_run_folder(RUN_9D)
        return run.model, make_system(run.system_name, run.overrides), "multivehicle9d (published)"
    import neural
    from benchmarks.bench_verify_checkpoint import synthetic_checkpoint

    system = make_system("air3d")
    path = results / "bench-3x512.pth"
    path.parent.mkdir(parents=True, exist_ok=True)
    synthetic_checkpoint(path)
    return neural.load_deepreach(path, system), system, "air3d (synthetic 3x512)"


def time_step(nv, x, tau: float, repeats: int) -> tuple[float, float]:
    """Best wall and CPU seconds of one ``gradient`` call over all of ``x``."""
    nv.gradient(x[: min(len(x), 256)], tau)  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        nv.gradient(x, tau)
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


#: torch operators of a gradient query, by what they do (the rest: encoding, copies).
MATMULS = ("aten::addmm", "aten::mm", "aten::matmul")
ACTIVATIONS = ("aten::sin", "aten::sin_", "aten::cos", "aten::cos_", "aten::mul", "aten::mul_")


def breakdown(system, model, x0, horizon: float, dt: float, threads: int = 1) -> dict:
    """Where a rollout's microseconds go, per simulated state-step (issue 27).

    ``simulate`` with early stop from ``x0``, timed twice: once with process-CPU timers
    around the controller's gradient query and the early-stop bookkeeping (the
    tracker's observe/store/take and the spatial re-sort), once under ``torch.profiler``
    for the split of the gradient's torch operators into matmuls, activations (sine,
    cosine and their scalings) and the rest (encoding, copies). What is left of the
    gradient query is Python and the float64 <-> float32 conversions; what is left of the
    whole is the Euler update (the inputs, the dynamics, the wrap) and the loop's Python.
    """
    import collections

    import torch
    from torch.profiler import ProfilerActivity, profile

    import reachbench.evaluation.rollouts.simulation as sim
    from neural.inference import NeuralValue
    from reachbench.evaluation.rollouts.outcomes import Tracker
    from reachbench.evaluation.rollouts.query import AsIs

    spent = collections.Counter()

    def timed(name, fn):
        def wrapper(*args, **kw):
            c0 = time.process_time()
            try:
                return fn(*args, **kw)
            finally:
                spent[name] += time.process_time() - c0
        return wrapper

    nv = NeuralValue(model, threads=threads)
    nv.gradient = timed("gradient", nv.gradient)
    ctrl = AsIs(nv)
    saved = {n: getattr(Tracker, n) for n in ("observe", "store", "take")}
    key = sim._spatial_key
    try:
        for n, fn in saved.items():
            setattr(Tracker, n, timed("bookkeeping", fn))
        sim._spatial_key = timed("bookkeeping", key)
        c0 = time.process_time()
        res = sim.simulate(system, x0, ctrl, ctrl, horizon=horizon, dt=dt, early_stop=True)
        total = time.process_time() - c0
    finally:
        for n, fn in saved.items():
            setattr(Tracker, n, fn)
        sim._spatial_key = key
    grad_s, book_s = spent["gradient"], spent["bookkeeping"]  # before the profiled pass
    t0 = time.perf_counter()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        sim.simulate(system, x0, ctrl, ctrl, horizon=horizon, dt=dt, early_stop=True)
    wall = time.perf_counter() - t0
    ops = collections.Counter()
    for event in prof.key_averages():
        kind = ("matmuls" if event.key in MATMULS else
                "activations" if event.key in ACTIVATIONS else "other_torch")
        ops[kind] += event.self_cpu_time_total * 1e-6
    steps = int(res.steps_simulated.sum())
    per = 1e6 / steps
    # the profiler's clock is the wall: its shares of the profiled pass, applied to the
    # CPU time of the timed pass (a loaded machine stretches both alike)
    share = {k: ops.get(k, 0.0) / wall for k in ("matmuls", "activations", "other_torch")}
    out = {"states": len(x0), "steps_simulated": steps,
           "share_simulated": steps / (len(x0) * round(horizon / dt)),
           "us_per_simulated_step": total * per, "gradient_us": grad_s * per,
           "early_stop_bookkeeping_us": book_s * per,
           "euler_update_and_loop_python_us": (total - grad_s - book_s) * per,
           "threads": threads}
    for k, v in share.items():
        out[f"{k}_us"] = v * total * per
    out["gradient_python_and_conversions_us"] = out["gradient_us"] - sum(
        out[f"{k}_us"] for k in share)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--states", type=int, default=16_384, help="states per step")
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096, 16_384, 65_536])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--breakdown", type=float, default=None, metavar="HORIZON",
                   help="instead: where a rollout's microseconds go, from --states uniform "
                        "states marked safe, over HORIZON with dt 0.0025")
    args = p.parse_args(argv)

    import torch

    from neural.inference import NeuralValue

    torch.set_num_threads(args.threads)
    model, system, label = load_model(args.results)
    shapes = [tuple(layer.weight.shape) for layer in model.net.linears]
    flops = flops_per_state(shapes)
    x = np.random.default_rng(0).uniform(system.domain.lo, system.domain.hi,
                                         (args.states, system.state_dim))
    if args.breakdown is not None:
        nv = NeuralValue(model, threads=args.threads)
        x0 = x[nv.value(x, args.breakdown, outside="extrapolate") > 0]
        out = {"model": label, "load_before": os.getloadavg(),
               **breakdown(system, model, x0, args.breakdown, 0.0025, args.threads),
               "load_after": os.getloadavg()}
        print(json.dumps(out, indent=2))
        return 0
    out = {"model": label, "layers": shapes, "flops_per_state_step": flops,
           "threads": args.threads, "states": args.states, "cpus": os.cpu_count(),
           "load_before": os.getloadavg(), "batches": []}
    for batch in args.batch:
        nv = NeuralValue(model, threads=args.threads, batch_size=batch, grad_batch=batch)
        wall, cpu = time_step(nv, x, 0.5 * system.horizon, args.repeats)
        out["batches"].append({
            "batch": batch, "wall_us_per_state_step": 1e6 * wall / args.states,
            "cpu_us_per_state_step": 1e6 * cpu / args.states,
            "gflops_per_cpu_second": flops * args.states / cpu / 1e9,
            "load": os.getloadavg()[0]})
    text = json.dumps(out, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    sys.exit(main())
