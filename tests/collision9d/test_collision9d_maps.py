"""The 9-D game's three pairwise maps: hand-built states, the pair dynamics, invariances."""

import math

import numpy as np
import pytest

from reachbench.core.systems.collision9d import EVADER_1, EVADER_2, PURSUER

N = 300


def _members(game):
    return {m.name: m for m in game.pairwise_members()}


def _pair_inputs(name, u, d):
    """The pair game's (controls, disturbances) from the 9-D inputs."""
    return {"evader1-pursuer": ((u[0],), d), "evader2-pursuer": ((u[1],), d),
            "evader1-evader2": ((u[0], u[1]), ())}[name]


def _inputs(box, rng):
    return tuple(lo + (hi - lo) * rng.random(N) for lo, hi in zip(box.lo, box.hi))


def _full(v):
    return np.broadcast_to(np.asarray(v, dtype=float), (N,))


def _angle_close(a, b, atol=1e-12):
    np.testing.assert_allclose(np.cos(a), np.cos(b), atol=atol)
    np.testing.assert_allclose(np.sin(a), np.sin(b), atol=atol)


def test_hand_built_states_map_to_the_expected_relative_coordinates(game):
    # evader 1 at (0.2, -0.1) facing +y; the pursuer 0.5 ahead of it, turned 45 deg left of
    # it; evader 2 0.5 to evader 1's left (its frame), facing the opposite way
    x = np.array([[0.2, -0.1, math.pi / 2, -0.3, -0.1, -math.pi / 2,
                   0.2, 0.4, 3 * math.pi / 4]])
    m = _members(game)
    np.testing.assert_allclose(m["evader1-pursuer"].map_states(x), [[0.5, 0.0, math.pi / 4]],
                               atol=1e-12)
    coop = m["evader1-evader2"].map_states(x)
    np.testing.assert_allclose(coop[:, :2], [[0.0, 0.5]], atol=1e-12)
    _angle_close(coop[:, 2], [math.pi])
    assert -math.pi <= coop[0, 2] < math.pi  # wrapped onto the periodic axis
    # evader 2 faces -y: the pursuer, at (+0.5, +0.5) in the world, is behind-right of it
    np.testing.assert_allclose(m["evader2-pursuer"].map_states(x),
                               [[-0.5, 0.5, -3 * math.pi / 4]], atol=1e-12)


def test_the_target_is_the_smallest_pair_target(game, uniform):
    x = uniform(game, N, 0)
    pair_l = [m.system.target(tuple(m.map_states(x).T), np) for m in game.pairwise_members()]
    np.testing.assert_allclose(game.target(tuple(x.T), np), np.minimum.reduce(pair_l),
                               atol=1e-12)
    # the evader-evader distance counts: two evaders touching, the pursuer far away
    touching = np.array([0.0, 0.0, 0.0, 0.1, 0.0, 1.0, 0.9, 0.9, 0.0])
    assert game.target(tuple(touching), np) == pytest.approx(0.1 - game.beta)


@pytest.mark.parametrize("name", ["evader1-pursuer", "evader2-pursuer", "evader1-evader2"])
def test_each_map_moves_with_its_pair_games_dynamics(game, uniform, name):
    """d/dt phi(x) = f_pair(phi(x), u_pair, d_pair): the pair game is exact for the pair."""
    member = _members(game)[name]
    rng = np.random.default_rng(1)
    x = uniform(game, N, 1)
    u, d = _inputs(game.control_box, rng), _inputs(game.disturbance_box, rng)
    flow = np.stack([_full(f) for f in game.dynamics(tuple(x.T), u, d, np)], axis=-1)
    lhs = np.einsum("nkj,nj->nk", member.jacobian(x), flow)
    y = member.map_states(x)
    pu, pd = _pair_inputs(name, u, d)
    rhs = np.stack([_full(f) for f in member.system.dynamics(tuple(y.T), pu, pd, np)], axis=-1)
    np.testing.assert_allclose(lhs, rhs, atol=1e-6)


@pytest.mark.parametrize("name", ["evader1-pursuer", "evader2-pursuer", "evader1-evader2"])
def test_hamiltonians_agree_through_the_chain_rule(game, uniform, name):
    """H_9d(x, J^T p) = H_pair(phi(x), p): the vehicle outside the pair has a zero costate,
    so its input drops out, and the optimal inputs of the pair are the 9-D game's."""
    member = _members(game)[name]
    rng = np.random.default_rng(2)
    x = uniform(game, N, 2)
    p3 = rng.normal(size=(N, 3))
    p9 = np.einsum("nk,nkj->nj", p3, member.jacobian(x))
    y = member.map_states(x)
    h9 = game.hamiltonian(tuple(x.T), tuple(p9.T), np)
    h3 = member.system.hamiltonian(tuple(y.T), tuple(p3.T), np)
    np.testing.assert_allclose(_full(h9), _full(h3), atol=1e-5)
    u9 = game.optimal_control(tuple(x.T), tuple(p9.T), np)
    u3 = member.system.optimal_control(tuple(y.T), tuple(p3.T), np)
    for a, b in zip(_pair_inputs(name, u9, ())[0], u3):
        assert np.mean(_full(a) == _full(b)) > 0.99  # ties at switching surfaces aside


def _swap_evaders(x):
    out = x.copy()
    out[:, EVADER_1:EVADER_1 + 3], out[:, EVADER_2:EVADER_2 + 3] = \
        x[:, EVADER_2:EVADER_2 + 3], x[:, EVADER_1:EVADER_1 + 3]
    return out


