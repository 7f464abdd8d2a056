"""The CFL rule of a grid: the longest stable time step, and the steps a solve takes.

The rule fixes the step ``dt_max = cfl / max_x sum_i alpha_i(x) / dx_i`` (``alpha_i`` the
system's costate-independent dissipation bounds) before the first step, so the step
count of a solve is known up front. Every grid solver that follows it counts with
:func:`count_steps`: the numba solver (:mod:`gridsolver`) and the hj_reachability peer
(:mod:`reachbench.harness.runners.hj`), whose solves then take the same steps.

A system that takes tensors only (``array_module = "torch"``, e.g. a user's DeepReach
class) has its bounds evaluated on float64 tensors sharing the grid's components; torch
is imported only then.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def max_cfl_rate(system, grid) -> float:
    """``max_x sum_i alpha_i(x) / dx_i`` with the costate-independent bound."""
    alphas = _bounds(system, grid.components(sparse=True))
    rate = 0.0
    for a, h in zip(alphas, grid.spacings):
        rate = rate + np.asarray(a, dtype=np.float64) / h
    return float(np.max(np.broadcast_to(rate, grid.shape))) if np.ndim(rate) else float(rate)


def _bounds(system, x) -> tuple:
    """``system.dissipation_bounds`` on the components ``x``, in the system's array module;
    numpy (or numbers) back."""
    if getattr(system, "array_module", "any") != "torch":
        return system.dissipation_bounds(x, np)
    import torch  # only a torch system's count needs it

    with torch.no_grad():
        alphas = system.dissipation_bounds(
            tuple(torch.from_numpy(np.array(c, np.float64)) for c in x), torch)
    return tuple(a.detach().cpu().numpy() if isinstance(a, torch.Tensor) else a
                 for a in alphas)


def steps_between(span: float, dt_max: float) -> int:
    """Equal steps no longer than ``dt_max`` that cover ``span`` (at least one)."""
    return max(1, math.ceil(span / dt_max - 1e-12))


def count_steps(system, grid, times: Sequence[float], cfl: float) -> int:
    """Total time steps of a solve saving at ``times`` (an interval is split evenly).

    ``math.inf`` where the rate or a span is not finite (absurd speeds or horizon), which
    the callers refuse.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # absurd speeds: inf, refused below
        rate = max_cfl_rate(system, grid)
    if not math.isfinite(rate):
        return math.inf
    dt_max = cfl / rate if rate > 0 else math.inf
    spans = [float(b - a) / dt_max for a, b in zip(times[:-1], times[1:])]
    if not all(math.isfinite(n) for n in spans):  # an absurd horizon: refused by the caller
        return math.inf
    return sum(steps_between(float(b - a), dt_max) for a, b in zip(times[:-1], times[1:]))
