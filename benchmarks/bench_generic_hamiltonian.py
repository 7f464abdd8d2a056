"""Air3D, WENO5/TVD-RK3: the fused kernel against the generic path (numpy and torch Hamiltonian).

The generic path (:mod:`gridsolver.generic`) is what a system without a compiled form
gets, e.g. an adapted DeepReach class whose methods take torch tensors. Three variants
of the same discretisation, in the same run, round-robin (so a change of machine load
hits all three alike), per thread count:

* ``compiled``: the generated fused numba kernel;
* ``generic-numpy``: Air3D forced onto the generic path (``SolverSettings(kernel="generic")``),
  its control-affine Hamiltonian evaluated by numpy over the whole grid;
* ``generic-torch``: Air3D declared ``array_module = "torch"``, the same formula on tensors
  sharing the solver's buffers.

Reports the wall time per full RK step (median over repeats), the ratio to the compiled
kernel, and where the generic path's time goes inside a stage (derivative+dissipation
pass, Hamiltonian, update+clamp, ghost fill), timed with ``perf_counter`` around each piece.

    python benchmarks/bench_generic_hamiltonian.py                 # 101^3, threads 1 and 2
    python benchmarks/bench_generic_hamiltonian.py --n 51 --steps 4 --repeats 2 --threads 1
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
from dataclasses import dataclass
from typing import ClassVar

VARIANTS = ("compiled", "generic-numpy", "generic-torch")


def _systems():
    from reachbench.core.systems import Air3D

    @dataclass(frozen=True)
    class TorchAir3D(Air3D):
        name: ClassVar[str] = "air3d_torch"
        array_module: ClassVar[str] = "torch"

    return {"compiled": (Air3D(), "auto"), "generic-numpy": (Air3D(), "generic"),
            "generic-torch": (TorchAir3D(), "auto")}


def _marcher(variant: str, n: int, threads: int):
    import gridsolver as gs
    from gridsolver.solver import _Marcher
    from reachbench import Grid

    system, kernel = _systems()[variant]
    settings = gs.SolverSettings.with_accuracy("very_high", threads=threads, kernel=kernel)
    marcher = _Marcher(system, Grid.for_system(system, n), settings, "brt",
                       gs.generic.uses_generic(system, settings))
    marcher.step(1e-9)  # compile (or load) outside the timing
    return marcher


def _timed_fill(marcher, profile: dict):
    fill = marcher._fill

    def timed(padded):
        start = time.perf_counter()
        fill(padded)
        profile["ghost fill"] = profile.get("ghost fill", 0.0) + time.perf_counter() - start

    marcher._fill = timed


def run(n: int, steps: int, repeats: int, threads: list[int]) -> dict:
    import numba
    import torch

    dt = 1e-3  # below Air3D's CFL step at 101^3; the step cost does not depend on dt
    results = {}
    for t in threads:
        numba.set_num_threads(t)
        torch.set_num_threads(t)
        marchers = {v: _marcher(v, n, t) for v in VARIANTS}
        profiles = {v: {} for v in VARIANTS}
        for v, m in marchers.items():
            _timed_fill(m, profiles[v])
            if hasattr(m, "rhs_stage"):
                m.rhs_stage.profile = profiles[v]
        per_step = {v: [] for v in VARIANTS}
        for _ in range(repeats):
            for v, m in marchers.items():  # round-robin: load drifts hit every variant
                start = time.perf_counter()
                for _ in range(steps):
                    m.step(dt)
                per_step[v].append((time.perf_counter() - start) / steps)
        med = {v: statistics.median(s) for v, s in per_step.items()}
        total_steps = steps * repeats
        results[t] = {}
        for v in VARIANTS:
            parts = {k: 1e3 * s / total_steps for k, s in profiles[v].items()}
            # the rest of the mean step: the fused kernel itself, or the generic path's glue
            parts["rest"] = 1e3 * statistics.mean(per_step[v]) - sum(parts.values())
            results[t][v] = {"s_per_step": med[v], "ratio": med[v] / med["compiled"],
                             "all_s_per_step": per_step[v], "breakdown_ms_per_step": parts}
    return results


def _machine() -> dict:
    info = {"python": platform.python_version()}
    try:
        text = open("/proc/cpuinfo").read()
        info["model"] = next(line.split(":", 1)[1].strip() for line in text.splitlines()
                             if line.startswith("model name"))
        flags = set(next(line for line in text.splitlines() if line.startswith("flags")).split())
        info["avx2"], info["avx512f"] = "avx2" in flags, "avx512f" in flags
    except (OSError, StopIteration):
        pass
    return info


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=101, help="nodes per axis (default 101)")
    ap.add_argument("--steps", type=int, default=5, help="RK steps per timing (default 5)")
    ap.add_argument("--repeats", type=int, default=3, help="timings per variant (default 3)")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--json", help="also write the results here")
    args = ap.parse_args(argv)
    results = run(args.n, args.steps, args.repeats, args.threads)
    print(f"Air3D {args.n}^3, WENO5/RK3, float64; {_machine()}")
    for t, rows in results.items():
        print(f"\nthreads {t}:  variant          ms/step   x compiled   breakdown (ms/step)")
        for v, r in rows.items():
            parts = ", ".join(f"{k} {ms:.1f}" for k, ms in r["breakdown_ms_per_step"].items())
            print(f"            {v:<15} {1e3 * r['s_per_step']:8.1f}   {r['ratio']:9.2f}   {parts}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"n": args.n, "machine": _machine(), "results": results}, fh, indent=1)


if __name__ == "__main__":
    main()
