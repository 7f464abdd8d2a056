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
synthetic Air3D 3 x 512 network (the cost does not depend on the weights)::

    python benchmarks/bench_rollout_step.py --threads 1 --batch 1024 4096 65536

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

RUN_9D = Path(__file__).resolve().parents[1] / ".." / "shared" / "models" / \
    "deepreach-verification" / "multivehiclecollisionavoidtube"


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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--states", type=int, default=16_384, help="states per step")
    p.add_argument("--batch", type=int, nargs="+", default=[1024, 4096, 16_384, 65_536])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    import torch

    from neural.inference import NeuralValue

    torch.set_num_threads(args.threads)
    model, system, label = load_model(args.results)
    shapes = [tuple(layer.weight.shape) for layer in model.net.linears]
    flops = flops_per_state(shapes)
    x = np.random.default_rng(0).uniform(system.domain.lo, system.domain.hi,
                                         (args.states, system.state_dim))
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
