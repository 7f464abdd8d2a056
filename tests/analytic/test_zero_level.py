"""The reference's zero-level error bar against the closed forms' zero levels (issue 21).

Truth: ``|V_h - V|`` at the reference's own zero-level points (interpolated, as an
analytic check samples a reference), surface-weighted RMS and maximum; estimate:
``reference_zero_level_rms`` / ``_max`` from the two coarse solves of
``--reference-check``. Ratios estimate / true at tau = T measured when this was
written (WENO5, ``very_high``; RMS, max):

    integrator1d  101: 22, 22      201: 25, 25    (true 2e-7, 3e-10: V is linear there)
    integrator2d   41: 14, 11       81: 16, 8.5   (differences anti-correlated: 0.5)
    advection2d    32: 2.5, 1.7     48: 2.2, 1.8  (order 4.3 observed and used)
    reachavoid1d  201: 68, 68      401: 5157, 5157 (true 3e-9, 1e-13)
"""

import math

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid, make_system
from reachbench.evaluation.resolution.reference_error import estimate_reference_error
from reachbench.evaluation.resolution.zero_level import (FALLBACK_ORDER, lagrange_at, zero_level_error,
                                                         zero_level_points)
from reachbench.harness.runners.grid import coarse_solutions
from reachbench.harness.store import ResultStore


# -- the points and their weights --------------------------------------------------------------
def test_points_lie_on_a_circle_and_weights_sum_to_its_length():
    grid = Grid((-1.0, -1.0), (1.0, 1.0), (81, 81), (False, False))
    x, y = grid.components()
    radius = 0.55
    pts, w = zero_level_points(np.hypot(x, y) - radius, grid)
    assert np.abs(np.hypot(*pts.T) - radius).max() < 2e-3  # linear along an edge: O(h^2)
    assert w.sum() == pytest.approx(2 * np.pi * radius, rel=1e-2)
    # uniform in arc length: each octant carries an eighth of the weight, up to O(h)
    # (2.6 % more on the octants along the axes at 81 nodes, 1.4 % at 161)
    octant = np.floor((np.arctan2(pts[:, 1], pts[:, 0]) + np.pi) / (np.pi / 4)).astype(int)
    shares = np.bincount(octant % 8, weights=w) / w.sum()
    np.testing.assert_allclose(shares, 1 / 8, atol=5e-3)


def test_crossings_wrap_on_a_periodic_axis_and_count_in_one_dimension():
    grid = Grid((-np.pi,), (np.pi,), (40,), (True,))
    (x,) = grid.components()
    pts, w = zero_level_points(np.cos(x) - 0.2, grid)
    assert len(pts) == 2 and np.all(w == 1.0)
    np.testing.assert_allclose(np.sort(np.abs(pts[:, 0])), [np.arccos(0.2)] * 2, atol=2e-3)
    line = Grid((0.0,), (1.0,), (11,), (False,))
    pts, _ = zero_level_points(line.axes[0] - 0.37, line)
    assert pts[:, 0] == pytest.approx([0.37])  # linear: the crossing is exact
    assert len(zero_level_points(line.axes[0] + 1.0, line)[0]) == 0


def test_lagrange_is_exact_for_cubics_and_one_sided_at_the_edges():
    grid = Grid((0.0, -np.pi), (1.0, np.pi), (11, 16), (False, True))
    x, y = grid.components()
    cubic = lambda a, b: a**3 - 2 * a**2 + 0.5 + np.cos(b) * 0  # noqa: E731
    pts = np.array([[0.01, 0.3], [0.55, -3.1], [0.999, 3.0]])
    got = lagrange_at(np.broadcast_to(cubic(x, y), grid.shape), grid, pts)
    np.testing.assert_allclose(got, cubic(pts[:, 0], pts[:, 1]), atol=1e-12)


# -- the order rule ---------------------------------------------------------------------------
def _levels(shapes, error):
    """``V = x - 0.1 + error(h, y)`` on grids of ``shapes``: a straight zero level."""
    out = []
    for shape in shapes:
        grid = Grid((-1.0, -1.0), (1.0, 1.0), shape, (False, False))
        x, y = grid.components()
        out.append((np.broadcast_to(x - 0.1 + error(grid.spacings[0], y), shape), grid))
    return out


