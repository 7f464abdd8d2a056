"""The verification papers' systems: dubins3d's roles follow set_mode; multivehicle9d's pair maps."""

import numpy as np
import pytest

from reachbench.core.errors import UsageError
from reachbench.core.projection import Projection
from reachbench.core.systems import make_system


def test_dubins3d_roles_follow_set_mode():
    avoid, reach = make_system("dubins3d"), make_system("dubins3d", {"set_mode": "reach"})
    p = (0.0, 0.0, 1.0)
    assert avoid.mode == "avoid" and avoid.optimal_control((0.0, 0.0, 0.0), p, np) == (1.1,)
    assert reach.mode == "reach" and reach.optimal_control((0.0, 0.0, 0.0), p, np) == (-1.1,)
    assert reach.parameters() != avoid.parameters()  # the cache key sees the mode
    with pytest.raises(UsageError, match="set_mode='both'"):
        make_system("dubins3d", {"set_mode": "both"})


def _states(system, n=50, seed=0):
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    return lo + (hi - lo) * np.random.default_rng(seed).random((n, system.state_dim))


def test_multivehicle9d_pair_targets_make_up_its_target():
    """Each pair map lands where the cooperative pair's target is that pair's distance,
    so the bound's members' targets have the 9-D target as their minimum."""
    system = make_system("multivehicle9d")
    x = _states(system)
    members = system.pairwise_members()
    pair_l = [m.system.target(tuple(m.map_states(x).T), np) for m in members]
    d12, d13, d23 = system.pair_distances(tuple(x.T), np)
    for got, want in zip(pair_l, (d12, d13, d23)):
        np.testing.assert_allclose(got, want - 0.25, atol=1e-12)
    np.testing.assert_allclose(np.min(pair_l, axis=0), system.target(tuple(x.T), np), atol=1e-12)
    assert system.bounds()["pairwise"].side == "inner"
    coop = members[0].system
    assert (coop.name, coop.v_e, coop.v_p, coop.omega_max) == ("cooperative3d", 0.6, 0.6, 1.1)


def test_multivehicle9d_pair_jacobians_match_differences():
    system = make_system("multivehicle9d")
    x = _states(system, seed=1)
    for member in system.pairwise_members():
        np.testing.assert_allclose(member.jacobian(x), Projection.jacobian(member, x), atol=1e-7)


def test_multivehicle9d_recentre_keeps_the_target():
    system = make_system("multivehicle9d")
    x = _states(system, seed=2)
    x[:, [0, 2, 4]] += 0.8  # the cars drift out of the box together
    y = system.recentre(x)
    np.testing.assert_allclose(system.target(tuple(y.T), np), system.target(tuple(x.T), np))
    assert np.all(np.abs(y[:, :6]) <= 1.0 + 1e-12)
    np.testing.assert_array_equal(y[:, 6:], x[:, 6:])
