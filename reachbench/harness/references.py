"""The reference a run scores its solvers against (``--reference``), and what each kind proves.

A plan (:class:`ReferencePlan`, from :func:`plan`) is resolved when the
:class:`~reachbench.harness.spec.RunSpec` is built; the reference is obtained by
:func:`build` before the solvers run.

Kinds:

* **exact** -- a value function of the same problem: one of the run's solvers (``grid``,
  ``hj``; ``neural`` is allowed, if you trust it). Value errors, BRT volume errors split
  false-safe / false-unsafe and IoU, up to the reference's own error.
* **projection** -- a grid solution of a lower-dimensional system and an exact
  reduction onto it (:class:`reachbench.core.projection.Projection`, declared by the
  system: ``collision6d`` -> ``air3d-projection``). The same metrics as an exact
  reference, computed through the map: the reduction is exact, so only the low
  grid's own error remains.
* **bounds** -- a value known to bound the true one from one side
  (:class:`reachbench.core.bounds.Bound`, declared by the system: the inner ``pairwise``
  union of pairwise BRTs of ``collision9d`` and ``multivehicle9d``, the outer
  ``single-car`` bound of ``narrowpassage10d``, the outer ``slabs`` of ``integrator2d``):
  only one-sided, certain errors.

The low system of a projection is solved by the grid runner with the run's grid
options (``--accuracy``, ``--dtype``, ...) on ``--reference-grid`` nodes per axis, and
cached like any ground truth.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from reachbench.core.errors import UsageError
from reachbench.core.grid import Grid

#: What each kind of reference can and cannot prove (shown in every report).
CLAIMS = {
    "exact": ("value errors, BRT volume errors (false-safe / false-unsafe) and IoU of the "
              "same problem", "differences smaller than the reference's own error"),
    "projection": ("the same metrics as an exact reference, through an exact reduction "
                   "of the game onto a lower-dimensional one",
                   "differences smaller than the low grid's own error; states whose image "
                   "leaves the low grid's box rest on extrapolated values"),
    "bounds": ("one-sided, certain errors beyond the bound's own error bar: for an inner "
               "bound, states it proves inside the set that the solver marks outside "
               "(certainly false-safe); for an outer bound, states it proves outside that "
               "the solver marks inside (certainly false-feasible)",
               "errors on the bound's other side, states it leaves undecided, and any "
               "error within its error bar"),
}
SUFFIX = "-projection"
DEFAULT_REFERENCE_GRID = 101


@dataclass(frozen=True)
class ReferencePlan:
    """Which reference a run uses and how it is obtained."""

    name: str
    kind: str
    solver: str | None = None  # exact: the run's solver that provides it
    projection: str | None = None  # projection: the system's projection name
    bound: str | None = None  # bounds: the system's bound name

    def to_dict(self) -> dict:
        proves, cannot = CLAIMS[self.kind]
        return {**dataclasses.asdict(self), "proves": proves, "cannot_prove": cannot}


def choices(system, solvers) -> list[str]:
    """Every valid ``--reference`` for this system and these solvers."""
    return (list(solvers) + [name + SUFFIX for name in system.projections()]
            + list(system.bounds()))


def default(system, solvers) -> str | None:
    """The grid solver when it runs, else the system's first exact reduction, else its
    first bound (what can be known beyond the grid), else none."""
    if "grid" in solvers:
        return "grid"
    reductions = list(system.projections())
    if reductions:
        return reductions[0] + SUFFIX
    bounds = list(system.bounds())
    return bounds[0] if bounds else None


def plan(system, solvers, name: str | None) -> ReferencePlan | None:
    """Resolve ``--reference`` (``None``: :func:`default`; ``"none"``: no reference).

    Raises
    ------
    UsageError
        For a name that is neither a solver of the run nor a projection of the system.
    """
    if name == "none":
        return None
    name = default(system, solvers) if name is None else name
    if name is None:
        return None
    if name in solvers:
        return ReferencePlan(name, "exact", solver=name)
    if name.endswith(SUFFIX) and name[: -len(SUFFIX)] in system.projections():
        return ReferencePlan(name, "projection", projection=name[: -len(SUFFIX)])
    if name in system.bounds():
        return ReferencePlan(name, "bounds", bound=name)
    valid = ", ".join(choices(system, solvers) + ["none"])
    raise UsageError(f"--reference {name!r}: not a solver of this run, a projection or a "
                     f"bound of {system.name}; choose from: {valid}")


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
