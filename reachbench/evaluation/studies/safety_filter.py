"""A least-restrictive safety filter around a nominal controller, and its rollouts.

The filter (paper Sec. V-D, Fig. 4): drive with the *nominal* input unless the state
is within ``margin`` of the reach-avoid set's boundary, ``V(x, T) > -margin``; then
play the value function's optimal input ``u*(x, grad V)``. Away from the boundary it
never changes the input, which is what makes it least restrictive.

Time: the filter asks the value at the full horizon ``T`` at every step (receding
horizon): "from here, can the goal still be reached within ``T`` without a
collision?". The system is time-invariant, so this needs no clock, and the nominal
controller is never rushed by a deadline. ``tau="remaining"`` asks ``V(x, T - t)``
instead (the finite-horizon game's own controller).

Rollouts integrate with forward Euler (``dt``, zero-order hold), like
:mod:`reachbench.evaluation.rollouts.simulation`. Outcomes per trajectory: *collided* (the
obstacle ``g > 0`` at some step), *reached* (the target ``l <= 0`` at a step before
any collision), and how many steps the filter overrode the nominal input.

Everything is system-agnostic: the system supplies ``nominal_control(x, xp)`` (or
the caller a ``nominal(x, k)``), ``optimal_control``, ``dynamics``, ``target`` and
``obstacle``; the value model ``value(x, tau)`` and ``gradient(x, tau)``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from reachbench.evaluation.rollouts.simulation import DEFAULT_DT, clamp_to_domain, step_count, wrap

log = logging.getLogger(__name__)

TAU_MODES = ("horizon", "remaining")


@dataclass(frozen=True)
class FilterResult:
    """Outcomes of filtered (or nominal-only) rollouts from ``x0``.

    Attributes
    ----------
    x0 : ndarray (N, n)
    collided, reached : ndarray of bool (N,)
        Obstacle met at some step; target met at a step before any collision.
    interventions : ndarray of int (N,)
        Steps at which the filter played the optimal input instead of the nominal one.
    steps : ndarray of int (N,)
        Steps simulated (a trajectory stops once it has collided or reached).
    trajectories : ndarray (R, K + 1, n)
        The recorded trajectories (``nan`` after they stopped).
    inputs : ndarray (R, K, m)
        The inputs they played.
    overridden : ndarray of bool (R, K)
        Where the filter overrode the nominal input on them.
    """

    x0: np.ndarray
    collided: np.ndarray
    reached: np.ndarray
    interventions: np.ndarray
    steps: np.ndarray
    trajectories: np.ndarray
    inputs: np.ndarray
    overridden: np.ndarray

    @property
    def intervention_rate(self) -> float:
        """Share of all simulated steps at which the filter intervened."""
        total = int(self.steps.sum())
        return float(self.interventions.sum()) / total if total else 0.0

    def summary(self) -> dict[str, float]:
        """Counts and rates, for a report table."""
        n = self.x0.shape[0]
        return {"scenarios": n, "collisions": int(self.collided.sum()),
                "collision_rate": float(self.collided.mean()) if n else float("nan"),
                "reached": int(self.reached.sum()),
                "intervened": int((self.interventions > 0).sum()),
                "intervention_rate": self.intervention_rate}


def filter_active(values: np.ndarray, margin: float) -> np.ndarray:
    """Where the filter overrides: ``V > -margin`` (near the boundary, or outside the set)."""
    return np.asarray(values, dtype=float) > -float(margin)


def simulate_filtered(system, x0: np.ndarray, model: Any | None, *, duration: float,
                      dt: float = DEFAULT_DT, margin: float = 0.1, tau: str = "horizon",
                      nominal: Callable[[np.ndarray, int], np.ndarray] | None = None,
                      filtered: Sequence[bool] | None = None, record: Sequence[int] = (),
                      stop_when_decided: bool = True) -> FilterResult:
    """Roll out the nominal controller, filtered by ``model`` (``None``: unfiltered).

    Parameters
    ----------
    system : ControlAffineSystem
        Dynamics, input bounds, target and obstacle; ``nominal_control(x, xp)`` unless
        ``nominal`` is given.
    x0 : ndarray (N, n)
        Initial states.
    model : value model or None
        ``value(x, tau)`` and ``gradient(x, tau)`` of the reach-avoid value (the network);
        ``None`` rolls out the nominal controller alone.
    duration : float
        Real time simulated (``duration / dt`` must be an integer).
    dt : float
        Euler step.
    margin : float
        The filter overrides where ``V > -margin`` (``>= 0``).
    tau : {"horizon", "remaining"}
        Time-to-go the value is asked at: ``system.horizon`` always, or ``T - t``.
    nominal : callable, optional
        ``nominal(x, k) -> (N, m)`` inputs at step ``k`` (a recorded input sequence
        replays a committed path); default ``system.nominal_control``.
    filtered : sequence of bool, optional
        Which input components the filter may override (default all): the others
        always play the nominal input (a car that does not use the filter).
    record : sequence of int
        Trajectories to keep in full.
    stop_when_decided : bool
        Stop a trajectory once it has collided or reached its target.

    Returns
    -------
    FilterResult
    """
    if tau not in TAU_MODES:
        raise ValueError(f"tau={tau!r}; choose from {TAU_MODES}")
    if not margin >= 0:
        raise ValueError(f"margin={margin!r} must be >= 0")
    x = np.array(x0, dtype=float, copy=True)
    n, dim = x.shape
    steps = step_count(duration, dt)
    m = system.control_box.dim
    mask = np.ones(m, bool) if filtered is None else np.asarray(filtered, bool)
    if nominal is None:
        def nominal(xx, k):
            return _stack(system.nominal_control(tuple(xx.T), np), xx.shape[0])
    record = np.asarray(sorted(set(int(i) for i in record)), dtype=np.int64)
    traj = np.full((record.size, steps + 1, dim), np.nan)
    inputs = np.full((record.size, steps, m), np.nan)
    over = np.zeros((record.size, steps), bool)
    collided, reached = np.zeros(n, bool), np.zeros(n, bool)
    interventions, simulated = np.zeros(n, np.int64), np.zeros(n, np.int64)
    live = np.arange(n)
    wrap(system, x)
    for k in range(steps + 1):
        xs = tuple(x.T)
        hit = np.asarray(system.obstacle(xs, np), dtype=float) > 0
        goal = np.asarray(system.target(xs, np), dtype=float) <= 0
        new_hit = hit & ~collided[live] & ~reached[live]
        collided[live[new_hit]] = True
        reached[live[goal & ~collided[live]]] = True
        _keep(traj, record, live, x, k)
        if k == steps:
            break
        if stop_when_decided:
            go = ~(collided[live] | reached[live])
            x, live = x[go], live[go]
            if not live.size:
                break
        u = np.array(nominal(x, k), dtype=float).reshape(live.size, m)
        if model is not None:
            t_go = system.horizon if tau == "horizon" else system.horizon - k * dt
            query = clamp_to_domain(system, x)
            act = filter_active(model.value(query, t_go), margin)
            if act.any():
                p = np.asarray(model.gradient(query[act], t_go), dtype=float)
                sub = tuple(x[act].T)
                u_star = _stack(system.optimal_control(sub, tuple(p.T), np), int(act.sum()))
                u[np.ix_(act, mask)] = u_star[:, mask]
                interventions[live[act]] += 1
            _keep_inputs(inputs, over, record, live, u, act, k)
        else:
            _keep_inputs(inputs, over, record, live, u, np.zeros(live.size, bool), k)
        simulated[live] += 1
        x = x + dt * _stack(system.dynamics(tuple(x.T), tuple(u.T), (), np), live.size)
        wrap(system, x)
    return FilterResult(np.asarray(x0, float), collided, reached, interventions, simulated,
                        traj, inputs, over)


def _stack(components, n: int) -> np.ndarray:
    return np.stack([np.broadcast_to(np.asarray(c, dtype=float), (n,)) for c in components], axis=-1)


def _keep(traj, record, live, x, k) -> None:
    if record.size:
        hit = np.isin(live, record)
        traj[np.searchsorted(record, live[hit]), k] = x[hit]


def _keep_inputs(inputs, over, record, live, u, act, k) -> None:
    if record.size:
        hit = np.isin(live, record)
        rows = np.searchsorted(record, live[hit])
        inputs[rows, k] = u[hit]
        over[rows, k] = act[hit]


def scenario_study(system, model, *, samples: int, rng: np.random.Generator,
                   duration: float | None = None, dt: float = DEFAULT_DT, margin: float = 0.1,
                   tau: str = "horizon", chunk: int = 100_000,
                   max_filtered: int = 5_000, min_feasible: int = 1_000,
                   max_rounds: int = 10) -> dict[str, Any]:
    """The filter on random scenarios: feasible starts that collide without it.

    Draws ``samples`` states uniformly over the domain, again (at most ``max_rounds``
    draws in all) while fewer than ``min_feasible`` are marked feasible
    (``V(x, T) <= 0``): a small feasible set must still give enough scenarios. Keeps
    the feasible ones, rolls them out with the nominal controller alone and keeps the
    ones that collide, then rolls those out filtered. The filtered rollouts (the
    model's gradient at every step: the costly part in 10-D) take the first
    ``max_filtered`` of each set, in draw order (a uniform subsample).

    Returns
    -------
    dict
        ``sampled``, ``feasible``, ``nominal`` (summary of the nominal rollouts of the
        feasible starts), ``filtered`` (summary of the filtered rollouts of the starts
        that collided without the filter) and ``filtered_all`` (of every feasible
        start: what the filter costs where the nominal controller was fine).
    """
    from reachbench.evaluation.rollouts.sampling import sample_uniform

    duration = system.horizon if duration is None else duration
    found, drawn = [], 0
    while not drawn or (sum(map(len, found)) < min_feasible and drawn < max_rounds * samples):
        x = sample_uniform(system, samples, rng)
        values = np.concatenate([np.asarray(model.value(x[i:i + chunk], system.horizon), float)
                                 for i in range(0, samples, chunk)])
        found.append(x[values <= 0])
        drawn += samples
    starts = np.concatenate(found)
    log.info("safety filter: %d of %d sampled states marked feasible", starts.shape[0], drawn)
    nominal = simulate_filtered(system, starts, None, duration=duration, dt=dt)
    bad = starts[nominal.collided][:max_filtered]
    saved = simulate_filtered(system, bad, model, duration=duration, dt=dt, margin=margin, tau=tau)
    every = simulate_filtered(system, starts[:max_filtered], model, duration=duration, dt=dt,
                              margin=margin, tau=tau)
    return {"sampled": drawn, "feasible": int(starts.shape[0]), "margin": margin, "tau": tau,
            "nominal": nominal.summary(), "filtered": saved.summary(),
            "filtered_all": every.summary()}
