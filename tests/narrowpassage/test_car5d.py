"""``car5d``: one car's reach-avoid value on a coarse grid, against what must hold.

* Monotone in the horizon: more time never makes the goal harder to reach,
  ``V(x, tau2) <= V(x, tau1)`` for ``tau2 > tau1``. The first-order scheme is
  monotone, so there it holds to round-off; WENO5 within a measured tolerance.
* The BRAT lies inside the set where the goal is reachable ignoring obstacles
  (the same car solved as a reach BRT). And that set lies
  inside what the speed allows: a car starting at speed ``v`` covers at most
  ``D(v, tau) = int_0^tau min(v + a_max t, v_max) dt``, so ``V_brt(x, tau) <= 0``
  needs ``l(x) <= D(v, tau)`` (up to the grid's smearing, one cell).
"""

import dataclasses

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid
from reachbench.core.systems import make_system

SHAPE = (17, 9, 12, 7, 7)
TIMES = np.linspace(0.0, 2.0, 5)


@pytest.fixture(scope="module")
def car():
    return make_system("car5d", {"horizon": 2.0})


@pytest.fixture(scope="module")
def solves(car):
    grid = Grid.for_system(car, SHAPE)
    low = gs.SolverSettings.with_accuracy("low")
    return grid, {
        "brat": gs.solve(car, grid, TIMES, low, problem="brat"),
        "brt": gs.solve(car, grid, TIMES, low, problem="brt"),
    }


def _interior(grid, cells):
    """Nodes at least ``cells`` nodes away from every non-periodic face."""
    mask = np.ones(grid.shape, bool)
    for axis, (n, periodic) in enumerate(zip(grid.shape, grid.periodic)):
        if periodic:
            continue
        idx = np.arange(n).reshape([-1 if a == axis else 1 for a in range(grid.ndim)])
        mask &= (idx >= cells) & (idx <= n - 1 - cells)
    return mask


def test_value_is_monotone_in_the_horizon(solves):
    """First order + RK1 is a monotone scheme, but the ghost cells' extrapolation
    "away from zero" is not, and its errors travel inwards along the characteristics.
    Measured on this grid: the BRT never rises two cells in from the faces (rises up
    to 0.64 on them); the BRAT rises at 8 of 28,080 values two cells in, by up to
    0.023. The zero sublevel sets nest everywhere."""
    grid, vf = solves
    inner = _interior(grid, 2)
    for problem, worst, share in (("brt", 1e-12, 0.0), ("brat", 0.05, 1e-3)):
        v = vf[problem].values
        rise = np.diff(v, axis=0)[:, inner]
        assert rise.max() <= worst and np.mean(rise > 1e-12) <= share, problem
        sets = v <= 0
        assert all(np.all(sets[k] <= sets[k + 1]) for k in range(len(sets) - 1)), problem
        assert sets[-1].sum() > sets[1].sum() > sets[0].sum()  # and the set grows


def test_brat_inside_the_obstacle_free_reach_set(car, solves):
    grid, vf = solves
    brat, brt = vf["brat"].values, vf["brt"].values
    # V_brat >= V_brt holds for a monotone scheme; the faces' extrapolation breaks it
    # there (see above), so the claim tested is the sets'
    for k in range(1, len(TIMES)):
        assert np.all(brt[k][brat[k] <= 0] <= 0)
        assert (brat[k] <= 0).sum() < (brt[k] <= 0).sum()  # the obstacles do cost something


def test_reach_set_within_the_distance_the_speed_allows(car, solves):
    grid, vf = solves
    x = grid.components()
    l = np.broadcast_to(car.target(x, np), grid.shape)
    v = np.broadcast_to(x[3], grid.shape)
    cell = max(grid.spacings[0], grid.spacings[1])
    for k, tau in enumerate(TIMES):
        t_cap = np.clip((car.v_max - v) / car.a_max, 0.0, tau)  # time until v_max
        reach = v * t_cap + 0.5 * car.a_max * t_cap**2 + car.v_max * (tau - t_cap)
        inside = vf["brt"].values[k] <= 0
        assert np.all(l[inside] <= reach[inside] + cell), tau
    # and the bound is not vacuous on this horizon: some far states are outside it
    assert np.any(l > reach + cell)


def test_state_limits_hold_the_speed_in_rollouts(car):
    """From any state, the optimal control of the reach problem never pushes the speed
    past its limits by more than one Euler step (the masking in the contract)."""
    rng = np.random.default_rng(0)
    lo, hi = np.array(car.domain.lo), np.array(car.domain.hi)
    x = lo + (hi - lo) * rng.random((500, 5))
    dt = 0.01
    for _ in range(400):  # 4 s: enough to reach v_max from v_min at a_max
        p = np.zeros_like(x)
        p[:, 3] = -1.0  # "faster is better" at every state: push v up, phi up
        p[:, 4] = -1.0
        xs = tuple(x.T)
        u = car.optimal_control(xs, tuple(p.T), np)
        x = x + dt * np.column_stack([np.broadcast_to(f, (500,)) for f in car.dynamics(xs, u, (), np)])
    assert x[:, 3].max() <= car.v_max + car.a_max * dt
    assert x[:, 4].max() <= car.phi_max + car.psi_max * dt
    assert x[:, 3].min() >= car.v_max - 1e-9  # and they all got there


def test_single_car_parameters_and_refusals(car):
    from reachbench.core.errors import UsageError
    from reachbench.core.systems.car5d import Car5D

    two = Car5D.for_car(2)
    assert (two.goal_x, two.goal_y, two.side) == (-6.0, 1.4, 2)
    assert dataclasses.replace(two, horizon=1.0).horizon == 1.0
    for bad in ({"side": "3"}, {"v_min": "7"}, {"a_min": "1"}, {"phi_max": "1.5"}):
        with pytest.raises(UsageError, match=next(iter(bad))):
            make_system("car5d", bad)
