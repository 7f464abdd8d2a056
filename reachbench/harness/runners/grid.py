"""The ``grid`` solver in a run: solve (or reuse the cached solve) and record it."""

from __future__ import annotations

import logging
import os
import time

from reachbench.harness.context import RunContext, SolverRecord
from reachbench.harness.integrity import private_copy
from reachbench.core.hashing import digest, source_hash, system_source_hash

log = logging.getLogger(__name__)


def settings_from_options(options):
    from gridsolver import SolverSettings

    return SolverSettings.with_accuracy(
        options.get("accuracy", "very_high"),
        dtype=options.get("dtype", "float64"),
        dissipation=options.get("dissipation", "global"),
        cfl=float(options.get("cfl", 0.75)),
        threads=options.get("threads"),
    )


def validate_options(request) -> None:
    """Scheme options, the problem and the memory estimate, before anything is written."""
    from gridsolver.generic import uses_generic
    from gridsolver.memory import check_memory
    from gridsolver.steps import check_steps

    from reachbench.core.errors import UsageError

    settings = settings_from_options(request.options)
    problem = request.options.get("problem") or request.system.default_problem
    if problem == "brat" and not request.system.has_obstacle:
        raise UsageError(f"--problem brat needs an obstacle, and {request.system.name} has none")
    n_saved = len(request.times) if request.options.get("save", "all") == "all" else 1
    check_memory(request.grid, settings, n_saved, generic=uses_generic(request.system, settings),
                 limit=None)
    check_steps(request.system, request.grid, request.times, settings,
                request.options.get("max_steps"))


def cache_spec(system, grid, times, settings, problem: str, save: str = "all") -> dict:
    """Everything that determines a grid solution (the cache key is its digest)."""
    import gridsolver

    solver_files = [os.path.join(os.path.dirname(gridsolver.__file__), f)
                    for f in sorted(os.listdir(os.path.dirname(gridsolver.__file__)))
                    if f.endswith(".py")]
    return {
        "solver": "grid",
        "solver_version": gridsolver.SOLVER_VERSION,
        "solver_source": source_hash(solver_files),
        "system": system.name,
        "system_source": system_source_hash(system),
        "parameters": system.parameters(),
        "grid": grid.to_dict(),
        "times": [float(t) for t in times],
        "settings": settings.to_dict(),
        "problem": problem,
        "save": save,
    }


def cached_solve(store, system, grid, times, settings, problem: str, *, save: str = "all",
                 use_cache: bool = True, progress=False):
    """``(vf, key, hit)``: the grid solution from ``store`` when cached, else solved (and stored).

    Shared by runs and benchmarks, so that both read and fill the same cache entries.
    """
    from gridsolver import solve

    spec = cache_spec(system, grid, times, settings, problem, save)
    key = digest(spec)

    def compute():
        started = time.perf_counter()
        vf = solve(system, grid, times, settings, problem=problem, progress=progress,
                   save_times=save)
        log.info("grid solve took %.2f s", time.perf_counter() - started)
        return vf

    if not use_cache:
        return compute(), key, False
    # Held from the lookup to the write: a second process asking for the same missing
    # entry (two runs side by side, a sweep's workers) waits and reads this one's result.
    vf, hit = store.get_or_compute("grid", spec, compute)
    return vf, key, hit


def coarse_shape(grid, level: int = 1) -> tuple[int, ...]:
    """About ``(2/3)**level`` of the nodes per axis, at least 5 (see :func:`coarse_solutions`)."""
    factor = (2.0 / 3.0) ** level
    # a non-periodic axis of n nodes has n - 1 intervals, a periodic one n
    return tuple(max(5, round(n * factor)) if per else max(5, round((n - 1) * factor) + 1)
                 for n, per in zip(grid.shape, grid.periodic))


def coarse_solutions(store, system, grid, times, settings, problem: str, *, levels: int = 1,
                     use_cache: bool = True, progress=False, hits: list | None = None) -> list:
    """The problem solved again on ``levels`` coarser grids: the reference's own error bar.

    Level ``k`` holds about ``(2/3)**k`` of the nodes per axis (the intervals of a
    non-periodic axis, the nodes of a periodic one, shrink by that factor), at least 5;
    periodic axes stay periodic. Each solve goes through :func:`cached_solve`, so the
    coarse solutions are cached like any ground truth. Returns the value functions,
    finest first (what :func:`reachbench.evaluation.resolution.reference_error.estimate_reference_error`
    takes). ``hits``, when given, receives whether each came from the cache.
    """
    from reachbench.core.grid import Grid

    if levels not in (1, 2):
        raise ValueError(f"levels={levels!r}: one or two coarse grids")
    out = []
    for level in range(1, levels + 1):
        shape = coarse_shape(grid, level)
        vf, _, hit = cached_solve(store, system, Grid.for_system(system, shape), times, settings,
                                  problem, use_cache=use_cache, progress=progress)
        out.append(vf)
        if hits is not None:
            hits.append(hit)
    return out


def reference_check(options) -> bool:
    """``--reference-check``: auto and on both check a grid reference (it is cheap: cached)."""
    return (options.get("reference_check") or "auto") != "off"


