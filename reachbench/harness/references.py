"""The reference a run scores its solvers against (``--reference``), and what each kind proves.

Kinds:

* **exact** -- a value function of the same problem: one of the run's solvers (``grid``,
  ``hj``; ``neural`` is allowed, if you trust it). Value errors, BRT volume errors split
  false-safe / false-unsafe and IoU, up to the reference's own error.
* **projection** -- a grid solution of a lower-dimensional system and an exact
  reduction onto it (:class:`reachbench.core.projection.Projection`, declared by the
  system: ``collision6d`` -> ``air3d-projection``). The same metrics as an exact
  reference, computed through the map: the reduction is exact, so only the low
  grid's own error remains.
* **bounds** -- a value known to bound the true one from one side (the 9-D game's union
  of pairwise BRTs): only one-sided, certain errors. Not offered by a system yet.

The low system of a projection is solved by the grid runner with the run's grid
options (``--accuracy``, ``--dtype``, ...) on ``--reference-grid`` nodes per axis, and
cached like any ground truth.
"""

from __future__ import annotations

import dataclasses

from reachbench.core.errors import UsageError
from reachbench.core.grid import Grid
from reachbench.harness.reference_plan import DEFAULT_REFERENCE_GRID, ReferencePlan


def low_spec(spec, low):
    """The run specification of a low system ``low`` (a projection's or a bound member's),
    for the grid runner.

    Its grid: ``--reference-grid`` nodes per axis; else the low system's own
    ``reference_grid_shape``; else the run's grid size when it has one size on every
    axis; else :data:`DEFAULT_REFERENCE_GRID`.
    """
    n = spec.options.get("reference_grid")
    if n is None:
        shape = set(spec.grid.shape)
        own = getattr(low, "reference_grid_shape", None)
        n = own if own is not None else (shape.pop() if len(shape) == 1
                                         else DEFAULT_REFERENCE_GRID)
    return dataclasses.replace(spec, system=low, grid=Grid.for_system(low, n),
                               solvers=("grid",))


def low_systems(spec, ref: ReferencePlan) -> list[tuple[str, object]]:
    """``(key, projection)`` per low value the reference needs; ``key`` names its solve."""
    if ref is None:
        return []
    if ref.kind == "projection":
        return [(ref.name, spec.system.projections()[ref.projection])]
    if ref.kind == "bounds":
        bound = spec.system.bounds()[ref.bound]
        return [(f"{ref.name}/{m.name}", m) for m in bound.members]
    return []


def validate(spec) -> None:
    """A projection's or bound's low solves pass the grid runner's checks (memory, steps)."""
    from reachbench.harness.runners import grid as grid_runner

    n = spec.options.get("reference_grid")
    if n is not None and not (isinstance(n, int) and n >= 3):
        raise UsageError(f"--reference-grid {n!r}: use at least 3 nodes per axis")
    ref = spec.reference_plan
    if spec.options.get("reference_check") == "on" and (
            ref is None or (ref.kind == "exact" and ref.solver != "grid")):
        name = "none" if ref is None else ref.name
        raise UsageError(f"--reference-check on: the reference {name!r} is not a grid solution, "
                         "so there is no coarser solve to estimate its error from; use a grid "
                         "reference (--reference grid, a projection or a bound) or "
                         "--reference-check auto")
    for _, member in low_systems(spec, ref):
        grid_runner.validate_options(low_spec(spec, member.system))


def build(ctx) -> None:
    """Solve (or reuse) a projection's or bound's low systems; register the reference as a
    model of the run (``ctx.models[name]``) and its low solves in ``ctx.low_values``."""
    from reachbench.core.bounds import BoundValue
    from reachbench.core.projection import ProjectedValue
    from reachbench.harness.context import SolverRecord

    ref = ctx.request.reference_plan
    members = low_systems(ctx.request, ref)
    if not members:
        return
    projected, solves = [], []
    for key, member in members:
        vf, info = _solve_low(ctx, key, member)
        projected.append(ProjectedValue(vf, member))
        solves.append(info)
    if ref.kind == "projection":
        ctx.models[ref.name] = projected[0]
        params = dict(solves[0]["parameters"])
        cache_key = solves[0]["cache_key"]
        described = members[0][1].description
    else:
        bound = ctx.system.bounds()[ref.bound]
        ctx.models[ref.name] = BoundValue(projected, bound.side,
                                          names=[m.name for m in bound.members])
        params = {"side": bound.side,
                  "members": {m.name: s["parameters"] for m, s in zip(bound.members, solves)}}
        cache_key = None
        described = f"the {bound.side} bound {bound.description}"
    ctx.record(SolverRecord(ref.name, trained=False, parameters=params, cache_key=cache_key))
    ctx.manifest["reference"] = {**ref.to_dict(), "low_solves": solves,
                                 "description": described}


def _solve_low(ctx, key: str, member):
    """Solve one low system (cached), check it when asked, note it; ``(vf, info)``."""
    from reachbench.harness.runners import grid as grid_runner

    spec = low_spec(ctx.request, member.system)
    settings = grid_runner.settings_from_options(spec.options)
    problem = spec.options.get("problem") or spec.system.default_problem
    vf, cache_key, hit = grid_runner.cached_solve(ctx.store, spec.system, spec.grid,
                                                  spec.times, settings, problem,
                                                  use_cache=spec.use_cache,
                                                  progress=spec.progress)
    ctx.low_values[key] = vf
    if grid_runner.reference_check(spec.options):
        grid_runner.check_reference(ctx, key, spec)
    shape = "x".join(map(str, spec.grid.shape))
    ctx.note(f"reference: {key}, {spec.system.name} on {shape} "
             f"({'reused from the cache' if hit else 'solved'}), through {member.description}")
    params = {**settings.to_dict(), "system": spec.system.name,
              "parameters": spec.system.parameters(), "grid": list(spec.grid.shape),
              "problem": problem}
    params.pop("threads", None)
    return vf, {"key": key, "parameters": params, "cache_key": cache_key, "cache_hit": hit,
                "low_system": spec.system.name, "low_grid": spec.grid.to_dict()}
