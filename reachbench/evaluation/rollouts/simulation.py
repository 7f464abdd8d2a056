"""Closed-loop rollouts: does a solver's safety controller keep its "safe" states safe?

Protocol (Lin & Bansal, "Generating formal safety assurances for high-dimensional reachability", ICRA 2023):

* **Initial states**: drawn uniformly over the domain box (periodic axes on
  ``[lo, hi)``); "marked safe" means ``V(x0, T) > 0`` for the solver tested.
* **Inputs**: at real time ``t_k = k dt`` the state is steered with the solver's
  own optimal control from its gradient ``grad V(x_k, T - t_k)`` against the
  optimal disturbance from a *disturbance field*, by default the reference
  (grid) value function: the worst case the truth knows of. Bang-bang inputs come
  from :meth:`~reachbench.core.systems.base.AbstractSystem.optimal_control` and
  ``optimal_disturbance``, which apply the players' roles.
* **Integrator**: forward Euler, ``x_{k+1} = x_k + dt f(x_k, u_k, d_k)`` with
  zero-order hold of the inputs over the step, ``dt = 0.0025`` by default,
  ``K = T / dt`` steps (``T / dt`` must be an integer); periodic axes are wrapped
  after every step.
* **Outcome**: the exact target function (and obstacle) is evaluated at every
  step, the initial state included; what counts as failure for each problem type
  (avoid BRT: entering the target; reach BRT/BRS: not entering it within ``T``;
  BRAT: meeting the obstacle first or never reaching) is in
  :mod:`reachbench.evaluation.rollouts.outcomes`. For reach problems "marked" means
  ``V(x0, T) <= 0`` (the solver claims the target can be reached).
* **Leaving the box**: the dynamics keep using the true state (``l`` is known
  everywhere); the controller's gradient queries see the state clamped to the
  domain box, the same for every solver (a controller of raw queries,
  :class:`~reachbench.evaluation.rollouts.query.AsIs`: the state itself, as DeepReach's
  code asks its network), the disturbance field's see it clamped
  to the field's own box (its grid's: a reference solved on a larger box is
  used there). A good outcome reached after leaving the field's box while the
  outcome was still open is *unverified*.
* **Early stop** (``early_stop=True``): a trajectory stops once its outcome is
  decided (in the target, in the obstacle, or provably unable to reach the target
  in the time left, by the system's target rate bound); the verdicts are those
  of the full simulation, only ``min_target`` and ``left_domain`` then cover the
  steps simulated.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from reachbench.evaluation.rollouts.fields import NestedGradient, gradient_field
from reachbench.evaluation.rollouts.outcomes import Outputs, RolloutResult, Rules, Tracker

log = logging.getLogger(__name__)

__all__ = ["DEFAULT_DT", "clamp_to_domain", "outside_domain", "simulate", "step_count", "wrap"]

#: Default Euler step (Lin & Bansal).
DEFAULT_DT = 0.0025


def wrap(system, x: np.ndarray) -> np.ndarray:
    """Map ``x`` (N, n) onto ``[lo, hi)`` along the system's periodic axes, in place."""
    dom = system.domain
    for i in system.periodic_axes:
        span = dom.hi[i] - dom.lo[i]
        x[:, i] = dom.lo[i] + np.mod(x[:, i] - dom.lo[i], span)
    return x


def clamp_to_domain(system, x: np.ndarray) -> np.ndarray:
    """A copy of ``x`` with the non-periodic coordinates clamped into the domain box."""
    dom = system.domain
    lo = np.array(dom.lo)
    hi = np.array(dom.hi)
    per = list(system.periodic_axes)
    lo[per], hi[per] = -np.inf, np.inf
    return np.clip(x, lo, hi)


def outside_domain(system, x: np.ndarray) -> np.ndarray:
    """Rows of ``x`` outside the domain box along a non-periodic axis."""
    dom = system.domain
    out = np.zeros(x.shape[0], dtype=bool)
    for i in range(system.state_dim):
        if i not in system.periodic_axes:
            out |= (x[:, i] < dom.lo[i]) | (x[:, i] > dom.hi[i])
    return out


