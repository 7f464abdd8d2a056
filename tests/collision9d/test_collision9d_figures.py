"""Paper Fig. 3: the slice, the pink region, the two starts and the run hook."""

import math

import numpy as np
import pytest

from reachbench.core.systems import make_system
from reachbench.core.systems.collision9d import PURSUER, VALIDATION_SLICE
from reachbench.reporting.collision9d_figures import (choose_starts, figure3, min_pair_distance,
                                                      run_figures, slice_states)

T = 1.0


class _Shifted:
    """A solver that claims ``shift`` more than the bound: its three-way region is
    ``{0 < B <= shift}``; it steers with the bound's gradient."""

    def __init__(self, bound, shift):
        self.bound, self.shift = bound, shift

    def value(self, x, tau):
        return self.bound.value(x, tau) - self.shift

    def gradient(self, x, tau):
        return self.bound.gradient(x, tau)


def test_the_slice_is_deepreachs_validation_configuration(game):
    axis, states = slice_states(game, 5)
    assert states.shape == (5, 5, 9)
    np.testing.assert_allclose(axis, np.linspace(-1, 1, 5))
    assert states[1, 3, PURSUER] == axis[1] and states[1, 3, PURSUER + 1] == axis[3]
    for d, v in VALIDATION_SLICE.items():
        assert np.all(states[..., d] == v)
    assert VALIDATION_SLICE[PURSUER + 2] == -2.54 and VALIDATION_SLICE[5] == -2.44


def test_min_pair_distance_is_the_smallest_of_three(game):
    tr = np.array([[0, 0, 0, 1, 0, 0, 0, 2, 0], [0, 0, 0, 0.3, 0.4, 0, 3, 3, 0]], dtype=float)
    np.testing.assert_allclose(min_pair_distance(game, tr), [1.0, 0.5])


def test_figure3_draws_and_picks_starts_on_the_right_sides(game, bound_value, tmp_path):
    solver = _Shifted(bound_value, 0.15)
    path = tmp_path / "fig.png"
    shown = figure3(game, solver, bound_value, path, horizon=T, n=31, candidates=4, dt=0.05)
    assert path.stat().st_size > 10_000
    _, states = slice_states(game, 31)
    b = bound_value.value(states.reshape(-1, 9), T)
    assert math.isclose(shown["union_pct"], 100 * np.mean(b <= 0))
    assert math.isclose(shown["three_way_pct"], 100 * np.mean((b > 0) & (b <= 0.15)))
    assert 0 < shown["three_way_pct"] < 100 - shown["union_pct"]
    inside, outside = shown["starts"]["inside"], shown["starts"]["outside"]
    b_in, b_out = (bound_value.value(s["x0"][None], T)[0] for s in (inside, outside))
    assert 0 < b_in <= 0.15 and inside["value"] <= 0 and inside["collides_9d"]
    assert b_out > 0.15 and outside["value"] > 0 and not outside["collides_9d"]


def test_the_run_hook_draws_only_for_the_9d_game_against_an_inner_bound(game, bound_value,
                                                                        tmp_path):
    models = {"pairwise": bound_value, "net": _Shifted(bound_value, 0.15)}
    assert run_figures(tmp_path, make_system("air3d"), models, "pairwise", {}) == []
    assert run_figures(tmp_path, game, {"net": models["net"]}, "net", {}) == []
    assert run_figures(tmp_path, game, {"pairwise": bound_value}, "pairwise", {}) == []


def test_without_a_pink_region_the_outside_start_borders_the_solvers_brt(game, bound_value,
                                                                        tmp_path):
    solver = _Shifted(bound_value, -0.05)  # claims less than the bound: no three-way region
    shown = figure3(game, solver, bound_value, tmp_path / "fig.png", horizon=T, n=21,
                    candidates=3, dt=0.05)
    assert shown["three_way_pct"] == 0 and "inside" not in shown["starts"]
    outside = shown["starts"]["outside"]
    assert 0 < outside["value"] < 0.5 and not outside["collides_9d"]


class _Asked(_Shifted):
    """A network's stand-in (``extrapolates``) that remembers how its gradient was asked."""

    extrapolates = True
    outside = "clamp"

    def __init__(self, bound, shift):
        super().__init__(bound, shift)
        self.asked = []

    def value(self, x, tau, **kw):
        return super().value(x, tau)

    def gradient(self, x, tau, **kw):
        self.asked.append(kw.get("outside"))
        return super().gradient(x, tau)


def test_the_starts_query_the_solver_as_the_run_says(game, bound_value):
    _, states = slice_states(game, 11)
    flat = states.reshape(-1, 9)
    for query, asked in (("raw", "extrapolate"), ("recentred", None)):
        solver = _Asked(bound_value, 0.15)
        choose_starts(game, solver, bound_value, flat, np.ones(len(flat), bool),
                      np.zeros(len(flat), bool), horizon=0.2, dt=0.1, candidates=1,
                      query=query)
        assert solver.asked and set(solver.asked) == {asked}, query


@pytest.mark.parametrize("options, query", [
    ({}, "recentred"),
    ({"checkpoint": "run/model.pth", "checkpoint_format": "deepreach"}, "raw"),
    ({"checkpoint": "run/model.pth", "checkpoint_format": "deepreach", "query": "recentred"},
     "recentred"),
])
def test_the_run_hook_follows_the_run_s_query_and_says_it(game, bound_value, tmp_path,
                                                          monkeypatch, options, query):
    from reachbench.reporting import collision9d_figures

    drawn = {}

    def fake_figure3(system, solver, bound, path, **kw):
        drawn.update(kw)
        return {"three_way_pct": 0.0, "query": kw["query"]}

    monkeypatch.setattr(collision9d_figures, "figure3", fake_figure3)
    models = {"pairwise": bound_value, "neural": _Shifted(bound_value, 0.15)}
    manifest = {"options": options}
    (fig,) = run_figures(tmp_path, game, models, "pairwise", manifest)
    assert drawn["query"] == query and manifest["evaluation"]["fig3"]["query"] == query
    assert f"neural queried {query}" in fig["caption"]