def check_reference(ctx: RunContext, name: str, spec) -> None:
    """Solve ``spec``'s problem again on a coarser grid, for the reference's own error bar."""
    if not all(c < n for c, n in zip(coarse_shape(spec.grid), spec.grid.shape)):
        ctx.note(f"reference check: skipped, {name}'s grid {spec.grid.shape} is too small to "
                 "solve again on a coarser one (5 nodes per axis at least)")
        return
    settings = settings_from_options(spec.options)
    problem = spec.options.get("problem") or spec.system.default_problem
    started = time.perf_counter()
    hits: list[bool] = []
    # a second, coarser level where it is coarser on every axis: the observed order
    # (about (2/3)**4 + (4/9)**4 = 0.24 of a 3-D solve's work with the CFL time step)
    levels = 2 if all(c2 < c1 for c2, c1 in zip(coarse_shape(spec.grid, 2),
                                                 coarse_shape(spec.grid))) else 1
    ctx.reference_checks[name] = coarse_solutions(
        ctx.store, spec.system, spec.grid, spec.times, settings, problem, levels=levels,
        use_cache=spec.use_cache, progress=spec.progress, hits=hits)
    shape = " and ".join("x".join(map(str, vf.grid.shape)) for vf in ctx.reference_checks[name])
    how = ("its coarser solves on {} reused from the cache" if all(hits)
           else "solved again on {}")
    ctx.note(f"reference check: {name} {how.format(shape)} "
             f"({time.perf_counter() - started:.1f} s) for its own error bar")


def solve_cached(ctx: RunContext):
    """The reference value function for this run, from the cache when possible."""
    req = ctx.request
    settings = settings_from_options(req.options)
    problem = req.options.get("problem") or req.system.default_problem
    vf, key, hit = cached_solve(ctx.store, req.system, req.grid, req.times, settings, problem,
                                save=req.options.get("save", "all"), use_cache=req.use_cache,
                                progress=req.progress)
    if hit:
        ctx.note(f"grid: reused cached ground truth {key[:12]} ({ctx.store.path('grid', key)})")
        return vf, key, True
    ctx.note(f"grid: solved {req.system.name} on {'x'.join(map(str, req.grid.shape))} "
             f"({settings.scheme}/RK{settings.rk_order}, {vf.metadata['n_steps']} steps, "
             f"{vf.metadata['wall_time_s']:.1f} s)")
    return vf, key, False


def warmup() -> str:
    """Compile the numba kernels of both precisions (cached on disk); what to tell the user."""
    import gridsolver

    gridsolver.warmup(("float64", "float32"))
    return "grid kernels compiled and cached"


def run(ctx: RunContext) -> None:
    vf, key, hit = solve_cached(ctx)
    ctx.values["grid"] = vf
    ctx.models["grid"] = vf
    folder = ctx.solver_dir("grid")
    target = folder / "value.npz"
    cached = ctx.store.path("grid", key)
    if ctx.request.use_cache and cached.exists():  # the entry this run read or wrote
        # its own copy (or a reflink): rewriting the run's file must never reach the cache
        private_copy(cached, target)
    else:  # --no-cache: this run's own solve, whatever the cache holds
        vf.save(target)
    meta = vf.metadata
    ctx.add_metric("grid", "solve_time", meta["wall_time_s"], "s")
    ctx.add_metric("grid", "cache_hit", float(hit), "bool")
    ctx.add_metric("grid", "time_steps", meta["n_steps"], "count")
    ctx.add_metric("grid", "grid_points", ctx.request.grid.size, "count")
    ctx.add_metric("grid", "brt_volume_fraction", float((vf.final <= 0).mean()), "fraction")
    ctx.manifest["grid_solver"] = {"cache_key": key, "cache_hit": hit, **meta}
    if ctx.request.reference == "grid" and reference_check(ctx.request.options):
        check_reference(ctx, "grid", ctx.request)
    if ctx.request.reference == "grid":
        rollout_field(ctx, vf)
    params = settings_from_options(ctx.request.options).to_dict()
    params.update(grid=list(ctx.request.grid.shape),
                  problem=ctx.request.options.get("problem") or ctx.system.default_problem)
    ctx.record(SolverRecord("grid", trained=False, parameters=params, cache_key=key))


def rollout_field(ctx: RunContext, vf) -> None:
    """Nest the reference in a solve on a box ``--rollout-box`` times as wide, for rollouts.

    Trajectories leave the domain (in the Air3D example about a third of them); there the
    reference's gradients are extrapolated and its worst-case disturbance may play badly,
    so their good outcomes would be unverified. The outer solve keeps the run's node count
    per axis (a coarser spacing: it only plays outside the fine box) and is cached.
    """
    from reachbench.core.grid import Grid
    from reachbench.core.nested import NestedValue

    opts = ctx.request.options
    scale = float(opts.get("rollout_box") or 1.0)
    big = ctx.system.enlarged(scale) if scale > 1.0 else None
    if big is None or opts.get("rollout_samples") == 0 or opts.get("rollout_disturbance") == "own":
        return
    grid = Grid.for_system(big, ctx.request.grid.shape)
    settings = settings_from_options(opts)
    problem = opts.get("problem") or ctx.system.default_problem
    started = time.perf_counter()
    outer, key, hit = cached_solve(ctx.store, big, grid, ctx.request.times, settings, problem,
                                   use_cache=ctx.request.use_cache, progress=ctx.request.progress)
    ctx.rollout_fields["grid"] = NestedValue(vf, outer)
    seconds = time.perf_counter() - started
    ctx.manifest["rollout_field"] = {"scale": scale, "grid": grid.to_dict(), "cache_key": key,
                                     "cache_hit": hit, "seconds": seconds}
    ctx.note(f"rollout field: the grid reference nested in {big.name} on a {scale:g}x wider box "
             f"({'x'.join(map(str, grid.shape))}, {'reused' if hit else 'solved'}, "
             f"{seconds:.1f} s)")

