"""Milliseconds a training step, with and without reusing freed memory (glibc malloc).

Each measurement runs in a fresh process (an allocator setting cannot be undone): the
profile's model and sampler on Air3D, ``--warmup`` steps, then ``--steps`` timed steps.
``without`` sets ``REACHBENCH_KEEP_FREED_MEMORY=0``; the modes alternate so that a drift of
the machine hits both alike.

    python benchmarks/bench_neural_step.py --rounds 3

Results: reports/BENCHMARKS.md, "Neural solver", "Training time".
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys


def _child(profile: str, steps: int, warmup: int, threads: int) -> None:
    import pathlib
    import tempfile
    import time

    import torch

    import neural
    from neural.device import keep_freed_memory
    from neural.training.trainer import _Run
    from reachbench.core.systems import make_system

    tuned = keep_freed_memory()
    torch.set_num_threads(threads)
    system = make_system("air3d")
    config = neural.resolve_profile(profile)
    with tempfile.TemporaryDirectory() as tmp:
        run = _Run(system, "brt", config, pathlib.Path(tmp), 0, torch.device("cpu"), {})
        run.step = config.total_steps // 2  # mid-curriculum: the full time window
        for _ in range(warmup):
            run._one_step()
        started, cpu = time.perf_counter(), os.times()
        for _ in range(steps):
            run._one_step()
        wall, after = time.perf_counter() - started, os.times()
    print(json.dumps({"tuned": tuned, "ms_per_step": 1000 * wall / steps,
                      "system_s": after.system - cpu.system, "user_s": after.user - cpu.user}))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profile", default="quick")
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--warmup", type=int, default=10)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        _child(args.profile, args.steps, args.warmup, args.threads)
        return 0
    rows = []
    for _ in range(args.rounds):
        for mode in ("without", "with"):
            env = dict(os.environ)
            env.pop("REACHBENCH_KEEP_FREED_MEMORY", None)
            if mode == "without":
                env["REACHBENCH_KEEP_FREED_MEMORY"] = "0"
            out = subprocess.run([sys.executable, __file__, "--child", "--profile", args.profile,
                                  "--steps", str(args.steps), "--warmup", str(args.warmup),
                                  "--threads", str(args.threads)],
                                 env=env, capture_output=True, text=True, check=True)
            row = {"mode": mode, **json.loads(out.stdout.strip().splitlines()[-1])}
            rows.append(row)
            print(f"{mode:8s} {row['ms_per_step']:6.1f} ms/step, system {row['system_s']:5.1f} s, "
                  f"user {row['user_s']:5.1f} s", flush=True)
    mean = {m: sum(r["ms_per_step"] for r in rows if r["mode"] == m) / args.rounds
            for m in ("without", "with")}
    print(f"mean: without {mean['without']:.1f} ms/step, with {mean['with']:.1f} ms/step "
          f"({mean['without'] / mean['with']:.2f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