def test_permuting_the_evaders_permutes_the_pairs(game, uniform):
    x = uniform(game, N, 3)
    swapped = _swap_evaders(x)
    m = _members(game)
    np.testing.assert_allclose(game.target(tuple(x.T), np), game.target(tuple(swapped.T), np),
                               atol=1e-12)
    np.testing.assert_allclose(m["evader1-pursuer"].map_states(swapped),
                               m["evader2-pursuer"].map_states(x), atol=1e-12)
    np.testing.assert_allclose(m["evader2-pursuer"].map_states(swapped),
                               m["evader1-pursuer"].map_states(x), atol=1e-12)
    # the cooperative pair is seen from the other evader: its own symmetry
    coop = m["evader1-evader2"]
    a = coop.map_states(swapped)
    b = np.stack(coop.system.swapped_state(tuple(coop.map_states(x).T), np), axis=-1)
    np.testing.assert_allclose(a[:, :2], b[:, :2], atol=1e-12)
    _angle_close(a[:, 2], b[:, 2])


def test_the_cooperative_game_looks_the_same_from_either_evader(game, uniform):
    """S(y) = swapped_state(y) moves with the cooperative dynamics when the two swap their
    turn rates, and S(S(y)) = y: the game, hence its value, is symmetric under S."""
    coop = game.pair_systems()[1]
    rng = np.random.default_rng(4)
    y = uniform(coop, N, 4)
    u = _inputs(coop.control_box, rng)
    eps = 1e-6
    f = np.stack([_full(c) for c in coop.dynamics(tuple(y.T), u, (), np)], axis=-1)

    def s(z):
        return np.stack(coop.swapped_state(tuple(z.T), np), axis=-1)

    diff = s(y + eps * f) - s(y - eps * f)
    diff[:, 2] = (diff[:, 2] + math.pi) % (2 * math.pi) - math.pi  # the angle, not the jump
    ds = diff / (2 * eps)
    rhs = np.stack([_full(c) for c in coop.dynamics(tuple(s(y).T), (u[1], u[0]), (), np)], -1)
    np.testing.assert_allclose(ds, rhs, atol=1e-5)
    back = s(s(y))
    np.testing.assert_allclose(back[:, :2], y[:, :2], atol=1e-12)
    _angle_close(back[:, 2], y[:, 2])


def test_moving_all_three_vehicles_together_changes_nothing(game, uniform):
    x = uniform(game, N, 5)
    angle, shift = -1.1, np.array([0.35, -0.6])
    c, s = math.cos(angle), math.sin(angle)
    moved = x.copy()
    for base in (EVADER_1, EVADER_2, PURSUER):
        p = x[:, base:base + 2]
        moved[:, base:base + 2] = p @ np.array([[c, s], [-s, c]]) + shift
        moved[:, base + 2] = x[:, base + 2] + angle
    np.testing.assert_allclose(game.target(tuple(x.T), np), game.target(tuple(moved.T), np),
                               atol=1e-12)
    for m in game.pairwise_members():
        a, b = m.map_states(x), m.map_states(moved)
        np.testing.assert_allclose(a[:, :2], b[:, :2], atol=1e-12)
        _angle_close(a[:, 2], b[:, 2])


def test_the_pair_boxes_cover_every_joint_state(game, uniform):
    x = uniform(game, 20_000, 6)
    for m in game.pairwise_members():
        y = m.map_states(x)
        assert np.abs(y[:, :2]).max() <= m.system.extent
        assert np.all((y[:, 2] >= -math.pi) & (y[:, 2] < math.pi))
    # the farthest pair: opposite corners, the viewer facing along the diagonal
    corner = np.array([[-1.0, -1.0, math.pi / 4, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0]])
    y = _members(game)["evader1-pursuer"].map_states(corner)
    assert math.isclose(y[0, 0], game.pair_systems()[0].extent)


def test_the_rate_bound_is_the_fastest_pair(game):
    assert game.target_rate_bound() == 1.5
    faster = type(game)(v_e=1.0, v_p=0.25)
    assert faster.target_rate_bound() == 2.0  # the two evaders closing head-on


def test_the_closed_form_jacobians_match_central_differences(game, uniform):
    from reachbench.core.projection import Projection

    x = uniform(game, N, 7)
    for m in game.pairwise_members():
        np.testing.assert_allclose(m.jacobian(x), Projection.jacobian(m, x), atol=1e-7)


def test_recentring_moves_the_situation_into_the_box_and_changes_nothing(game, uniform):
    x = uniform(game, N, 8)
    far = x.copy()
    far[:, [EVADER_1, EVADER_2, PURSUER]] = 0.5 * x[:, [EVADER_1, EVADER_2, PURSUER]] + 3.0
    ys = [EVADER_1 + 1, EVADER_2 + 1, PURSUER + 1]
    far[:, ys] = 0.5 * x[:, ys] - 2.5
    moved = game.recentre(far)
    assert np.all(np.abs(moved[:, [0, 1, 3, 4, 6, 7]]) <= 0.5 + 1e-12)  # half of the spread
    np.testing.assert_array_equal(moved[:, [2, 5, 8]], far[:, [2, 5, 8]])
    np.testing.assert_allclose(game.target(tuple(moved.T), np), game.target(tuple(far.T), np),
                               atol=1e-12)
    for m in game.pairwise_members():
        np.testing.assert_allclose(m.map_states(moved), m.map_states(far), atol=1e-12)