def _zero(levels):
    (fine, grid), *rest = levels
    ratios = [g.spacings[0] / grid.spacings[0] for _, g in rest]
    return zero_level_error(fine, grid, [v for v, _ in rest], [g for _, g in rest], ratios)


def test_a_clean_high_order_is_observed_and_used():
    est = _zero(_levels([(61, 61), (41, 41), (28, 28)], lambda h, y: h**3 * np.cos(y)))
    assert est.reliable and est.order == pytest.approx(3.0, abs=0.05)
    assert est.correlation > 0.99 and "reliable" in est.method
    truth = (2 / 60) ** 3 * math.sqrt(np.mean(np.cos(np.linspace(-1, 1, 2001)) ** 2))
    assert 1.0 <= est.rms / truth < 2.0  # Richardson is exact here: the safety factor is left


@pytest.mark.parametrize("error,why", [
    (lambda h, y: h * np.cos(y), "not told from a kink"),  # first order: kinks possible
    (lambda h, y: h**3 * np.cos(y / h), "correlated"),  # erratic: differences unrelated
])
def test_an_unreliable_order_falls_back_to_the_kink_rate(error, why):
    est = _zero(_levels([(61, 61), (41, 41), (28, 28)], error))
    assert not est.reliable and est.order == FALLBACK_ORDER and why in est.method
    assert "safety factor 1.25" in est.method  # Roache's three-grid value with order 0.5


def test_one_coarse_level_and_no_zero_level():
    levels = _levels([(61, 61), (41, 41)], lambda h, y: h * np.cos(y))
    est = _zero(levels)
    assert est.order == FALLBACK_ORDER and "one coarse level" in est.method
    grid = levels[0][1]
    none = zero_level_error(np.ones(grid.shape), grid, [np.ones(levels[1][1].shape)],
                            [levels[1][1]], [1.5])
    assert none.points == 0 and math.isnan(none.rms)


# -- the closed forms ---------------------------------------------------------------------------
CASES = [("integrator1d", "brt", n, {}) for n in (101, 201)] + \
    [("integrator2d", "brt", n, {}) for n in (41, 81)] + \
    [("advection2d", "brs", n, {"cfl": 0.5}) for n in (32, 48)] + \
    [("reachavoid1d", "brat", n, {}) for n in (201, 401)]


@pytest.mark.parametrize("name,problem,n,settings", CASES,
                         ids=[f"{c[0]}-{c[2]}" for c in CASES])
def test_zero_level_estimate_is_never_below_the_closed_form_truth(tmp_path, name, problem, n,
                                                                  settings):
    s = make_system(name)
    grid = Grid.for_system(s, n)
    st = gs.SolverSettings.with_accuracy("very_high", **settings)
    times = (0.0, s.horizon)
    fine = gs.solve(s, grid, times, st, problem=problem)
    coarse = coarse_solutions(ResultStore(tmp_path), s, grid, times, st, problem, levels=2,
                              use_cache=False)
    est = estimate_reference_error(fine, coarse)
    pts, w = zero_level_points(fine.final, grid)
    err = lagrange_at(fine.final, grid, pts) - np.asarray(
        s.exact_value(tuple(pts.T), s.horizon, problem, np), dtype=float)
    rms, peak = math.sqrt(np.sum(w * err**2) / np.sum(w)), float(np.abs(err).max())
    assert est.zero_level_points == len(pts) > 0
    assert est.zero_level_rms / rms >= 1.0, (rms, est.zero_level_method)
    assert est.zero_level_max / peak >= 1.0, (peak, est.zero_level_method)
    assert "zero level" in est.method and est.zero_level_method in est.method
    if name == "advection2d":  # smooth: the observed order is used, and the bar is tight
        assert est.zero_level_order > 2.0 and est.zero_level_rms / rms <= 3.0
        assert est.zero_level_max / peak <= 5.0
