"""``narrowpassage10d``: two cars, the single-car outer bound and its metric.

* Each car of the joint system is ``car5d`` on its own five axes: same drift,
  input matrix and state-dependent bounds (so a grid solution of ``car5d`` is the
  right member of the bound).
* The bound's claim rests on ``l >= l_i`` and ``g >= g_i`` for either car
  (``l_i``, ``g_i``: the car alone's target and obstacle): checked at random states.
* The outer-bound metric on synthetic values: members with known values, a
  "solver" that claims too much, the certain false-feasible states counted by hand.
"""

import dataclasses

import numpy as np
import pytest

from reachbench.core.bounds import BoundValue, certain_errors
from reachbench.core.projection import ProjectedValue
from reachbench.core.systems import make_system
from reachbench.core.systems.car5d import Car5D


@pytest.fixture(scope="module")
def joint():
    return make_system("narrowpassage10d")


def _states(system, n, rng, spread=1.2):
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    return mid + spread * half * rng.uniform(-1, 1, (n, system.state_dim))


def test_each_car_is_car5d_on_its_axes(joint):
    rng = np.random.default_rng(0)
    x = _states(joint, 500, rng)
    xs = tuple(x.T)
    f = joint.drift(xs, np)
    lo, hi = joint.control_bounds(xs, np)
    for k, car in enumerate(joint.single_cars()):
        c = xs[5 * k: 5 * k + 5]
        for a, b in zip(f[5 * k: 5 * k + 5], car.drift(c, np)):
            np.testing.assert_array_equal(np.broadcast_to(a, (500,)), np.broadcast_to(b, (500,)))
        clo, chi = car.control_bounds(c, np)
        for a, b in zip(lo[2 * k: 2 * k + 2] + hi[2 * k: 2 * k + 2], clo + chi):
            np.testing.assert_array_equal(a, b)
        # the joint input matrix routes (a_k, psi_k) to (v_k, phi_k) only
        u = rng.normal(size=(4, 500))
        step = joint.dynamics(xs, tuple(u), (), np)
        own = car.dynamics(c, tuple(u[2 * k: 2 * k + 2]), (), np)
        for a, b in zip(step[5 * k: 5 * k + 5], own):
            np.testing.assert_allclose(np.broadcast_to(a, (500,)), np.broadcast_to(b, (500,)))


def test_joint_target_and_obstacle_dominate_each_car(joint):
    rng = np.random.default_rng(1)
    x = _states(joint, 5000, rng)
    xs = tuple(x.T)
    l, g = joint.target(xs, np), joint.obstacle(xs, np)
    for k, car in enumerate(joint.single_cars()):
        c = xs[5 * k: 5 * k + 5]
        assert np.all(l >= car.target(c, np)) and np.all(g >= car.obstacle(c, np))
    # and the joint functions are exactly max of the goals, min of the clearances
    l1 = np.hypot(x[:, 0] - 6.0, x[:, 1] + 1.4) - 2.0
    l2 = np.hypot(x[:, 5] + 6.0, x[:, 6] - 1.4) - 2.0
    np.testing.assert_allclose(l, np.maximum(l1, l2))
    gap = np.hypot(x[:, 0] - x[:, 5], x[:, 1] - x[:, 6]) - 2.0
    curbs = np.minimum.reduce([x[:, 1] + 1.8, 1.8 - x[:, 1], x[:, 6] + 1.8, 1.8 - x[:, 6]])
    stranded = np.minimum(np.hypot(x[:, 0], x[:, 1] + 1.8), np.hypot(x[:, 5], x[:, 6] + 1.8)) - 2.0
    np.testing.assert_allclose(g, -np.minimum.reduce([gap, curbs, stranded]))


def test_single_car_bound_is_declared_with_the_scene(joint):
    bound = joint.bounds()["single-car"]
    assert bound.side == "outer" and [m.name for m in bound.members] == ["car1", "car2"]
    x = _states(joint, 10, np.random.default_rng(2))
    for k, member in enumerate(bound.members):
        assert isinstance(member.system, Car5D) and member.system.side == k + 1
        np.testing.assert_array_equal(member.map_states(x), x[:, 5 * k: 5 * k + 5])
        assert member.system.reference_grid_shape is not None
    # the members inherit the scene: road, limits and horizon
    other = dataclasses.replace(joint, curb=2.5, v_max=5.0, horizon=3.0)
    cars = [m.system for m in other.bounds()["single-car"].members]
    assert all((c.curb, c.v_max, c.horizon) == (2.5, 5.0, 3.0) for c in cars)
    assert [(c.goal_x, c.goal_y) for c in cars] == [(6.0, -1.4), (-6.0, 1.4)]


class _Known:
    """A member value function with a known formula (on car5d states)."""

    def __init__(self, car, shift):
        self.car, self.shift = car, shift

    def value(self, x, tau, outside="clamp"):
        return self.car.target(tuple(np.asarray(x).T), np) - self.shift * tau


def test_outer_bound_metric_on_synthetic_values(joint):
    bound = joint.bounds()["single-car"]
    members = [ProjectedValue(_Known(m.system, 1.0), m) for m in bound.members]
    b_model = BoundValue(members, "outer", names=[m.name for m in bound.members])
    rng = np.random.default_rng(3)
    x = _states(joint, 20000, rng, spread=1.0)
    tau, e = 2.0, 0.1
    b = b_model.value(x, tau)
    l1 = np.hypot(x[:, 0] - 6.0, x[:, 1] + 1.4) - 2.0 - tau
    l2 = np.hypot(x[:, 5] + 6.0, x[:, 6] - 1.4) - 2.0 - tau
    np.testing.assert_allclose(b, np.maximum(l1, l2))
    # a solver that claims too much: feasible wherever car 1 alone could be
    solver = l1 - 0.5
    c = certain_errors(b, solver, "outer", e)
    wrong = (solver <= 0) & (np.maximum(l1, l2) > e)
    assert c["errors"] == wrong.sum() > 0 and c["marked"] == (solver <= 0).sum()
    # a solver inside the bound has no certain error, however wrong it may be otherwise
    assert certain_errors(b, b + 0.3, "outer", e)["errors"] == 0
    assert certain_errors(b, b - e / 2, "outer", e)["errors"] == 0


def test_plot_slice_lies_in_the_domain(joint):
    dom = joint.domain
    for axis, value in joint.plot_slice.items():
        assert dom.lo[axis] <= value <= dom.hi[axis], joint.axis_names[axis]
    assert sorted(set(range(10)) - set(joint.plot_slice)) == [0, 1]
