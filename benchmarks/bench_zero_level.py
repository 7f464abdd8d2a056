"""The reference's zero-level error bar against analytic zero levels (issue 21).

For each case: the grid reference (WENO5, ``very_high``) and its two coarse solves
(about 2/3 and 4/9 of the nodes per axis, as ``--reference-check`` makes them, all
cached under ``--results``), the estimate of
:func:`reachbench.evaluation.resolution.zero_level.zero_level_error` at τ = T, and the truth:

* closed forms (integrator1d/2d, advection2d, reachavoid1d): ``|V_h - V|`` at the
  reference's own zero-level points (surface-weighted RMS, and the maximum);
* Air3D: ``|V_h|`` at the analytic barrier's points (``tests/analytic/air3d_barrier.py``,
  by characteristics, thinned to one point per 0.02-cube: about uniform in area), on
  the barrier sheet (the semipermeable surface); again without the points whose
  ``|V_h|`` stalls between the two finest grids (not on the zero level, 0.7 % of the
  sheet); and on barrier + target sheets without them.

Usage::

    OMP_NUM_THREADS=1 python benchmarks/bench_zero_level.py [--air3d 101,151] [--threads 1]

Prints a markdown table (and writes it to ``--out`` when given).
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "analytic"))

CLOSED_FORMS = [("integrator1d", "brt", n, {}) for n in (101, 201)] + \
    [("integrator2d", "brt", n, {}) for n in (41, 81)] + \
    [("advection2d", "brs", n, {"cfl": 0.5}) for n in (32, 48)] + \
    [("reachavoid1d", "brat", n, {}) for n in (201, 401)]


def _weighted(e, w):
    return float(np.sqrt(np.sum(w * e**2) / np.sum(w))), float(np.abs(e).max())


def _levels(store, system, n, problem, settings, times):
    """The cached reference and its two coarse solves; their solve times."""
    from reachbench import Grid
    from reachbench.harness.runners.grid import cached_solve, coarse_solutions

    fine, _, _ = cached_solve(store, system, Grid.for_system(system, n), times, settings,
                              problem)
    coarse = coarse_solutions(store, system, fine.grid, times, settings, problem, levels=2)
    return fine, coarse, [vf.metadata["wall_time_s"] for vf in (fine, *coarse)]


def _estimate(fine, coarse):
    from reachbench.evaluation.resolution.reference_error import estimate_reference_error

    return estimate_reference_error(fine, coarse)


def closed_form_rows(store, threads):
    """One row per closed-form case: the truth at the reference's zero-level points."""
    import gridsolver as gs
    from reachbench import make_system
    from reachbench.evaluation.resolution.zero_level import lagrange_at, zero_level_points

    rows = []
    for name, problem, n, kw in CLOSED_FORMS:
        s = make_system(name)
        st = gs.SolverSettings.with_accuracy("very_high", threads=threads, **kw)
        fine, coarse, times = _levels(store, s, n, problem, st, (0.0, s.horizon))
        est = _estimate(fine, coarse)
        pts, w = zero_level_points(fine.final, fine.grid)
        exact = np.asarray(s.exact_value(tuple(pts.T), s.horizon, problem, np), float)
        rms, mx = _weighted(lagrange_at(fine.final, fine.grid, pts) - exact, w)
        rows.append((f"{name} {n} ({problem})", rms, mx, est, times, len(pts)))
    return rows


def barrier(store, threads, witness_n, path):
    """The analytic barrier sample (cached in ``path``), its envelope taken with the
    ``witness_n``^3 grid solution."""
    import air3d_barrier as ab

    if path.exists():
        d = np.load(path)
        return ab.BarrierSample(d["points"], d["normals"], d["kind"])
    import gridsolver as gs
    from reachbench import make_system

    s = make_system("air3d")
    st = gs.SolverSettings.with_accuracy("very_high", threads=threads)
    witness, _, _ = _levels(store, s, witness_n, "brt", st, np.linspace(0, 1, 11))
    sample = ab.candidates(s)
    inside = np.all(np.abs(sample.points[:, :2]) <= s.extent, axis=1)
    sample = sample.subset(inside)
    values, slope = ab.grid_values(witness, sample.points)
    env = ab.envelope(sample, values, slope)
    env = env.subset(ab.thin(env.points, 0.02))
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, points=env.points, normals=env.normals, kind=env.kind)
    return env


