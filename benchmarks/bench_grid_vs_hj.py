"""Air3D at 101^3 to T = 1: reachbench's grid solver against hj_reachability.

Both solve the same discretisation (same grid, accuracy preset, CFL 0.75, global
Lax-Friedrichs, VI clamp ``V <- min(V, l)`` after each full RK step) in the same
run on the same machine. Compilation is kept out of both timings (a warm-up solve
first). hj_reachability runs in a subprocess per precision because JAX's x64 mode
is process-wide.

    python benchmarks/bench_grid_vs_hj.py                       # all presets, both precisions
    python benchmarks/bench_grid_vs_hj.py --presets very_high --precisions float64

Needs the optional peer: ``pip install -e '.[peers]'`` (hj-reachability, jax).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

PRESETS = ("low", "medium", "high", "very_high")


def ours(preset: str, dtype: str, n: int, horizon: float) -> tuple[float, np.ndarray]:
    import gridsolver as gs
    from reachbench import Grid, make_system

    system = make_system("air3d")
    grid = Grid.for_system(system, n)
    settings = gs.SolverSettings.with_accuracy(preset, dtype=dtype)
    gs.solve(system, Grid.for_system(system, 9), [0.0, 0.01], settings)  # compile
    start = time.perf_counter()
    vf = gs.solve(system, grid, [0.0, horizon], settings)
    return time.perf_counter() - start, vf.final.astype(np.float64)


def peer_worker(dtype: str, presets: list[str], n: int, horizon: float, out_dir: str) -> None:
    """Runs in a subprocess: time hj_reachability, save its values, print JSON."""
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")
    import hj_reachability as hj
    import jax.numpy as jnp

    from reachbench import make_system

    s = make_system("air3d")

    class Air3d(hj.ControlAndDisturbanceAffineDynamics):
        # The peer needs its own definition of the dynamics; it mirrors reachbench's.
        def __init__(self):
            w = s.omega_max
            box = hj.sets.Box(jnp.array([-w]), jnp.array([w]))
            super().__init__("max", "min", box, box)

        def open_loop_dynamics(self, state, time):
            return jnp.array([-s.v_e + s.v_p * jnp.cos(state[2]), s.v_p * jnp.sin(state[2]), 0.0])

        def control_jacobian(self, state, time):
            return jnp.array([[state[1]], [-state[0]], [-1.0]])

        def disturbance_jacobian(self, state, time):
            return jnp.array([[0.0], [0.0], [1.0]])

    domain = hj.sets.Box(np.array(s.domain.lo), np.array(s.domain.hi))
    grid = hj.Grid.from_lattice_parameters_and_boundary_conditions(domain, (n, n, n), periodic_dims=2)
    target = jnp.linalg.norm(grid.states[..., :2], axis=-1) - s.beta
    results = {}
    for preset in presets:
        settings = hj.SolverSettings.with_accuracy(
            preset, value_postprocessor=lambda t, v: jnp.minimum(v, target))
        dynamics = Air3d()
        hj.solve(settings, dynamics, grid, np.array([0.0, -0.01]), target,
                 progress_bar=False).block_until_ready()  # compile
        start = time.perf_counter()
        values = hj.solve(settings, dynamics, grid, np.array([0.0, -horizon]), target,
                          progress_bar=False)
        values.block_until_ready()
        results[preset] = time.perf_counter() - start
        np.save(os.path.join(out_dir, f"hj_{preset}_{dtype}.npy"), np.asarray(values[-1], np.float64))
    print(json.dumps(results))


def run_peer(dtype: str, presets: list[str], n: int, horizon: float, out_dir: str):
    cmd = [sys.executable, __file__, "--peer-worker", dtype, "--presets", ",".join(presets),
           "--grid", str(n), "--horizon", str(horizon), "--scratch", out_dir]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"hj_reachability worker failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--presets", default=",".join(PRESETS))
    parser.add_argument("--precisions", default="float64,float32")
    parser.add_argument("--grid", type=int, default=101)
    parser.add_argument("--horizon", type=float, default=1.0)
    parser.add_argument("--json", type=Path, default=None, help="also write the rows as JSON")
    parser.add_argument("--peer-worker", default=None, help=argparse.SUPPRESS)
    parser.add_argument("--scratch", default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    presets = args.presets.split(",")
    if args.peer_worker:
        peer_worker(args.peer_worker, presets, args.grid, args.horizon, args.scratch)
        return
    try:
        import hj_reachability  # noqa: F401
        have_peer = True
    except ImportError:
        have_peer = False
        print("hj_reachability is not installed (pip install -e '.[peers]'): timing reachbench only")
    print(f"Air3D {args.grid}^3, T={args.horizon}, {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, {time.strftime('%Y-%m-%d')}")
    rows = []
    with tempfile.TemporaryDirectory() as scratch:
        for dtype in args.precisions.split(","):
            peer_times = run_peer(dtype, presets, args.grid, args.horizon, scratch) if have_peer else {}
            for preset in presets:
                t_ours, v_ours = ours(preset, dtype, args.grid, args.horizon)
                row = {"preset": preset, "dtype": dtype, "ours_s": t_ours,
                       "brt_ours": float((v_ours <= 0).mean())}
                if have_peer:
                    v_hj = np.load(os.path.join(scratch, f"hj_{preset}_{dtype}.npy"))
                    diff = v_ours - v_hj
                    row.update(hj_s=peer_times[preset], speedup=peer_times[preset] / t_ours,
                               rms_diff=float(np.sqrt(np.mean(diff**2))),
                               max_diff=float(np.abs(diff).max()), brt_hj=float((v_hj <= 0).mean()))
                rows.append(row)
                print(_format(row), flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))


def _format(row: dict) -> str:
    text = f"{row['preset']:>9s} {row['dtype']}: reachbench {row['ours_s']:7.2f} s"
    if "hj_s" in row:
        text += (f" | hj_reachability {row['hj_s']:7.2f} s | speed-up {row['speedup']:5.1f}x"
                 f" | RMS diff {row['rms_diff']:.1e} | max diff {row['max_diff']:.1e}"
                 f" | BRT {100 * row['brt_ours']:.3f}% vs {100 * row['brt_hj']:.3f}%")
    return text


if __name__ == "__main__":
    main()
