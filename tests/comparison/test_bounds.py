"""Bound references: a certain one-sided claim, only errors beyond its error bar count.

The known answer: ``integrator2d``'s ``slabs`` bound. Reaching the disk means reaching
each slab ``|x_i| <= r`` that holds it, so the set lies inside the square
``max_i |x_i| <= r + c tau`` (closed form), built from two 1-D grid solves.
"""

import json
import math

import numpy as np
import pytest

from reachbench.cli import main
from reachbench.core.bounds import Bound, BoundValue, certain_errors
from reachbench.core.projection import ProjectedValue
from reachbench.core.systems import make_system
from reachbench.harness.references import plan


class _Closed:
    """A value function given by a formula ``f(x, tau)`` (its gradient numerically)."""

    def __init__(self, f):
        self.f = f

    def value(self, x, tau, outside="clamp"):
        return self.f(np.asarray(x, dtype=float), tau)

    def gradient(self, x, tau, outside="clamp"):
        x = np.asarray(x, dtype=float)
        cols = []
        for j in range(x.shape[1]):
            e = np.zeros(x.shape[1])
            e[j] = 1e-6
            cols.append((self.f(x + e, tau) - self.f(x - e, tau)) / 2e-6)
        return np.stack(cols, axis=-1)


def _exact(system):
    return _Closed(lambda x, tau: system.exact_value(tuple(x.T), tau, "brt", np))


def _slab_members(system):
    bound = system.bounds()["slabs"]
    low = bound.members[0].system
    one_d = _Closed(lambda y, tau: low.exact_value(tuple(y.T), tau, "brt", np))
    return bound, [ProjectedValue(one_d, m) for m in bound.members]


def test_the_bound_is_the_square_around_the_disks_set():
    system = make_system("integrator2d")
    bound, members = _slab_members(system)
    value = BoundValue(members, bound.side)
    rng = np.random.default_rng(0)
    x = rng.uniform(-2, 2, size=(4000, 2))
    tau = 0.6
    c = system.closing_speed
    square = np.maximum(np.abs(x).max(axis=1) - c * tau, 0) - system.radius
    np.testing.assert_allclose(value.value(x, tau), square, atol=1e-12)
    # outer: the true set lies inside the bound's set
    v = system.exact_value(tuple(x.T), tau, "brt", np)
    assert np.all(value.value(x, tau)[v <= 0] <= 1e-12)
    assert np.mean(value.value(x, tau) <= 0) > np.mean(v <= 0)  # strictly larger (corners)
    # the deciding member is the axis with the larger |x_i| (where the two do not tie at 0)
    far = np.abs(x).max(axis=1) > c * tau
    np.testing.assert_array_equal(value.active(x, tau)[far], np.argmax(np.abs(x), axis=1)[far])


def test_the_gradient_is_the_deciding_members():
    system = make_system("integrator2d")
    bound, members = _slab_members(system)
    value = BoundValue(members, bound.side)
    x = np.array([[1.5, 0.2], [-0.1, -1.7]])
    g = value.gradient(x, 0.3)
    np.testing.assert_allclose(g, [[1.0, 0.0], [0.0, -1.0]], atol=1e-6)


def test_an_exact_solution_has_no_certain_error_and_a_shifted_one_the_expected_share():
    system = make_system("integrator2d")
    bound, members = _slab_members(system)
    value = BoundValue(members, bound.side)
    rng = np.random.default_rng(1)
    x = rng.uniform(-2, 2, size=(200_000, 2))
    tau = 1.0
    b = value.value(x, tau)
    v = system.exact_value(tuple(x.T), tau, "brt", np)
    assert certain_errors(b, v, "outer", 0.0)["errors"] == 0
    # claiming 0.3 more than the truth: wrong where the bound is beyond e and v - 0.3 <= 0
    shift, e = 0.3, 0.05
    got = certain_errors(b, v - shift, "outer", e)
    expected = int(np.sum((b > e) & (v <= shift)))
    assert got["errors"] == expected > 1000
    # closed form: {v <= 0.3} is the square [-c, c]^2 dilated by r + 0.3, and it holds
    # the bound's decided complement, the square max|x_i| <= c + r + e (its corners
    # are sqrt(2) (r + e) < r + 0.3 from the inner square's)
    r, c = system.radius, system.closing_speed
    rounded = (2 * c) ** 2 + 8 * c * (r + shift) + math.pi * (r + shift) ** 2
    assert math.sqrt(2) * (r + e) < r + shift
    share = (rounded - (2 * (c + r + e)) ** 2) / 16  # the domain is [-2, 2]^2
    assert got["errors"] / 200_000 == pytest.approx(share, rel=0.03)

