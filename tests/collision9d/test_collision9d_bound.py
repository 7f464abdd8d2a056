"""The pairwise inner bound of the 9-D game, from small grid solves of its pair systems."""

import math

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid
from reachbench.core.bounds import certain_errors
from reachbench.core.systems import Air3D, Cooperative3D
from reachbench.core.systems.collision9d import EVADER_1, EVADER_2, PURSUER

T = 1.0


def test_the_bound_is_an_inner_union_of_the_three_pairs(game):
    bound = game.bounds()["pairwise"]
    assert bound.side == "inner"
    assert [m.name for m in bound.members] == ["evader1-pursuer", "evader2-pursuer",
                                               "evader1-evader2"]
    air3d, coop = (m.system for m in bound.members[1:])
    assert isinstance(air3d, Air3D) and isinstance(coop, Cooperative3D)
    assert bound.members[0].system == air3d  # one Air3D solve serves both evaders
    assert (coop.v_e, coop.v_p) == (game.v_e, game.v_e)  # two evaders
    assert (air3d.v_e, air3d.v_p, air3d.beta) == (game.v_e, game.v_p, game.beta)
    assert game.projections() == {}  # a bound, not an exact reduction


def test_members_read_their_pair_solution_at_hand_built_states(bound_value, pair_values):
    # as in test_collision9d_maps: relative states (0.5, 0, pi/4), (-0.5, 0.5, -3pi/4)
    # and (0, 0.5, pi)
    x = np.array([[0.2, -0.1, math.pi / 2, -0.3, -0.1, -math.pi / 2,
                   0.2, 0.4, 3 * math.pi / 4]])
    air, coop = pair_values["air3d"], pair_values["cooperative3d"]
    expected = [air.value(np.array([[0.5, 0.0, math.pi / 4]]), T),
                air.value(np.array([[-0.5, 0.5, -3 * math.pi / 4]]), T),
                coop.value(np.array([[0.0, 0.5, -math.pi]]), T)]
    got = bound_value.member_values(x, T)
    np.testing.assert_allclose(got[0], np.concatenate(expected), atol=1e-12)
    assert bound_value.value(x, T)[0] == pytest.approx(min(float(e[0]) for e in expected))


def test_at_tau_zero_the_bound_is_the_target(game, bound_value, uniform):
    x = uniform(game, 2000, 10)
    b0 = bound_value.value(x, 0.0)
    l = game.target(tuple(x.T), np)
    # exact at the nodes; in between, linear interpolation of a distance (31 nodes on the
    # pair box) errs by at most h^2 / (8 r) near the collision radius, and V <= l at T
    np.testing.assert_allclose(b0, l, atol=0.05)
    assert np.all(bound_value.value(x, T) <= b0 + 1e-9)


def _swap_evaders(x):
    out = x.copy()
    out[:, EVADER_1:EVADER_1 + 3] = x[:, EVADER_2:EVADER_2 + 3]
    out[:, EVADER_2:EVADER_2 + 3] = x[:, EVADER_1:EVADER_1 + 3]
    return out


def test_permuting_the_evaders_leaves_the_bound_unchanged(game, bound_value, uniform):
    x = uniform(game, 4000, 11)
    a, b = bound_value.member_values(x, T), bound_value.member_values(_swap_evaders(x), T)
    # the evader-pursuer pairs trade places exactly
    np.testing.assert_allclose(a[:, [1, 0]], b[:, :2], atol=1e-12)
    # the cooperative pair is read at the mirrored relative state, off the nodes: equal
    # up to the interpolation error of this coarse grid
    err = np.abs(a[:, 2] - b[:, 2])
    assert np.median(err) < 3e-3 and err.max() < 0.06
    wrong = np.sign(bound_value.value(x, T)) != np.sign(bound_value.value(_swap_evaders(x), T))
    assert wrong.mean() < 0.005


def test_moving_all_three_vehicles_leaves_the_bound_unchanged(game, bound_value, uniform):
    x = uniform(game, 4000, 12)
    angle, shift = 2.3, np.array([-0.2, 0.45])
    c, s = math.cos(angle), math.sin(angle)
    moved = x.copy()
    for base in (EVADER_1, EVADER_2, PURSUER):
        moved[:, base:base + 2] = x[:, base:base + 2] @ np.array([[c, s], [-s, c]]) + shift
        moved[:, base + 2] = (x[:, base + 2] + angle + math.pi) % (2 * math.pi) - math.pi
    np.testing.assert_allclose(bound_value.member_values(x, T),
                               bound_value.member_values(moved, T), atol=1e-9)
    np.testing.assert_allclose(bound_value.gradient(x, T)[:, [2, 5, 8]],
                               bound_value.gradient(moved, T)[:, [2, 5, 8]], atol=1e-5)


@pytest.fixture(scope="module")
def paired_brts():
    """Air3D and the cooperative pair on Air3D's own box, 41^3 nodes."""
    out = []
    for system in (Air3D(), Cooperative3D()):
        grid = Grid.for_system(system, 41)
        out.append(gs.solve(system, grid, [0.0, T], gs.SolverSettings.with_accuracy("medium")))
    return out


def test_the_cooperative_pairs_brt_is_smaller_than_air3ds(paired_brts):
    """A cooperating partner is easier to avoid than a pursuer: V_coop >= V_air3d."""
    air, coop = paired_brts
    target = air.values[0] <= 0
    assert np.array_equal(target, coop.values[0] <= 0)
    a, c = air.final, coop.final
    assert np.all(c >= a - 1e-3)  # scheme error only, at a few nodes near kinks
    assert np.all(coop.brt()[~air.brt()] == False)  # noqa: E712  (inside Air3D's BRT)
    volumes = [target.mean(), coop.brt().mean(), air.brt().mean()]
    # strictly between: some states cannot be saved even cooperating (head-on, close)
    assert volumes[0] + 0.005 < volumes[1] < volumes[2] - 0.01, volumes


def test_the_certain_error_count_on_synthetic_values(game, bound_value, uniform):
    """The union itself has no certain error; shifted up by s it misses exactly the
    states with -s < B < -e."""
    x = uniform(game, 50_000, 13)
    b = bound_value.value(x, T)
    assert certain_errors(b, b, "inner", 0.0)["errors"] == 0
    shift, e = 0.1, 0.02
    got = certain_errors(b, b + shift, "inner", e)
    ordered = np.sort(b)
    expected = np.searchsorted(ordered, -e) - np.searchsorted(ordered, -shift, side="right")
    assert got["errors"] == expected > 100
    assert got["decided"] == np.searchsorted(ordered, -e)
