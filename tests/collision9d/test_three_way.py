"""The three-way region: sampling, the two control strategies, the verdicts and metrics."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from reachbench.core.systems import make_system
from reachbench.evaluation.studies.three_way import (CAVEAT, METRICS, evaluate_three_way,
                                                     region_mask, roll_out_both, three_way_region)
from reachbench.harness.references import ReferencePlan

T = 1.0


class _Marks:
    """A stand-in solver: ``value(x) = f(x)``, a constant costate ``p`` (its inputs:
    bang-bang from ``p``; zero entries: the box centre, straight ahead)."""

    def __init__(self, f, p=None):
        self.f, self.p = f, p

    def value(self, x, tau):
        return self.f(np.asarray(x, dtype=float))

    def gradient(self, x, tau):
        g = np.zeros_like(np.asarray(x, dtype=float))
        if self.p is not None:
            g[:] = self.p
        return g


def _everything_unsafe(p=None):
    return _Marks(lambda x: np.full(x.shape[0], -1.0), p)


def _straight_line_collision(game, x0, dt=0.0025):
    """Every vehicle straight ahead (Euler is exact on lines): does l reach 0 at a step?"""
    t = np.arange(int(round(T / dt)) + 1) * dt
    pos = []
    for base, v in ((0, game.v_e), (3, game.v_e), (6, game.v_p)):
        heading = x0[:, base + 2, None]
        pos.append((x0[:, base, None] + v * t * np.cos(heading),
                    x0[:, base + 1, None] + v * t * np.sin(heading)))
    d = [np.hypot(a[0] - b[0], a[1] - b[1]) for a, b in ((pos[0], pos[2]), (pos[1], pos[2]),
                                                       (pos[0], pos[1]))]
    return (np.minimum.reduce(d) - game.beta <= 0).any(axis=1)


def test_the_region_is_marked_unsafe_and_above_the_bar(game, bound_value):
    e = 0.05
    solver = _Marks(lambda x: bound_value.value(x, T) - 0.3)  # claims 0.3 more than B
    res = three_way_region(game, solver, bound_value, horizon=T, error_bar=e, samples=4000,
                           max_tests=30, dt=0.05)
    b = bound_value.value(res.states, T)
    assert res.tested == 30 and res.drawn == 4000
    assert np.all((b > e) & (b <= 0.3))  # the tested states lie in the region
    # an independent sample of the same region: {e < B <= 0.3}
    x = np.random.default_rng(99).uniform(game.domain.lo, game.domain.hi, (20_000, 9))
    share = np.mean(region_mask(bound_value.value(x, T) - 0.3, bound_value.value(x, T), e))
    got = res.region / res.drawn
    assert 0.05 < share < 0.95
    assert abs(got - share) < 4 * math.sqrt(share * (1 - share) / 4000), (got, share)


def test_a_solver_that_is_the_bound_has_no_region(game, bound_value):
    res = three_way_region(game, bound_value, bound_value, horizon=T, error_bar=0.0,
                           samples=3000, max_tests=10)
    assert res.region == 0 and res.tested == 0
    assert res.shares()["three_way_consistent_pct"] == (0, 0)


def test_straight_ahead_verdicts_match_the_closed_form(game, bound_value):
    """A solver with a zero gradient plays straight ahead for both players: its own
    controller's verdicts are those of straight lines."""
    res = three_way_region(game, _everything_unsafe(), bound_value, horizon=T, error_bar=0.0,
                           samples=400, max_tests=40, dt=0.01)
    assert res.tested == 40 and res.region == np.sum(bound_value.value(
        np.random.default_rng([0, 0x3A7]).uniform(game.domain.lo, game.domain.hi, (400, 9)),
        T) > 0)
    assert np.all(bound_value.value(res.states, T) > 0)
    np.testing.assert_array_equal(res.failed_own,
                                  _straight_line_collision(game, res.states, dt=0.01))
    # the verdicts partition the tested states
    total = res.consistent.astype(int) + res.escaped + res.unverified
    assert np.all(total == 1)
    assert 0 < res.failed_own.sum() < res.tested


def test_hand_built_states_escaped_and_consistent(game, bound_value):
    # the pursuer turns clockwise on a small circle below; the evaders fly head-on 0.9
    # apart: straight ahead they collide, steering with the cooperative pair they part
    head_on = [-0.45, 0.3, 0.0, 0.45, 0.3, math.pi, 0.0, -0.4, 0.0]
    # the pursuer 0.3 straight ahead of evader 1, coming at it: nothing escapes
    rammed = [0.0, 0.0, 0.0, 0.6, 0.6, 0.0, 0.3, 0.0, -math.pi]
    solver = _everything_unsafe(p=np.eye(9)[8])
    f_own, f_bound, u_own, u_bound = roll_out_both(game, solver, bound_value,
                                                   np.array([head_on, rammed]), horizon=T)
    np.testing.assert_array_equal(f_own, [True, True])
    np.testing.assert_array_equal(f_bound, [False, True])
    assert not u_bound[0]  # a verified escape


def test_bad_inputs_are_refused(game, bound_value):
    outer = SimpleNamespace(side="outer", value=bound_value.value)
    with pytest.raises(ValueError, match="inner bound"):
        three_way_region(game, bound_value, outer, horizon=T, error_bar=0.0)
    with pytest.raises(ValueError, match="error bar"):
        three_way_region(game, bound_value, bound_value, horizon=T, error_bar=-0.1)
    with pytest.raises(ValueError, match="avoid problems"):
        three_way_region(make_system("integrator2d"), bound_value, bound_value, horizon=T,
                         error_bar=0.0)


