"""The analytic Air3D barrier (``air3d_barrier.py``) as a test reference, and the
reference's zero-level error bar against it.

The construction by characteristics is checked on its own terms (the Hamiltonian is
constant along a characteristic, the barrier sheet starts where ``H = 0``) and
against the grid solution's convergence: on the sheets it ships (barrier and target)
``|V_h|`` at its points falls as the grid refines. Measured when this was written
(WENO5, 40 x 20 characteristics, 61^3 witness, one point per 0.03-cube), RMS on
31^3 / 41^3 / 61^3: barrier sheet (469 points) 4.24e-3 / 3.61e-3 / 2.95e-3, target
sheet (788) 1.76e-3 / 1.42e-3 / 6.6e-4; the front (32 points: 6.2e-3 / 6.1e-3 /
6.3e-3) and singular sheets did not converge (their points are not all on the zero
level) and are not used. At 61^3 the zero-level estimate is 5.9e-3 (order 0.5: observed
1.35, the differences correlated 0.66) against 2.95e-3 on the barrier sheet, max 5.8e-2
against 1.5e-2.
"""

import math

import numpy as np
import pytest

import air3d_barrier as ab
import gridsolver as gs
from reachbench import Grid, make_system
from reachbench.evaluation.resolution.reference_error import estimate_reference_error
from reachbench.harness.runners.grid import cached_solve, coarse_solutions
from reachbench.harness.store import ResultStore

TIMES = (0.0, 0.5, 1.0)
SIZES = (31, 41, 61)


@pytest.fixture(scope="module")
def air3d(tmp_path_factory):
    """Grid solutions on SIZES (cached in a temporary store) and the barrier sample."""
    s = make_system("air3d")
    store = ResultStore(tmp_path_factory.mktemp("cache"))
    st = gs.SolverSettings.with_accuracy("very_high")
    sols = {n: cached_solve(store, s, Grid.for_system(s, n), TIMES, st, "brt")[0] for n in SIZES}
    sample = ab.candidates(s, n=40, n_s=20)
    sample = sample.subset(np.all(np.abs(sample.points[:, :2]) <= s.extent, axis=1))
    values, slope = ab.grid_values(sols[SIZES[-1]], sample.points)
    env = ab.envelope(sample, values, slope)
    env = env.subset(np.isin(env.kind, (ab.BARRIER, ab.TARGET)))
    return s, store, st, sols, env.subset(ab.thin(env.points, 0.03))


def test_the_hamiltonian_is_constant_along_characteristics():
    s = make_system("air3d")
    th = np.linspace(-3.0, 3.0, 25) + 0.01
    x0, p0 = ab._start(s, th, 1.2 * th % np.pi)
    h0 = ab.hamiltonian(s, x0, p0)
    xs, ps = ab.characteristics(x0, p0, s, [0.3, 1.0])
    for x, p in zip(xs, ps):  # to 1e-4: a switch inside a step is found by a linear guess
        np.testing.assert_allclose(ab.hamiltonian(s, x, p), h0, atol=2e-4)
    assert np.abs(ab.hamiltonian(s, xs[0], ps[0]) - h0).max() > 0  # not read back unchanged
    # the barrier sheet starts on the boundary of the usable part: H = 0 there
    assert np.abs(ab._hamiltonian0(s, th, 0.0 * th)).max() < 1e-12
    assert np.abs(ab._hamiltonian0(s, th, ab._wrap(2 * th))).max() < 1e-12


def test_barrier_points_get_closer_to_the_grid_zero_level_as_it_refines(air3d):
    _, _, _, sols, env = air3d
    assert (env.kind == ab.BARRIER).sum() > 200 and (env.kind == ab.TARGET).sum() > 200
    for kind in (ab.BARRIER, ab.TARGET):
        pts = env.points[env.kind == kind]
        rms = [math.sqrt(np.mean(ab.grid_values(sols[n], pts)[0] ** 2)) for n in SIZES]
        assert rms[0] > rms[1] > rms[2], (kind, rms)
        # at least order 0.4 from the coarsest to the finest grid (0.55 measured)
        assert rms[2] < rms[0] * (SIZES[0] / SIZES[-1]) ** 0.4, (kind, rms)


def test_zero_level_estimate_holds_against_the_barrier(air3d):
    s, store, st, sols, env = air3d
    fine = sols[SIZES[-1]]
    est = estimate_reference_error(fine, coarse_solutions(store, s, fine.grid, TIMES, st, "brt",
                                                          levels=2))
    err = ab.grid_values(fine, env.points)[0]
    sheet = err[env.kind == ab.BARRIER]
    assert est.zero_level_rms >= math.sqrt(np.mean(sheet**2)), est.zero_level_method
    assert est.zero_level_rms >= math.sqrt(np.mean(err**2))
    assert est.zero_level_max >= np.abs(err).max(), est.zero_level_method
