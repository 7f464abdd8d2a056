"""The three-way region: states a solver marks unsafe that an inner bound leaves undecided.

An inner bound ``B`` (:mod:`reachbench.core.bounds`; the 9-D game's union of pairwise
BRTs) proves ``{B < -e}`` unsafe and says nothing about ``{B > e}``. A solver that marks
a state there unsafe (``V(x, T) <= 0``) claims more than any pair explains: a
*three-way* interaction (DeepReach Fig. 3), or a false-unsafe error. No reference can
tell which; rollouts give evidence:

* the **region**: ``{V <= 0} & {B > e}`` on a uniform sample of the domain, its volume
  share with a two-sided 95 % Clopper-Pearson interval;
* every sampled region state (up to ``max_tests``) is rolled out twice with the
  solver's own worst-case disturbance (its pursuer), the control player steering (a)
  with the solver's own gradient and (b) with the bound's (the deciding member's
  gradient, :meth:`BoundValue.gradient`: the pairwise controller);
* **consistent**: the disturbance forces the bad outcome against both strategies;
  **escaped**: at least one strategy keeps clear, on a verified rollout;
  **unverified**: escapes only on rollouts that left the disturbance field's box while
  the outcome was open (the pursuer played extrapolated inputs there).

The solver is asked about the states as the run's rollouts ask it (``--query``,
:func:`reachbench.evaluation.rollouts.query.query_mode`): a model reachbench did not train
(a DeepReach checkpoint) ``raw``, at the state itself, as its authors' code asks it; the
project's own ``recentred``: a system with a ``recentre(x)`` method (a game invariant under
moving all vehicles together) has its solver queried at the moved state
(:mod:`reachbench.evaluation.rollouts.recentring`), so only leaving each other's reach, not
the box, makes a rollout unverified. The metrics, the note and the manifest say which.

A rollout pits two given strategies against each other and proves nothing about all
strategies: an escape is evidence (not proof) of a false-unsafe mark -- or of a pursuer
that does not play the solver's own worst case well -- and a consistent state only says
that these two evader strategies fail.

Avoid problems only (the sense of an inner bound on a BRT). The pipeline's evaluation
stage calls :func:`evaluate_three_way` after the bound's scores (see its docstring).
About 310 lines: the region, its verdicts, their metrics and the stage hook read together.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from reachbench.core.hashing import canonical_json
from reachbench.evaluation.rollouts.query import OWN_DEFAULT, query_mode, queried
from reachbench.evaluation.rollouts.sampling import sample_uniform
from reachbench.evaluation.rollouts.simulation import DEFAULT_DT, simulate
from reachbench.evaluation.scoring.sets import share_interval

log = logging.getLogger(__name__)

#: What every report of these numbers must say.
CAVEAT = ("a rollout pits two given strategies against each other and proves nothing about "
          "all strategies: an escape is evidence, not proof, of a false-unsafe mark, and a "
          "consistent state only shows that these two evader strategies fail")

#: How a note or caption says where the solver was asked about the states (``--query``).
QUERY_WORDS = {"raw": "raw (at the state itself, neither recentred nor clamped)",
               "recentred": "recentred (where the game allows; then clamped into the box)"}

#: The metrics :func:`add_metrics` writes; units, directions and meanings are in
#: :data:`reachbench.evaluation.scoring.metrics.METRICS` (the one registry).
METRICS = ("three_way_region_pct", "three_way_tested", "three_way_consistent_pct",
           "three_way_escaped_pct", "three_way_escaped_own_pct", "three_way_escaped_bound_pct",
           "three_way_unverified_pct")


@dataclass(frozen=True)
class ThreeWayResult:
    """The region's sample and the verdicts of its tested states.

    Attributes
    ----------
    drawn : int
        Uniform states drawn (finite values of both).
    region : int
        Of them, in the region ``V <= 0`` and ``B > e``.
    error_bar : float
        ``e``.
    states : ndarray (m, n)
        The region states rolled out (the first ``m`` in draw order).
    failed_own, failed_bound : ndarray of bool (m,)
        The bad outcome with the solver's own controller, with the bound's.
    unverified_own, unverified_bound : ndarray of bool (m,)
        A good outcome reached only after leaving the disturbance field's box.
    query : str
        How the rollouts asked the solver about the states (``raw`` or ``recentred``).
    """

    drawn: int
    region: int
    error_bar: float
    states: np.ndarray
    failed_own: np.ndarray
    failed_bound: np.ndarray
    unverified_own: np.ndarray
    unverified_bound: np.ndarray
    query: str = OWN_DEFAULT

    @property
    def tested(self) -> int:
        return int(self.states.shape[0])

    @property
    def consistent(self) -> np.ndarray:
        """Forced against both strategies."""
        return self.failed_own & self.failed_bound

    @property
    def escaped_own(self) -> np.ndarray:
        return ~self.failed_own & ~self.unverified_own

    @property
    def escaped_bound(self) -> np.ndarray:
        return ~self.failed_bound & ~self.unverified_bound

    @property
    def escaped(self) -> np.ndarray:
        """Some strategy kept clear on a verified rollout."""
        return self.escaped_own | self.escaped_bound

    @property
    def unverified(self) -> np.ndarray:
        """Neither consistent nor escaped: every escape left the field's box."""
        return ~self.consistent & ~self.escaped

    def shares(self) -> dict[str, tuple[int, int]]:
        """``metric -> (count, of)`` for every share :func:`add_metrics` reports."""
        m = self.tested
        return {"three_way_region_pct": (self.region, self.drawn),
                "three_way_consistent_pct": (int(self.consistent.sum()), m),
                "three_way_escaped_pct": (int(self.escaped.sum()), m),
                "three_way_escaped_own_pct": (int(self.escaped_own.sum()), m),
                "three_way_escaped_bound_pct": (int(self.escaped_bound.sum()), m),
                "three_way_unverified_pct": (int(self.unverified.sum()), m)}


