"""One CFL step count: the hj_reachability peer counts the steps the grid solver takes.

The numbers were those of the peer's own count before it used :mod:`reachbench.core.cfl`
(issue 25): the same for every case here, so the peer's step limit refuses what it did.
"""

from types import SimpleNamespace

import numpy as np
import pytest

import gridsolver as gs
from reachbench.core.cfl import count_steps
from reachbench.core.grid import Grid
from reachbench.core.systems import make_system
from reachbench.harness.runners import hj


def _request(name: str, n: int, n_times: int, cfl: float, **params):
    system = make_system(name, **params) if params else make_system(name)
    times = np.linspace(0.0, system.horizon, n_times)
    return SimpleNamespace(system=system, grid=Grid.for_system(system, n), times=times,
                           options={"cfl": cfl})


@pytest.mark.parametrize("name, n, n_times, cfl, steps", [
    ("air3d", 101, 21, 0.75, 660), ("air3d", 41, 11, 0.5, 400), ("dubins3d", 31, 5, 0.75, 28),
    ("integrator2d", 41, 3, 0.9, 34), ("car5d", 9, 2, 0.75, 315),
    ("reachavoid1d", 101, 7, 0.75, 102), ("collision6d", 7, 4, 0.75, 18),
    ("advection2d", 51, 6, 0.75, 20),
])
def test_the_peer_counts_the_steps_it_counted_before(name, n, n_times, cfl, steps):
    request = _request(name, n, n_times, cfl)
    assert hj.count_steps(request) == steps
    assert count_steps(request.system, request.grid, list(request.times), cfl) == steps


def test_the_peer_counts_the_steps_the_grid_solver_takes():
    request = _request("integrator2d", 41, 3, 0.9)
    vf = gs.solve(request.system, request.grid, request.times,
                  gs.SolverSettings.with_accuracy("low", cfl=0.9))
    assert vf.metadata["n_steps"] == hj.count_steps(request) == 34


def test_the_peer_without_cfl_uses_the_default_of_075():
    request = _request("air3d", 41, 11, 0.75)
    request.options = {}
    assert hj.count_steps(request) == count_steps(request.system, request.grid,
                                                  list(request.times), 0.75)