def _ctx(game, models, plan, tmp_path):
    rows, notes = [], []

    def add_metric(solver, metric, value, unit="", **extra):
        rows.append({"solver": solver, "metric": metric, "value": float(value), "unit": unit,
                     **extra})

    request = SimpleNamespace(reference_plan=plan, progress=False)
    return SimpleNamespace(system=game, models=models, rows=rows, notes=notes, request=request,
                           staging=tmp_path, add_metric=add_metric, note=notes.append)


def test_the_stage_hook_writes_the_metrics_and_the_caveat(game, bound_value, tmp_path):
    plan = ReferencePlan("pairwise", "bounds", bound="pairwise")
    ctx = _ctx(game, {"pairwise": bound_value, "net": _everything_unsafe()}, plan, tmp_path)
    ctx.rows.append({"solver": "pairwise", "metric": "reference_error_bar", "value": 0.02,
                     "tau": T})
    summary = evaluate_three_way(ctx, T, samples=500, max_tests=8, dt=0.01)
    assert summary["error_bar"] == 0.02 and set(summary["solvers"]) == {"net"}
    written = {r["metric"] for r in ctx.rows if r["solver"] == "net"}
    assert written == set(METRICS)
    from reachbench.evaluation.scoring.metrics import METRICS as REGISTRY
    for r in ctx.rows:  # every one described once, in the registry, with the unit written
        if r["solver"] == "net":
            assert REGISTRY[r["metric"]].unit == r["unit"], r["metric"]
    assert any(CAVEAT in n for n in ctx.notes)
    assert "proves nothing about all strategies" in CAVEAT
    saved = np.load(tmp_path / "three_way" / "net.npz")
    assert saved["x0"].shape == (8, 9)
    # not a bound reference: nothing to do
    exact = ReferencePlan("grid", "exact", solver="grid")
    assert evaluate_three_way(_ctx(game, {}, exact, tmp_path), T) is None


class _Recording(_Marks):
    """Remembers every state its gradient was asked for."""

    def __init__(self, f, p=None):
        super().__init__(f, p)
        self.asked = []

    def gradient(self, x, tau):
        self.asked.append(np.array(x))
        return super().gradient(x, tau)


def test_the_solver_is_asked_where_its_box_holds_the_vehicles(game, bound_value):
    """All three vehicles fly out of the box together (straight ahead, side by side):
    the solver still sees the situation inside its box, and the escape is verified."""
    solver = _Recording(lambda x: np.full(x.shape[0], -1.0))
    side_by_side = np.array([[0.5, 0.0, 0.0, 0.5, 0.6, 0.0, 0.5, -0.6, 0.0]])
    f_own, f_bound, u_own, _ = roll_out_both(game, solver, bound_value, side_by_side,
                                             horizon=T, dt=0.01)
    asked = np.concatenate(solver.asked)
    assert np.abs(asked[:, [0, 1, 3, 4, 6, 7]]).max() <= game.extent  # though x reaches 1.25
    assert not f_own[0] and not u_own[0]  # straight ahead, parallel: no collision


class _Foreign(_Recording):
    """A network's stand-in: it answers beyond its box (``extrapolates``), so raw queries
    reach it as they are, with ``outside="extrapolate"``."""

    extrapolates = True
    outside = "clamp"

    def value(self, x, tau, **kw):
        return super().value(x, tau)

    def gradient(self, x, tau, **kw):
        return super().gradient(x, tau)


def test_raw_queries_ask_the_solver_about_the_state_itself(game, bound_value):
    """The same side-by-side flight as above, queried raw: the solver is asked about the
    states beyond the box, as DeepReach's own code asks its network."""
    solver = _Foreign(lambda x: np.full(x.shape[0], -1.0))
    side_by_side = np.array([[0.5, 0.0, 0.0, 0.5, 0.6, 0.0, 0.5, -0.6, 0.0]])
    roll_out_both(game, solver, bound_value, side_by_side, horizon=T, dt=0.01, query="raw")
    asked = np.concatenate(solver.asked)
    assert asked[:, 0].max() > game.extent  # the evader flew out, and was asked there


@pytest.mark.parametrize("options, query", [
    ({}, "recentred"),  # the project's own network
    ({"checkpoint": "run/model.pth", "checkpoint_format": "deepreach"}, "raw"),  # foreign
    ({"checkpoint": "run/model.pth", "checkpoint_format": "deepreach", "query": "recentred"},
     "recentred"),
])
def test_the_stage_hook_queries_each_solver_as_the_rollouts_do(game, bound_value, tmp_path,
                                                               options, query):
    plan = ReferencePlan("pairwise", "bounds", bound="pairwise")
    solver = _Foreign(lambda x: np.full(x.shape[0], -1.0))
    ctx = _ctx(game, {"pairwise": bound_value, "neural": solver}, plan, tmp_path)
    ctx.request.options = options
    summary = evaluate_three_way(ctx, T, samples=200, max_tests=2, dt=0.05)
    assert summary["solvers"]["neural"]["query"] == query
    note = next(n for n in ctx.notes if "three-way region" in n)
    assert f"neural queried {query}" in note
    details = [r["details"] for r in ctx.rows if r["metric"] == "three_way_region_pct"]
    assert f'"query":"{query}"' in details[0].replace(" ", "")
    assert str(np.load(tmp_path / "three_way" / "neural.npz")["query"]) == query


def test_the_report_says_how_the_three_way_rollouts_queried_each_solver():
    from reachbench.reporting.report import _three_way_queries

    summary = {"solvers": {"neural": {"query": "raw"}, "grid": {"query": "recentred"}}}
    assert _three_way_queries(summary) == "; queried (--query): neural raw, grid recentred"
    assert _three_way_queries({"solvers": {}}) == ""