def region_mask(solver_values, bound_values, error_bar: float) -> np.ndarray:
    """``V <= 0`` and ``B > e`` (finite values only): marked unsafe, not explained by ``B``."""
    v = np.asarray(solver_values, dtype=float)
    b = np.asarray(bound_values, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.isfinite(v) & np.isfinite(b) & (v <= 0.0) & (b > error_bar)


def three_way_region(system, solver, bound, *, horizon: float, error_bar: float,
                     samples: int = 200_000, max_tests: int = 2_000, seed: int = 0,
                     dt: float = DEFAULT_DT, progress: bool = False,
                     query: str = OWN_DEFAULT) -> ThreeWayResult:
    """Sample the three-way region of ``solver`` against the inner bound ``bound``; roll out.

    Parameters
    ----------
    system : AbstractSystem
        An avoid problem (``mode == "avoid"``).
    solver : value function
        ``value(x, tau)`` and ``gradient(x, tau)``: the solver's marks, its controller
        and its disturbance.
    bound : BoundValue
        An inner bound (``side == "inner"``) with ``value`` and ``gradient``.
    horizon : float
        ``T``: the marks are read at ``tau = T``, the rollouts last ``T``.
    error_bar : float
        ``e >= 0``, the bound's own error bar.
    samples : int
        Uniform states drawn for the volume share.
    max_tests : int
        At most this many region states are rolled out (``0``: none).
    seed : int
        Seed of the uniform sample.
    dt : float
        Euler step of the rollouts.
    progress : bool
        Progress bars of the rollouts.
    query : str
        ``raw`` or ``recentred``: how the rollouts ask the solver (see the module docstring).

    Returns
    -------
    ThreeWayResult

    Raises
    ------
    ValueError
        For a reach problem, an outer bound, a negative error bar or counts below 1 / 0.
    """
    if system.mode != "avoid":
        raise ValueError(f"the three-way region is defined for avoid problems; "
                         f"{system.name} is a {system.mode} problem")
    if getattr(bound, "side", None) != "inner":
        raise ValueError(f"the three-way region needs an inner bound, got side "
                         f"{getattr(bound, 'side', None)!r}")
    if not (math.isfinite(error_bar) and error_bar >= 0):
        raise ValueError(f"error bar {error_bar!r} must be a finite number >= 0")
    if int(samples) < 1 or int(max_tests) < 0:
        raise ValueError(f"samples={samples!r} must be >= 1 and max_tests={max_tests!r} >= 0")
    x = sample_uniform(system, int(samples), np.random.default_rng([int(seed), 0x3A7]))
    v = np.asarray(solver.value(x, horizon), dtype=float)
    b = np.asarray(bound.value(x, horizon), dtype=float)
    finite = np.isfinite(v) & np.isfinite(b)
    inside = region_mask(v, b, error_bar)
    states = x[np.flatnonzero(inside)[: int(max_tests)]]
    verdicts = roll_out_both(system, solver, bound, states, horizon=horizon, dt=dt,
                             progress=progress, query=query)
    return ThreeWayResult(int(finite.sum()), int(inside.sum()), float(error_bar), states,
                          *verdicts, query=query)


def roll_out_both(system, solver, bound, states, *, horizon: float, dt: float = DEFAULT_DT,
                  progress: bool = False, query: str = OWN_DEFAULT) -> tuple[np.ndarray, ...]:
    """Roll ``states`` out against ``solver``'s disturbance with both control strategies.

    ``query`` (``raw`` or ``recentred``) is how the solver is asked about the states
    (:func:`reachbench.evaluation.rollouts.query.queried`); the bound keeps its own rule.

    Returns
    -------
    failed_own, failed_bound, unverified_own, unverified_bound : ndarray of bool
        Per state: the bad outcome with the solver's controller, with the bound's; a
        good outcome reached only after leaving the disturbance field's box, each.
    """
    states = np.asarray(states, dtype=float)
    if not states.shape[0]:
        empty = np.zeros(0, dtype=bool)
        return empty, empty.copy(), empty.copy(), empty.copy()
    solver = queried(system, solver, query)
    runs = [simulate(system, states, controller, solver, horizon=horizon, dt=dt,
                     progress=progress, problem="brt", early_stop=True)
            for controller in (solver, bound)]
    return runs[0].failed, runs[1].failed, runs[0].unverified, runs[1].unverified


def add_metrics(ctx, name: str, result: ThreeWayResult, horizon: float) -> None:
    """Write the region's metric rows for solver ``name`` and a note with the caveat."""
    for metric, (count, total) in result.shares().items():
        share = 100.0 * count / total if total else float("nan")
        lo, hi = share_interval(count, total) if total else (float("nan"),) * 2
        ctx.add_metric(name, metric, share, "%", tau=horizon, details=canonical_json(
            {"count": count, "of": total, "ci95_pct": [100 * lo, 100 * hi],
             "error_bar": result.error_bar, "query": result.query, "caveat": CAVEAT}))
    ctx.add_metric(name, "three_way_tested", result.tested, "count", tau=horizon)
    shares = {k: 100.0 * c / t if t else float("nan") for k, (c, t) in result.shares().items()}
    lo, hi = share_interval(result.region, result.drawn) if result.drawn else (math.nan,) * 2
    ctx.note(f"{name} three-way region (marked unsafe, pairwise bound above its error bar "
             f"{result.error_bar:.3g}): {shares['three_way_region_pct']:.3g} % of the domain "
             f"(95 % interval {100 * lo:.3g}-{100 * hi:.3g} %, {result.region:,} of "
             f"{result.drawn:,} states); of {result.tested:,} rolled out against {name}'s "
             f"own disturbance, {shares['three_way_consistent_pct']:.3g} % consistent "
             f"(forced against both {name}'s controller and the bound's), "
             f"{shares['three_way_escaped_pct']:.3g} % escaped ({name}'s controller "
             f"{shares['three_way_escaped_own_pct']:.3g} %, the bound's "
             f"{shares['three_way_escaped_bound_pct']:.3g} %), "
             f"{shares['three_way_unverified_pct']:.3g} % unverified; {name} queried "
             f"{QUERY_WORDS.get(result.query, result.query)}. Note: {CAVEAT}")



def evaluate_three_way(ctx, horizon: float, *, samples: int = 200_000, max_tests: int = 2_000,
                       seed: int = 0, dt: float = DEFAULT_DT) -> dict[str, Any] | None:
    """The three-way region of every solver of a run whose reference is an inner bound.

    For the evaluation stage (:mod:`reachbench.evaluation.stage`) to call after the
    bound's scores: the error bar is the ``reference_error_bar`` metric the bound
    scoring wrote at ``tau = horizon`` (``0`` when there is none); each solver is queried
    as the run's rollouts query it (``--query``; a foreign model ``raw``). Writes the metrics,
    saves the tested states and verdicts to ``three_way/SOLVER.npz`` and
    returns the summary for the manifest (``None``: the reference is not an inner bound).
    """
    plan = ctx.request.reference_plan
    if plan is None or plan.kind != "bounds" or ctx.system.mode != "avoid":
        return None
    bound = ctx.models.get(plan.name)
    if bound is None or getattr(bound, "side", None) != "inner":
        return None
    e = _error_bar(ctx.rows, plan.name, horizon)
    summary: dict[str, Any] = {"error_bar": e, "samples": int(samples),
                               "max_tests": int(max_tests), "caveat": CAVEAT, "solvers": {}}
    for name, model in ctx.models.items():
        if name == plan.name:
            continue
        started = time.perf_counter()
        query = query_mode(getattr(ctx.request, "options", None) or {}, name)
        res = three_way_region(ctx.system, model, bound, horizon=horizon, error_bar=e,
                               samples=samples, max_tests=max_tests, seed=seed, dt=dt,
                               progress=ctx.request.progress, query=query)
        add_metrics(ctx, name, res, horizon)
        _save(ctx, name, res)
        summary["solvers"][name] = {k: list(v) for k, v in res.shares().items()}
        summary["solvers"][name]["query"] = query
        summary["solvers"][name]["time_s"] = time.perf_counter() - started
    return summary


def _error_bar(rows, reference: str, horizon: float) -> float:
    for row in rows:
        if (row["solver"] == reference and row["metric"] == "reference_error_bar"
                and abs(float(row.get("tau", math.nan)) - horizon) < 1e-9):
            return float(row["value"])
    return 0.0


def _save(ctx, name: str, res: ThreeWayResult) -> None:
    from reachbench.core.io import atomic_open

    # not under rollouts/: every file there is read as a verification's outcomes
    path = ctx.staging / "three_way" / f"{name}.npz"
    with atomic_open(path) as fh:
        np.savez_compressed(fh, x0=res.states, failed_own=res.failed_own,
                            failed_bound=res.failed_bound, unverified_own=res.unverified_own,
                            unverified_bound=res.unverified_bound, drawn=res.drawn,
                            region=res.region, error_bar=res.error_bar, query=res.query)
