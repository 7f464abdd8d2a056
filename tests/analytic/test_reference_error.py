"""The reference's own error bar against known truths: closed forms and a 3x finer Air3D.

"True" errors are those of the fine solution at its own nodes; the band is
``|V_fine| <= width`` as in the scoring. Ratios estimate/true measured when this was
written are in the comments (safety factor 1.5; see the module's docstring).
"""

import os

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid, ValueFunction, make_system
from reachbench.evaluation.resolution.flags import below_resolution
from reachbench.evaluation.resolution.reference_error import (ReferenceUncertainty,
                                                              estimate_reference_error)
from reachbench.harness.runners.grid import cached_solve, coarse_solutions
from reachbench.harness.store import ResultStore

TIMES = (0.0, 0.5, 1.0)


def _true_errors(fine: np.ndarray, truth: np.ndarray, width: float) -> dict:
    """Errors of ``fine`` against ``truth`` on the same nodes."""
    err = np.abs(fine - truth)
    band = np.abs(fine) <= width
    # a node exactly on the true zero level is right on either side (its sign is rounding)
    wrong = ((fine <= 0) != (truth <= 0)) & (np.abs(truth) > 1e-12)
    return {"rms": np.sqrt(np.mean(err**2)), "max": err.max(),
            "band_rms": np.sqrt(np.mean(err[band]**2)), "band_max": err[band].max(),
            "volume_pct": 100.0 * wrong.mean()}


def _assert_bounds(est: ReferenceUncertainty, true: dict, upto: float = 10.0) -> None:
    pairs = {"rms": est.value_rms, "band_rms": est.band_rms, "max": est.value_max,
             "band_max": est.band_max, "volume_pct": est.volume_uncertainty_pct}
    for key, estimate in pairs.items():
        assert estimate >= true[key], (key, estimate, true[key], est.method)
    for key in ("rms", "band_rms"):  # an error bar, not a blanket
        assert pairs[key] <= upto * true[key], (key, pairs[key], true[key], est.method)


def _closed_form_case(tmp_path, name, params, n, accuracy, problem, levels, **settings):
    s = make_system(name, params)
    grid = Grid.for_system(s, n)
    st = gs.SolverSettings.with_accuracy(accuracy, **settings)
    fine = gs.solve(s, grid, TIMES, st, problem=problem)
    coarse = coarse_solutions(ResultStore(tmp_path), s, grid, TIMES, st, problem, levels=levels,
                              use_cache=False)
    exact = np.broadcast_to(s.exact_value(grid.components(), 1.0, problem, np), grid.shape)
    return estimate_reference_error(fine, coarse), _true_errors(fine.final, exact, 0.05)


# estimate / true, one coarse grid (two where they differ): RMS, band RMS, max, band max;
# BRT volume uncertainty vs true BRT error (%)
#   integrator2d low        1.39 1.50 1.64 2.64  7.4 vs 1.34   (two: 2.16 2.34, 12.9)
#   integrator2d medium     1.46 2.79 2.29 5.07  1.71 vs 0.061  (observed order 3.4 -> 1)
#   integrator2d very_high  1.91 7.43 1.84 8.86  1.40 vs 0
#   advection2d low         1.46 1.52 3.25 3.22  1.43 vs 0.52
#   advection2d medium      3.79 3.36 7.99 5.99  0.43 vs 0
@pytest.mark.parametrize("levels", [1, 2])
@pytest.mark.parametrize("accuracy", ["low", "medium", "very_high"])
def test_estimate_bounds_the_error_of_integrator2d(tmp_path, accuracy, levels):
    est, true = _closed_form_case(tmp_path, "integrator2d", {}, 81, accuracy, "brt", levels)
    assert est.levels == levels and est.ratio == pytest.approx(80 / 53)
    _assert_bounds(est, true)


@pytest.mark.parametrize("levels", [1, 2])
@pytest.mark.parametrize("accuracy", ["low", "medium"])
def test_estimate_bounds_the_error_of_advection2d(tmp_path, accuracy, levels):
    est, true = _closed_form_case(tmp_path, "advection2d", {}, 48, accuracy, "brs", levels,
                                  cfl=0.5)
    _assert_bounds(est, true)


@pytest.mark.parametrize("accuracy,lo,hi", [("low", 0.8, 1.3), ("medium", 1.7, 2.3),
                                            ("very_high", 3.5, 6.0)])