def _stack(components, n: int, dim: int) -> np.ndarray:
    """Component tuple (arrays or plain floats) -> array (n, dim), broadcasting constants."""
    out = np.empty((n, dim))
    for i, c in enumerate(components):
        out[:, i] = c
    return out


#: Euler steps of one rollout; more is a typo in the step (each step queries every field).
MAX_STEPS = 10_000_000


def step_count(horizon: float, dt: float) -> int:
    """``K = T / dt``, which must be a whole number of steps."""
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError(f"rollout dt={dt!r} must be a positive number")
    ratio = horizon / dt
    if not ratio <= MAX_STEPS:
        raise ValueError(f"horizon {horizon:g} takes over {MAX_STEPS:,} steps of dt={dt:g}")
    k = int(round(ratio))
    if k < 1 or abs(k * dt - horizon) > 1e-9 * max(1.0, horizon):
        raise ValueError(f"horizon {horizon:g} is not a whole number of steps dt={dt:g}")
    return k


def simulate(system, x0: np.ndarray, controller: Any, disturbance: Any, *, horizon: float,
             dt: float = DEFAULT_DT, record: Sequence[int] = (), chunk: int = 200_000,
             progress: bool = False, problem: str | None = None,
             early_stop: bool = False) -> RolloutResult:
    """Roll out the closed loop from every state of ``x0`` over ``[0, horizon]``.

    Parameters
    ----------
    system : AbstractSystem
        Dynamics, inputs, target (and obstacle) and domain.
    x0 : ndarray (N, n)
        Initial states (real time 0, time-to-go ``horizon``).
    controller, disturbance : object
        Anything with ``gradient(x, tau) -> (N, n)``: the control comes from the
        controller's gradient, the disturbance from the disturbance field's. The
        same object for both is evaluated once per step (when its box is the
        domain); a system without a disturbance never asks the disturbance field.
        The field's grid box (else the system's domain) is where its worst case is
        trusted.
    horizon : float
        ``T``; V is queried at time-to-go ``T - k dt``.
    dt : float
        Euler step (``T / dt`` must be an integer).
    record : sequence of int
        Indices of trajectories to keep in full (for figures).
    chunk : int
        States simulated at once (bounds memory; results do not depend on it).
    progress : bool
        Show a tqdm bar over the steps (otherwise a log line every 30 s).
    problem : {"brt", "brs", "brat"}, optional
        What success means (:mod:`reachbench.evaluation.rollouts.outcomes`); default the
        system's problem.
    early_stop : bool
        Stop each trajectory once its outcome is decided: same ``failed`` and
        ``unverified``, fewer steps.

    Returns
    -------
    RolloutResult
    """
    x0 = np.ascontiguousarray(x0, dtype=float)
    if x0.ndim != 2 or x0.shape[1] != system.state_dim:
        raise ValueError(f"x0 must have shape (N, {system.state_dim}), got {x0.shape}")
    steps = step_count(horizon, dt)
    same = controller is disturbance
    controller = gradient_field(controller)
    disturbance = controller if same else gradient_field(disturbance)
    if controller is not disturbance and getattr(controller, "vf", 0) is getattr(disturbance, "vf", 1):
        disturbance = controller
    rules = Rules.build(system, problem, steps, dt, disturbance)
    n, dim = x0.shape
    record = np.asarray(sorted(set(int(i) for i in record)), dtype=np.int64)
    if record.size and (record.min() < 0 or record.max() >= n):
        raise ValueError("record indices out of range")
    out = Outputs(n)
    trajectories = np.full((record.size, steps + 1, dim), np.nan)
    bar = _bar(steps * max(1, math.ceil(n / chunk)), progress)
    for start in range(0, n, chunk):
        stop = min(n, start + chunk)
        sel = record[(record >= start) & (record < stop)] - start
        pos = np.searchsorted(record, sel + start)
        _simulate_chunk(system, x0[start:stop].copy(), controller, disturbance, rules,
                        early_stop, horizon, start, out, sel, trajectories, pos, bar)
    if bar is not None:
        bar.close()
    return out.result(rules, x0, record, trajectories, horizon)