def air3d_rows(store, threads, sizes, path):
    """Two rows per Air3D size: the truth on the barrier sheet, and on barrier + target."""
    import air3d_barrier as ab
    import gridsolver as gs
    from reachbench import make_system

    s = make_system("air3d")
    st = gs.SolverSettings.with_accuracy("very_high", threads=threads)
    sample = barrier(store, threads, max(sizes), path)
    sheet = sample.kind == ab.BARRIER
    both = np.isin(sample.kind, (ab.BARRIER, ab.TARGET))  # the sheets that converge
    runs = {}
    for n in sorted(sizes):
        fine, coarse, times = _levels(store, s, n, "brt", st, np.linspace(0, 1, 11))
        runs[n] = (_estimate(fine, coarse), times, ab.grid_values(fine, sample.points)[0])
    # points not on the zero level: |V_h| above 3e-3 that does not fall by 5 % between
    # the two finest grids (the grid converges; such a point has V != 0)
    finest = sorted(runs)[-2:]
    stalled = np.zeros(len(sample.points), bool)
    if len(finest) == 2:
        a, b = (np.abs(runs[n][2]) for n in finest)
        stalled = (b > 3e-3) & (b > 0.95 * a)
    rows = []
    for n, (est, times, err) in runs.items():
        for label, keep in (("barrier sheet", sheet),
                            ("barrier sheet, stalled points left out", sheet & ~stalled),
                            ("barrier + target, stalled left out", both & ~stalled)):
            e = err[keep]
            rows.append((f"air3d {n}^3, {label} ({keep.sum()} pts)",
                         float(np.sqrt(np.mean(e**2))), float(np.abs(e).max()), est, times,
                         est.zero_level_points))
    return rows


def table(rows) -> str:
    """The markdown table of ``rows``."""
    head = ("| case | true RMS | true max | estimate RMS | ratio | estimate max | ratio | "
            "order used | observed order, correlation | solve s: reference / coarse |")
    out = [head, "|" + "---|" * 10]
    for case, rms, mx, est, times, _ in rows:
        out.append(f"| {case} | {rms:.3g} | {mx:.3g} | {est.zero_level_rms:.3g} | "
                   f"{est.zero_level_rms / rms:.2f} | {est.zero_level_max:.3g} | "
                   f"{est.zero_level_max / mx:.2f} | {est.zero_level_order:.3g} | "
                   f"{est.zero_level_observed:.3g}, {est.zero_level_correlation:.2f} | "
                   f"{times[0]:.2f} / {times[1]:.2f} + {times[2]:.2f} |")
    return "\n".join(out)


def main(argv=None) -> int:
    """Run the cases, print the table (and write it to ``--out``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--air3d", default="101,151", help="Air3D sizes ('' for none)")
    parser.add_argument("--no-closed-forms", action="store_true")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--results", default=os.environ.get("REACHBENCH_RESULTS", "results"))
    parser.add_argument("--barrier", default=None,
                        help="cached barrier sample (default: RESULTS/cache/air3d_barrier_N.npz)")
    parser.add_argument("--out", default=None, help="also write the table here")
    args = parser.parse_args(argv)
    from reachbench.harness.store import ResultStore

    store = ResultStore(Path(args.results) / "cache")
    started = time.perf_counter()
    rows = [] if args.no_closed_forms else closed_form_rows(store, args.threads)
    sizes = [int(x) for x in args.air3d.split(",") if x]
    if sizes:
        path = Path(args.barrier or store.root / f"air3d_barrier_{max(sizes)}.npz")
        rows += air3d_rows(store, args.threads, sizes, path)
    text = table(rows)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = os.getloadavg()
    text += (f"\n\n{stamp}, {platform.node()} ({os.cpu_count()} CPU cores), load "
             f"{load[0]:.1f}/{load[1]:.1f}/{load[2]:.1f}, {args.threads} thread(s), "
             f"{time.perf_counter() - started:.0f} s; solve times are the cached entries' own")
    print(text)
    if args.out:
        Path(args.out).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