def test_observed_order_on_a_smooth_problem(tmp_path, accuracy, lo, hi):
    """advection2d's BRS is smooth: three levels see the scheme's order (0.98, 1.98, 4.62)."""
    est, true = _closed_form_case(tmp_path, "advection2d", {}, 48, accuracy, "brs", 2, cfl=0.5)
    assert lo < est.observed_order < hi, est.method
    # used: never above first order (kinks), so a WENO5 estimate is conservative (~8x)
    assert est.order == min(1.0, est.observed_order) and est.max_order == 0.5
    assert est.value_rms >= true["rms"]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """One cache for the module's Air3D solves (never the repository's results/)."""
    return ResultStore(tmp_path_factory.mktemp("cache"))


def _air3d_case(store, n: int, tau: float, levels: int) -> tuple[ReferenceUncertainty, dict]:
    """Air3D on ``n``^3 against the 3x finer solve whose nodes include the reference's."""
    s = make_system("air3d")
    st = gs.SolverSettings.with_accuracy("very_high")
    grid = Grid.for_system(s, n)
    fine, _, _ = cached_solve(store, s, grid, TIMES, st, "brt")
    truth, _, _ = cached_solve(store, s, Grid.for_system(s, (3 * n - 2, 3 * n - 2, 3 * n)),
                               TIMES, st, "brt")
    coarse = coarse_solutions(store, s, grid, TIMES, st, "brt", levels=levels)
    est = estimate_reference_error(fine, coarse, tau=tau)
    return est, _true_errors(fine.at(tau), truth.at(tau)[::3, ::3, ::3], est.band_width)


# Air3D, estimate / "true" (against the 3x finer solve, itself in error by about a third
# of the reference's): RMS, band RMS, band max; BRT volume uncertainty vs true BRT error
# (%; at 41^3, 0.18 % if the nodes exactly on the target circle, V = l = 0, counted)
#   21^3 tau 0.5: 4.1 4.1 6.9  1.00 vs 0.043   tau 1: 3.9 3.6 5.3  0.90 vs 0.043
#   41^3 tau 0.5: 3.4 3.5 5.3  0.65 vs 0.039   tau 1: 3.3 3.2 3.2  0.62 vs 0.036
@pytest.mark.parametrize("levels", [1, 2])
@pytest.mark.parametrize("tau", [0.5, 1.0])
def test_air3d_estimate_bounds_the_error_near_the_zero_level(store, tau, levels):
    est, true = _air3d_case(store, 21, tau, levels)
    _assert_bounds(est, true)


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("REACHBENCH_SLOW"),
                    reason="a 121^3 truth, about 5 minutes on 2 cores: set REACHBENCH_SLOW=1")
@pytest.mark.parametrize("tau", [0.5, 1.0])
def test_air3d_41_estimate_bounds_the_error_near_the_zero_level(store, tau):
    est, true = _air3d_case(store, 41, tau, 1)
    _assert_bounds(est, true)


# -- mechanics -------------------------------------------------------------------------------
def _sampled(shape, periodic, fn) -> ValueFunction:
    grid = Grid((-1.0, -np.pi), (2.0, np.pi), shape, periodic)
    values = np.broadcast_to(fn(*grid.components()), shape)
    return ValueFunction(np.stack([values, values]), np.array([0.0, 1.0]), grid)


def test_a_grid_independent_function_has_no_error():
    """A cubic is interpolated exactly (4 points); a smooth function to O(h^4)."""
    cubic = lambda x, y: x**3 - 2 * x + 0.1 + 0.0 * y  # noqa: E731
    fine = _sampled((31, 40), (False, True), cubic)
    coarse = [_sampled((21, 27), (False, True), cubic)]
    est = estimate_reference_error(fine, coarse)
    assert est.value_max < 1e-12 and est.volume_uncertainty_pct == pytest.approx(0.0)
    smooth = lambda x, y: np.sin(x) * np.cos(y)  # noqa: E731
    est = estimate_reference_error(_sampled((31, 40), (False, True), smooth),
                                   [_sampled((21, 27), (False, True), smooth)])
    assert est.value_max < 1e-3  # O(h^4) interpolation, not O(h^2)