def test_certain_errors_count_only_beyond_the_bar_and_on_the_bounds_side():
    b = np.array([-1.0, -0.05, 0.05, 1.0])
    v = np.array([1.0, 1.0, -1.0, -1.0])
    assert certain_errors(b, v, "inner", 0.1) == {"states": 4, "decided": 1, "errors": 1,
                                                  "marked": 2}
    assert certain_errors(b, v, "outer", 0.1)["errors"] == 1
    assert certain_errors(b, v, "outer", 0.0)["errors"] == 2
    with pytest.raises(ValueError, match="error bar"):
        certain_errors(b, v, "inner", -1.0)
    with pytest.raises(ValueError, match="side"):
        Bound("b", "sideways", (object(),), "")


def test_the_plan_names_bounds_and_refuses_others():
    system = make_system("integrator2d")
    ref = plan(system, ("grid",), "slabs")
    assert (ref.kind, ref.bound) == ("bounds", "slabs")
    assert "certain" in ref.to_dict()["proves"]


@pytest.mark.slow
def test_a_run_against_a_bound_reports_only_certain_errors(tmp_path, capsys):
    import pandas as pd

    out = tmp_path / "run"
    code = main(["run", "integrator2d", "--solvers", "grid", "--reference", "slabs",
                 "--grid", "41", "--accuracy", "low", "--reference-grid", "61",
                 "--eval-samples", "20000", "--rollout-samples", "0", "--out", str(out),
                 "--results", str(tmp_path / "r")])
    assert code == 0, capsys.readouterr().err
    frame = pd.read_csv(out / "metrics.csv")
    grid = frame[(frame.solver == "grid") & (frame.tau == frame.tau.max())]
    got = dict(zip(grid.metric, grid.value))
    assert got["bound_certain_error_pct"] == 0.0  # a convergent solve is inside the bound
    assert 0 < got["bound_set_pct"] < 100
    assert "mse" not in got  # no value errors against a bound
    # the reach set grows beyond the target disk, and by what the sampled volume says
    row = grid[grid.metric == "set_beyond_boundary_pct"].iloc[0]
    disk = json.loads(row.details)["boundary_set_pct"]
    assert 0 < got["set_beyond_boundary_pct"] < got["brt_volume_pct"]
    assert abs(disk + got["set_beyond_boundary_pct"] - got["brt_volume_pct"]) < 1.0
    bars = frame[frame.metric == "reference_error_bar"]
    assert (bars.value > 0).all()
    members = {s for s in frame.solver if s.startswith("slabs/")}
    assert members == {"slabs/x1", "slabs/x2"}
    report = (out / "report.md").read_text()
    assert "certain" in report and "bound_certain_error_pct" in report


def test_a_model_that_learnt_only_its_boundary_condition_adds_nothing_beyond_it(tmp_path):
    """``set_beyond_boundary_pct``: 0 for V = l(x) at every time, the growth otherwise."""
    import reachbench

    system = make_system("integrator2d")

    def boundary_only(t, x):
        return system.target(tuple(np.asarray(x, dtype=float).T), np)

    def grown(t, x):  # the disk's radius grown by 0.5 t: a reach set beyond the target
        return boundary_only(t, x) - 0.5 * np.asarray(t, dtype=float).reshape(-1)

    shares = {}
    for name, model in (("flat", boundary_only), ("grown", grown)):
        result = reachbench.verify(model, "integrator2d", reference="slabs", solvers="neural",
                                   grid=21, times=3, eval_samples=20000, rollout_samples=0,
                                   out=tmp_path / name, results=tmp_path / "r")
        m = result.metrics
        row = m[(m.solver == "neural") & (m.metric == "set_beyond_boundary_pct")].iloc[0]
        shares[name] = (row.value, json.loads(row.details)["boundary_set_pct"])
    assert shares["flat"][0] == 0.0
    assert shares["grown"][0] > 1.0
    assert shares["flat"][1] == shares["grown"][1] > 0  # the same disk, the same samples