def _spatial_key(system, x: np.ndarray, field: Any) -> np.ndarray:
    """Flat cell index of every state on the field's grid (64 bins per axis otherwise).

    Rolling out states in this order makes consecutive gradient queries touch
    neighbouring memory: about twice as fast on a 101^3 grid as random order.
    """
    grid = getattr(getattr(field, "vf", None), "grid", None)
    dom = system.domain
    if grid is not None:
        lo, h, shape = np.asarray(grid.lo), np.asarray(grid.spacings), np.asarray(grid.shape)
    else:
        shape = np.full(system.state_dim, 64)
        lo = np.asarray(dom.lo)
        h = (np.asarray(dom.hi) - lo) / shape
    idx = np.clip(np.floor((x - lo) / h), 0, shape - 1).astype(np.int64)
    return np.ravel_multi_index(tuple(idx.T), tuple(int(v) for v in shape))


#: Steps between re-sorts of the states (they drift by at most a few cells meanwhile).
RESORT_EVERY = 25


def _simulate_chunk(system, x, controller, disturbance, rules, early_stop, horizon, offset, out,
                    sel, trajectories, pos, bar) -> None:
    """Euler-integrate one chunk (batch rows ``offset + i``), writing its outcomes into ``out``.

    The states are kept in a spatial order (see :func:`_spatial_key`) that is
    refreshed every :data:`RESORT_EVERY` steps; ``rows`` maps positions back to the
    caller's rows, so the results do not depend on it. With ``early_stop`` the
    decided trajectories are dropped after every step (they cost no more
    gradient queries).
    """
    dt, steps = rules.dt, rules.steps
    wrap(system, x)
    rows = offset + np.arange(x.shape[0])
    track = Tracker(system, rules, x.shape[0])
    grid_field = controller if hasattr(controller, "vf") else disturbance
    k = 0
    for k in range(steps + 1):
        decided = track.observe(x, k)
        if sel.size:
            _record(trajectories, pos, sel + offset, rows, x, k)
        if k == steps:
            break
        if early_stop and decided.any():
            track.store(out, rows, k, decided)
            keep = ~decided
            x, rows = x[keep], rows[keep]
            track.take(keep)
            if not rows.size:
                break
        n = x.shape[0]
        if k % RESORT_EVERY == 0 and n > 1:
            perm = np.argsort(_spatial_key(system, x, grid_field), kind="stable")
            x, rows = x[perm], rows[perm]
            track.take(perm)
        tau = horizon - k * dt
        # a raw controller (--query raw) is asked about the state itself, as DeepReach does
        query = x if getattr(controller, "raw", False) else clamp_to_domain(system, x)
        p_u = controller.gradient(query, tau)
        if not rules.adversary:  # no disturbance: its (empty) input needs no field's gradient
            p_d = p_u
        elif disturbance is controller and rules.same_box:
            p_d = p_u
        elif isinstance(disturbance, NestedGradient) and \
                disturbance.inner.vf is getattr(controller, "vf", None):
            p_d = disturbance.gradient(x, tau, inner=p_u)
        else:
            p_d = disturbance.gradient(query if rules.same_box else rules.field_query(x), tau)
        xs = tuple(x.T)
        u = system.optimal_control(xs, tuple(p_u.T), np)
        d = system.optimal_disturbance(xs, tuple(p_d.T), np)
        x += dt * _stack(system.dynamics(xs, u, d, np), n, x.shape[1])
        wrap(system, x)
        if bar is not None:
            bar.update(1)
    if bar is not None and k < steps:
        bar.update(steps - k)
    if rows.size:
        track.store(out, rows, k)


def _record(trajectories, pos, wanted, rows, x, k) -> None:
    """Copy the states of the recorded batch rows ``wanted`` still simulated into step ``k``."""
    live = np.isin(rows, wanted)
    if live.any():
        trajectories[pos[np.searchsorted(wanted, rows[live])], k] = x[live]


def _bar(total: int, progress: bool):
    """A bar on a terminal (``progress``), else a log line every 30 s of long rollouts."""
    from reachbench.core.progress import progress as make

    return make(total, "rollouts", "step", bar=bool(progress))