def test_rejects_grids_that_are_not_coarser_or_not_the_same_domain():
    f = lambda x, y: x + 0.0 * y  # noqa: E731
    fine = _sampled((31, 40), (False, True), f)
    with pytest.raises(ValueError, match="not coarser"):
        estimate_reference_error(fine, [_sampled((21, 40), (False, True), f)])
    with pytest.raises(ValueError, match="domain"):
        estimate_reference_error(fine, [_sampled((21, 27), (False, False), f)])
    with pytest.raises(ValueError, match="one or two"):
        estimate_reference_error(fine, [])


def test_coarse_solutions_keep_periodicity_and_use_the_cache(tmp_path):
    s = make_system("advection2d")
    grid = Grid.for_system(s, (48, 8))
    st = gs.SolverSettings.with_accuracy("low")
    store = ResultStore(tmp_path)
    first = coarse_solutions(store, s, grid, (0.0, 0.5), st, "brs", levels=2)
    assert [vf.grid.shape for vf in first] == [(32, 5), (21, 5)]
    assert all(vf.grid.periodic == (True, True) for vf in first)
    assert len(list(tmp_path.rglob("*.npz"))) == 2
    again = coarse_solutions(store, s, grid, (0.0, 0.5), st, "brs", levels=2)
    assert all(a.metadata["cache_key"] == b.metadata["cache_key"] for a, b in zip(first, again))
    line = coarse_solutions(store, make_system("integrator1d"), Grid.for_system(
        make_system("integrator1d"), 201), (0.0, 0.5), st, "brt")
    assert line[0].grid.shape == (134,)  # 200 intervals -> 133


def _estimate(**overrides) -> ReferenceUncertainty:
    fields = dict(tau=1.0, value_rms=0.01, value_mae=0.005, value_max=0.1, band_width=0.05,
                  band_rms=0.02, band_mae=0.01, band_max=0.08, band_points=100,
                  brt_volume_pct=10.0, volume_uncertainty_pct=0.5, order=1.0, max_order=0.5,
                  observed_order=float("nan"), ratio=1.5, safety=1.5, method="test", levels=1,
                  local_error=np.zeros(3), grid=Grid((0.0,), (1.0,), (3,), (False,)))
    return ReferenceUncertainty(**{**fields, **overrides})


def test_flags_metrics_below_the_reference_resolution():
    rows = [
        {"solver": "neural", "metric": "mse", "value": 5e-5, "tau": 1.0},  # < 1e-4: flagged
        {"solver": "neural", "metric": "mse", "value": 5e-4, "tau": 1.0},
        {"solver": "neural", "metric": "mse", "value": 5e-5, "tau": 0.5},  # another time
        {"solver": "neural", "metric": "band_max_error", "value": 0.05, "tau": 1.0,
         "details": '{"band_width": 0.05, "band_nodes": 7}'},  # flagged
        {"solver": "neural", "metric": "band_mse", "value": 1e-4, "tau": 1.0,
         "details": '{"band_width": 0.1}'},  # another band
        {"solver": "neural", "metric": "volume_error_pct", "value": 0.35, "tau": 1.0},  # flagged
        {"solver": "neural", "metric": "volume_difference_pct", "value": -0.4, "tau": 1.0},
        {"solver": "neural", "metric": "iou", "value": 0.97, "tau": 1.0},  # 0.03 < 0.05
        {"solver": "neural", "metric": "false_safe_pct", "value": float("nan"), "tau": 1.0},
        {"solver": "neural", "metric": "rollout_violations", "value": 0.0, "tau": 1.0},
        {"solver": "neural", "metric": "max_error", "value": 0.2, "tau": 1.0},
        {"solver": "grid", "metric": "brt_volume_pct", "value": 10.0, "tau": 1.0},
    ]
    flags = below_resolution(rows, _estimate())
    assert [(f.solver, f.metric, f.value) for f in flags] == [
        ("neural", "mse", 5e-5), ("neural", "band_max_error", 0.05),
        ("neural", "volume_error_pct", 0.35), ("neural", "volume_difference_pct", -0.4),
        ("neural", "iou", 0.97)]
    assert flags[0].resolution == pytest.approx(1e-4)
    assert flags[-1].resolution == pytest.approx(0.05)
    assert all(f.reason.startswith("below the reference's resolution") for f in flags)
    assert "mse 5e-05 < the reference's value_rms^2 0.0001" in flags[0].reason
    assert below_resolution(rows, _estimate(tau=0.5))[0].tau == 0.5
