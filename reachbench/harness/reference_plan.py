"""Which reference a run uses (``--reference``) and what each kind of reference proves.

Resolved when the :class:`~reachbench.harness.spec.RunSpec` is built; obtained by
:mod:`reachbench.harness.references` before the solvers run.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from reachbench.core.errors import UsageError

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
