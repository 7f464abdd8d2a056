"""Shared helpers of the comparison tests: closed-form value functions on small grids."""

from __future__ import annotations

import numpy as np
import pytest

from reachbench import Grid, ValueFunction, make_system


def exact_vf(system, n: int = 401, times=(0.0, 0.5, 1.0), problem: str = "brt") -> ValueFunction:
    """The closed-form value function of an analytic system sampled on an ``n``-node grid."""
    grid = Grid.for_system(system, n)
    comps = grid.components(sparse=False)
    values = np.stack([np.broadcast_to(system.exact_value(comps, float(t), problem, np), grid.shape)
                       for t in times])
    return ValueFunction(values, np.asarray(times, dtype=float), grid)


@pytest.fixture
def safe_integrator():
    """1-D avoid game the control wins: u_max 1 > d_max 0.5, so the BRT is the target."""
    return make_system("integrator1d", {"mode": "avoid", "u_max": "1.0", "d_max": "0.5"})


@pytest.fixture
def losing_integrator():
    """1-D avoid game the disturbance wins by 0.5 per second: BRT |x| <= r + 0.5 tau."""
    return make_system("integrator1d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
