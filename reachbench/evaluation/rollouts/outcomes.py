"""What a rollout's outcome is for each problem type, and when it is decided.

The state ``x_k`` at real time ``t_k = k dt`` (``k = 0..K``) is judged after every
Euler step (the protocol is in :mod:`reachbench.evaluation.rollouts.simulation`):

* **avoid BRT** (``mode == "avoid"``): *failure* (a violation) when ``l(x_k) <= 0``
  at some step, safe otherwise;
* **reach BRT / BRS** (``mode == "reach"``): *success* when ``l(x_k) <= 0`` at some
  step (the target entered within ``T``), failure otherwise;
* **BRAT** (reach-avoid, ``mode == "reach"`` with an obstacle ``g > 0``): success
  when ``l(x_k) <= 0`` at a step ``k`` with ``g(x_j) <= 0`` for every ``j <= k``;
  failure when the obstacle comes first, or the target never.

**Decided early.** With ``R`` the system's
:meth:`~reachbench.core.systems.base.AbstractSystem.target_rate_bound`, ``l`` falls by
at most ``R (t_K - t_k)`` over the steps left, so a state with
``l(x_k) > R (T - t_k)`` can no longer reach the target: safe (avoid) or failed
(reach) for good. A system that knows more, state by state, says so with
``target_fall_bound(x, time_left, xp)`` (how much ``l`` can still fall at each state;
``multivehicle9d``: pair by pair, with the heading gap), and the smaller bound is
used. Entering the target (or the obstacle) decides at once, too.

**Unverified.** A failure is a fact whatever the disturbance field played: every
input it plays is admissible. A *good* outcome (safe, success) only shows what the
controller can do when the disturbance played its worst case, and the field knows
that inside its own box only (outside, its gradients are extrapolated). So a good
outcome whose trajectory was outside the field's box (non-periodic axes) at a step
where its outcome was still open is counted as *unverified*, not as good. A system
without a disturbance (``narrowpassage10d``: both cars are controlled) has no
unverified outcomes: no field plays a worst case, and the rollout is exactly the
closed loop the controller produces, wherever it goes.

One module over 300 lines: the result, the per-problem rules and the tracker that applies
them step by step are one decision, read together.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Metric names and wording per sense ("avoid" / "reach").
TERMS = {
    "avoid": {"marked": "rollout_marked_safe", "failures": "rollout_violations",
              "rate": "rollout_violation_rate_pct", "ucb": "rollout_violation_ucb_pct",
              "volume": "recovered_safe_volume_pct", "false": "recovered_false_safe_pct",
              "claim": "marked safe", "fail": "violate", "set": "V > {:.4g}",
              "bad": "unsafe"},
    "reach": {"marked": "rollout_marked_reach", "failures": "rollout_failures",
              "rate": "rollout_failure_rate_pct", "ucb": "rollout_failure_ucb_pct",
              "volume": "recovered_reach_volume_pct", "false": "recovered_false_reach_pct",
              "claim": "marked able to reach the target", "fail": "fail to reach it",
              "set": "V <= {:.4g}", "bad": "unable to reach the target"},
}

#: Problems with a rollout criterion, per ``mode``.
PROBLEMS = {"avoid": ("brt",), "reach": ("brt", "brs", "brat")}


def problem_sense(system, problem: str | None = None) -> tuple[str, str]:
    """``(problem, sense)``: the problem (default the system's) and ``"avoid"`` or ``"reach"``.

    Raises
    ------
    ValueError
        For a problem without a rollout criterion here (an avoid BRS, whose claim
        concerns the time ``T`` alone, or a BRAT without an obstacle).
    """
    problem = problem or system.default_problem
    if problem not in PROBLEMS.get(system.mode, ()):
        raise ValueError(f"rollouts cover avoid BRTs and reach BRTs, BRSs and BRATs; "
                         f"{system.name} is a {system.mode} {problem.upper()} problem")
    if problem == "brat" and not system.has_obstacle:
        raise ValueError(f"problem 'brat' needs an obstacle, and system {system.name!r} has none")
    return problem, system.mode


@dataclass(frozen=True)
class RolloutResult:
    """Trajectory summaries of one batch of rollouts.

    Attributes
    ----------
    x0 : ndarray (N, n)
        Initial states.
    min_target : ndarray (N,)
        ``min_k l(x_k)`` over the steps simulated (all of them without early stop).
    failed : ndarray of bool (N,)
        The bad outcome: entered the target (avoid), did not reach it (reach) or met
        the obstacle first (BRAT). Never rests on extrapolated values.
    unverified : ndarray of bool (N,)
        A good outcome (not ``failed``) reached while the trajectory had been outside
        the disturbance field's box with its outcome still open.
    target_time : ndarray (N,)
        Real time of the first step counted as entering the target (``nan`` if none):
        the violation (avoid) or the success (reach, BRAT).
    obstacle_time : ndarray (N,)
        BRAT: real time of the first step in the obstacle before any success (``nan``).
    left_domain : ndarray of bool (N,)
        Outside the system's domain box at some step simulated.
    steps_simulated : ndarray of int (N,)
        Euler steps simulated (``K`` unless stopped early).
    recorded : ndarray (R,)
        Indices (into ``x0``) of the recorded trajectories.
    trajectories : ndarray (R, K + 1, n)
        The states of the recorded trajectories at every step (``nan`` once stopped).
    dt, horizon : float
        Euler step and horizon.
    problem, sense : str
        ``"brt"``, ``"brs"`` or ``"brat"``; ``"avoid"`` or ``"reach"``.
    """

    x0: np.ndarray
    min_target: np.ndarray
    failed: np.ndarray
    unverified: np.ndarray
    target_time: np.ndarray
    obstacle_time: np.ndarray
    left_domain: np.ndarray
    steps_simulated: np.ndarray
    recorded: np.ndarray
    trajectories: np.ndarray
    dt: float
    horizon: float
    problem: str = "brt"
    sense: str = "avoid"

    @property
    def n(self) -> int:
        return int(self.x0.shape[0])

    @property
    def violated(self) -> np.ndarray:
        """:attr:`failed` under its avoid name (a violation is an avoid problem's failure)."""
        return self.failed

    @property
    def violations(self) -> int:
        return int(self.failed.sum())

    failures = violations

    @property
    def unverified_count(self) -> int:
        return int(self.unverified.sum())

    @property
    def first_violation(self) -> np.ndarray:
        """Real time of the failing event: entering the target (avoid) or the obstacle
        (BRAT); ``nan`` where there is none (always for a reach BRT or BRS)."""
        if self.sense == "avoid":
            return self.target_time
        return self.obstacle_time


class Outputs:
    """Per-trajectory outcome arrays of a whole batch, filled chunk by chunk."""

    def __init__(self, n: int) -> None:
        self.min_l = np.full(n, np.inf)
        self.hit = np.full(n, np.nan)
        self.obstacle = np.full(n, np.nan)
        self.out = np.zeros(n, dtype=bool)
        self.left = np.zeros(n, dtype=bool)
        self.steps = np.zeros(n, dtype=np.int64)

    def result(self, rules: "Rules", x0, recorded, trajectories, horizon: float) -> RolloutResult:
        reached = ~np.isnan(self.hit)
        failed = reached if rules.sense == "avoid" else ~reached
        return RolloutResult(
            x0=x0, min_target=self.min_l, failed=failed, unverified=~failed & self.out,
            target_time=self.hit, obstacle_time=self.obstacle, left_domain=self.left,
            steps_simulated=self.steps, recorded=recorded, trajectories=trajectories,
            dt=rules.dt, horizon=float(horizon), problem=rules.problem,
            sense=rules.sense)


def _box_arrays(lo, hi, periodic) -> tuple[np.ndarray, np.ndarray]:
    """Bounds with the periodic axes opened up to ``(-inf, inf)``."""
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    per = np.asarray(periodic, dtype=bool)
    lo[per], hi[per] = -np.inf, np.inf
    return lo, hi


def field_box(system, field) -> tuple[np.ndarray, np.ndarray]:
    """Where ``field`` knows the worst case: its grid's box, else the system's domain.

    A field that knows better (a reduction onto a lower-dimensional grid, say) has a
    method ``extrapolated(x) -> bool mask`` instead; :class:`Rules` prefers it.
    """
    grid = getattr(getattr(field, "vf", None), "grid", None)
    if grid is not None:
        return _box_arrays(grid.lo, grid.hi, grid.periodic)
    dom = system.domain
    return _box_arrays(dom.lo, dom.hi, [i in system.periodic_axes for i in range(dom.dim)])


@dataclass(frozen=True)
class Rules:
    """How the outcome of one batch is judged (see the module docstring)."""

    problem: str
    sense: str
    obstacle: bool
    rate: float  # target_rate_bound; inf: unknown
    steps: int
    dt: float
    trusted: tuple[np.ndarray, np.ndarray]  # the disturbance field's box
    domain: tuple[np.ndarray, np.ndarray]  # the system's box (left_domain)
    extrapolated: Any = None  # the field's own extrapolated(x) test, preferred to the box
    adversary: bool = True  # the system has a disturbance (else nothing is unverified)
    fall: Any = None  # the system's target_fall_bound(x, time_left, xp), if it has one

    @classmethod
    def build(cls, system, problem: str | None, steps: int, dt: float, field) -> "Rules":
        problem, sense = problem_sense(system, problem)
        dom = system.domain
        rate = float(system.target_rate_bound())
        if not rate >= 0:
            raise ValueError(f"{system.name}.target_rate_bound() = {rate!r}: must be >= 0")
        own = getattr(field, "extrapolated", None)
        fall = getattr(system, "target_fall_bound", None)
        return cls(problem, sense, problem == "brat", rate, int(steps), float(dt),
                   field_box(system, field),
                   _box_arrays(dom.lo, dom.hi, [i in system.periodic_axes for i in range(dom.dim)]),
                   own if callable(own) else None, system.disturbance_box.dim > 0,
                   fall if callable(fall) else None)

    @property
    def same_box(self) -> bool:
        """The field is trusted exactly on the system's domain (the usual case)."""
        return self.extrapolated is None and all(
            np.array_equal(a, b) for a, b in zip(self.trusted, self.domain))

    def field_query(self, x: np.ndarray) -> np.ndarray:
        """Where the disturbance field is asked for its gradient: the state clamped to its
        own box (a field with its own ``extrapolated`` test sees the true state)."""
        return x if self.extrapolated is not None else np.clip(x, *self.trusted)

    def reach_bound(self, k: int, xs=None):
        """The most ``l`` can fall over the steps after step ``k`` (with a round-off margin):
        a number, or per state (``(N,)``) given the states ``xs`` and a ``fall`` bound."""
        bound = math.inf if not math.isfinite(self.rate) else \
            self.rate * (self.steps - k) * self.dt * (1.0 + 1e-9) + 1e-12
        if self.fall is None or xs is None:
            return bound
        fall = np.asarray(self.fall(xs, (self.steps - k) * self.dt, np), dtype=float)
        return np.minimum(fall * (1.0 + 1e-9) + 1e-12, bound)


def _outside(box: tuple[np.ndarray, np.ndarray], x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` outside ``box``, one column at a time (a 2-D test costs twice as much)."""
    lo, hi = box
    out = np.zeros(x.shape[0], dtype=bool)
    for i in np.flatnonzero(np.isfinite(lo) | np.isfinite(hi)):
        out |= (x[:, i] < lo[i]) | (x[:, i] > hi[i])
    return out


class Tracker:
    """The outcome state of the trajectories still simulated, one row each.

    Rows are reordered and dropped together with the states (:meth:`take`).
    """

    FIELDS = ("min_l", "hit", "obstacle", "decided", "out", "left")

    def __init__(self, system, rules: Rules, n: int) -> None:
        self.system, self.rules = system, rules
        self.min_l = np.full(n, np.inf)
        self.hit = np.full(n, np.nan)
        self.obstacle = np.full(n, np.nan)
        self.decided = np.zeros(n, dtype=bool)
        self.out = np.zeros(n, dtype=bool)
        self.left = np.zeros(n, dtype=bool)
        self._same_box = rules.same_box

    def take(self, index: np.ndarray) -> None:
        """Keep (and order) the rows ``index`` (indices or a boolean mask)."""
        for name in self.FIELDS:
            setattr(self, name, getattr(self, name)[index])

    def observe(self, x: np.ndarray, k: int) -> np.ndarray:
        """Judge the states ``x_k``; returns the mask of rows whose outcome is decided."""
        rules, system = self.rules, self.system
        t = k * rules.dt
        xs = tuple(x.T)
        lk = np.asarray(system.target(xs, np), dtype=float)
        np.minimum(self.min_l, lk, out=self.min_l)
        open_ = np.isnan(self.hit)
        if rules.obstacle:
            # the obstacle only counts before a success; a state in both has failed
            hit_obstacle = open_ & np.isnan(self.obstacle) \
                & (np.asarray(system.obstacle(xs, np), dtype=float) > 0.0)
            self.obstacle[hit_obstacle] = t
            open_ &= np.isnan(self.obstacle)
        self.hit[open_ & (lk <= 0.0)] = t
        if k >= rules.steps:
            self.decided[:] = True
        else:
            self.decided |= ~np.isnan(self.hit) | ~np.isnan(self.obstacle) \
                | (lk > rules.reach_bound(k, xs))
        outside = _outside(rules.domain, x)
        self.left |= outside
        if not rules.adversary:
            return self.decided
        if rules.extrapolated is not None:
            trusted_out = np.asarray(rules.extrapolated(x), dtype=bool)
        else:
            trusted_out = outside if self._same_box else _outside(rules.trusted, x)
        # the next step's inputs come from extrapolated gradients while the outcome is open
        self.out |= trusted_out & ~self.decided
        return self.decided

    def store(self, out: Outputs, rows: np.ndarray, steps: int, which=slice(None)) -> None:
        """Write the summaries of the rows ``which`` into ``out``, at batch rows ``rows[which]``."""
        at = rows[which]
        for name in ("min_l", "hit", "obstacle", "out", "left"):
            getattr(out, name)[at] = getattr(self, name)[which]
        out.steps[at] = steps
