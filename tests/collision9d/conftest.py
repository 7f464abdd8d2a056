"""Shared fixtures: the 9-D game, its pair systems and their (small) grid solutions."""

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid, make_system
from reachbench.core.bounds import BoundValue
from reachbench.core.projection import ProjectedValue

#: Times-to-go of the pair solves (the bound is evaluated at T).
TIMES = (0.0, 0.5, 1.0)


@pytest.fixture(scope="session")
def game():
    return make_system("collision9d")


@pytest.fixture(scope="session")
def pair_values(game):
    """``{low system name: ValueFunction}``: Air3D and the cooperative pair on 31^3 nodes
    of the pair box (coarse, a few seconds; the tests compare maps, not accuracy)."""
    out = {}
    for system in game.pair_systems():
        grid = Grid.for_system(system, 31)
        out[system.name] = gs.solve(system, grid, list(TIMES),
                                    gs.SolverSettings.with_accuracy("medium"))
    return out


@pytest.fixture(scope="session")
def bound_value(game, pair_values):
    """The pairwise bound ``B`` of the 9-D game from the pair solves."""
    bound = game.bounds()["pairwise"]
    members = [ProjectedValue(pair_values[m.system.name], m) for m in bound.members]
    return BoundValue(members, bound.side, names=[m.name for m in bound.members])


def _uniform(system, n, seed):
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    return lo + (hi - lo) * np.random.default_rng(seed).random((n, system.state_dim))


@pytest.fixture(scope="session")
def uniform():
    """``uniform(system, n, seed)``: ``n`` states uniform on the domain box, ``(n, dim)``."""
    return _uniform
