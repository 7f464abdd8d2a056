"""The grid solver against closed-form value functions, and its convergence orders."""

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid, make_system

# Mean/max |V - V_exact| at tau = T on integrator1d (201 nodes, dx = 0.02). The
# maximum sits at the kinks |x| = c T of max(|x| - cT, 0) - r, where every
# monotone scheme loses accuracy; the mean measures the bulk.
BOUNDS_1D = {
    "low": (1e-2, 0.1),
    "medium": (5e-3, 0.05),
    "high": (3e-3, 0.04),
    "very_high": (1e-3, 0.03),
}


@pytest.mark.parametrize("accuracy", list(BOUNDS_1D))
def test_integrator1d_reach_brt(accuracy):
    s = make_system("integrator1d")
    grid = Grid.for_system(s, 201)
    vf = gs.solve(s, grid, [0.0, 0.5, 1.0], gs.SolverSettings.with_accuracy(accuracy))
    err = np.abs(vf.final - s.exact_value(grid.components(), 1.0, "brt", np))
    mean_bound, max_bound = BOUNDS_1D[accuracy]
    assert err.mean() < mean_bound
    assert err.max() < max_bound


def test_integrator1d_avoid_sign_convention():
    """Avoid mode with a stronger disturbance: the pursuer closes in at d - u."""
    s = make_system("integrator1d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
    grid = Grid.for_system(s, 201)
    vf = gs.solve(s, grid, [0.0, 1.0], gs.SolverSettings.with_accuracy("very_high"))
    err = np.abs(vf.final - s.exact_value(grid.components(), 1.0, "brt", np))
    assert err.mean() < 1e-3
    brt = grid.axes[0][vf.final <= 0]
    assert brt.min() == pytest.approx(-1.0, abs=0.03) and brt.max() == pytest.approx(1.0, abs=0.03)


def test_integrator1d_brs_shrinks_when_the_control_escapes():
    s = make_system("integrator1d", {"mode": "avoid"})  # u beats d: BRS shrinks at u - d
    grid = Grid.for_system(s, 201)
    vf = gs.solve(s, grid, [0.0, 0.4], gs.SolverSettings.with_accuracy("very_high"), problem="brs")
    err = np.abs(vf.final - s.exact_value(grid.components(), 0.4, "brs", np))
    assert err.mean() < 2e-3


def test_integrator2d_box_inputs():
    s = make_system("integrator2d")
    grid = Grid.for_system(s, 81)
    vf = gs.solve(s, grid, [0.0, 1.0], gs.SolverSettings.with_accuracy("very_high"))
    err = np.abs(vf.final - s.exact_value(grid.components(), 1.0, "brt", np))
    # dx = 0.05; the maximum sits on the kinks |x_i| = c T of the closed form
    assert err.mean() < 2e-3 and err.max() < 0.07


def test_reach_avoid_brat_is_blocked_by_the_obstacle():
    s = make_system("reachavoid1d")  # target |x| <= 0.5, obstacle [1, 1.5], c = 0.5, T = 2
    grid = Grid.for_system(s, 401)
    vf = gs.solve(s, grid, [0.0, 1.0, 2.0], gs.SolverSettings.with_accuracy("very_high"))
    assert vf.metadata["problem"] == "brat"
    exact = s.exact_value(grid.components(), 2.0, "brat", np)
    err = np.abs(vf.final - exact)
    assert err.mean() < 1e-3 and err.max() < 0.02
    brat = grid.axes[0][vf.final <= 0]
    # reachable within c T = 1 on the left; on the right the obstacle stops it at 1
    assert brat.min() == pytest.approx(-1.5, abs=0.02)
    assert brat.max() == pytest.approx(1.0, abs=0.011)
    assert np.all(vf.final[(grid.axes[0] > 1.0) & (grid.axes[0] < 1.5)] > 0)


def _l1_errors(system_name, accuracy, sizes, problem, tau, **settings):
    s = make_system(system_name)
    errs = []
    for n in sizes:
        grid = Grid.for_system(s, n)
        vf = gs.solve(s, grid, [0.0, tau], gs.SolverSettings.with_accuracy(accuracy, **settings),
                      problem=problem)
        errs.append(np.abs(vf.final - s.exact_value(grid.components(), tau, problem, np)).mean())
    errs = np.array(errs)
    return np.log2(errs[:-1] / errs[1:])


def test_first_order_converges_at_order_one():
    orders = _l1_errors("integrator1d", "low", [101, 201, 401], "brt", 1.0)
    assert np.all((orders > 0.8) & (orders < 1.3)), orders


def test_weno5_is_high_order_on_a_smooth_problem():
    orders = _l1_errors("advection2d", "very_high", [16, 32, 64], "brs", 1.0, cfl=0.5)
    assert np.all(orders > 3.5), orders
    first = _l1_errors("advection2d", "low", [16, 32, 64], "brs", 1.0, cfl=0.5)
    assert np.all((first > 0.8) & (first < 1.3)), first


def test_periodic_wrap_around_over_a_full_period():
    """Drift once around the torus: the BRS returns to the target function."""
    s = make_system("advection2d", {"c1": "1.0", "c2": "0.0", "horizon": str(2 * np.pi)})
    grid = Grid.for_system(s, (48, 8))
    vf = gs.solve(s, grid, [0.0, np.pi, 2 * np.pi], gs.SolverSettings.with_accuracy("very_high"),
                  problem="brs")
    x = grid.components()
    np.testing.assert_allclose(vf.values[1], s.exact_value(x, np.pi, "brs", np), atol=2e-3)
    np.testing.assert_allclose(vf.final, np.broadcast_to(s.target(x, np), grid.shape), atol=3e-3)
