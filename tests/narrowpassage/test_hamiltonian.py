"""Both cars' Hamiltonian and optimal controls against brute force, limits included.

The admissible controls at a state are written here from the rule itself (at a
speed or steering limit the input that would push further is excluded), not
from the system's code; the extremum of ``p . f`` over a fine lattice of them,
end points and 0 included, is exact for a linear function of the inputs.
"""

import numpy as np
import pytest

from reachbench.core.systems.car5d import Car5D
from reachbench.core.systems.narrowpassage10d import NarrowPassage10D


def limit_states(system, n, rng, cars):
    """``(n, dim)`` states: uniform in the domain, then half of them moved exactly onto a
    speed or steering limit or just beyond one (inside the domain's margin)."""
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    x = lo + (hi - lo) * rng.random((n, system.state_dim))
    s = system
    choices = {3: [s.v_min, s.v_max, s.v_min - 0.01, s.v_max + 0.01],
               4: [-s.phi_max, s.phi_max, -s.phi_max - 0.02, s.phi_max + 0.02]}
    for k in range(n // 2):
        car, axis = k % cars, 3 + (k // cars) % 2
        x[k, 5 * car + axis] = choices[axis][(k // (2 * cars)) % 4]
    return x


def car_lattice(system, x, car, n=11):
    """``(a, psi, ok)``: a lattice over one car's control box and, per state, which
    of its points are admissible."""
    s = system
    a = np.union1d(np.linspace(s.a_min, s.a_max, n), [0.0])  # 0: a masked interval's end
    psi = np.union1d(np.linspace(-s.psi_max, s.psi_max, n), [0.0])
    aa, pp = (g.ravel() for g in np.meshgrid(a, psi, indexing="ij"))
    v, phi = x[:, 5 * car + 3, None], x[:, 5 * car + 4, None]
    ok = ~(((v >= s.v_max) & (aa > 0)) | ((v <= s.v_min) & (aa < 0))
           | ((phi >= s.phi_max) & (pp > 0)) | ((phi <= -s.phi_max) & (pp < 0)))
    return aa, pp, ok


def brute_force_min(system, x, p, cars, chunk=20):
    """``min`` over the joint admissible lattice of ``p . f(x, u)`` (the reaching control)."""
    if x.shape[0] > chunk:
        return np.concatenate([brute_force_min(system, x[i:i + chunk], p[i:i + chunk], cars)
                               for i in range(0, x.shape[0], chunk)])
    lat = [car_lattice(system, x, c) for c in range(cars)]
    if cars == 1:
        us = [(lat[0][0], lat[0][1])]
        ok = lat[0][2]
    else:  # every pair of the two cars' lattice points
        k1, k2 = np.meshgrid(np.arange(lat[0][0].size), np.arange(lat[1][0].size), indexing="ij")
        k1, k2 = k1.ravel(), k2.ravel()
        us = [(lat[0][0][k1], lat[0][1][k1]), (lat[1][0][k2], lat[1][1][k2])]
        ok = lat[0][2][:, k1] & lat[1][2][:, k2]
    u = tuple(np.broadcast_to(c[None, :], ok.shape) for pair in us for c in pair)
    xs = tuple(c[:, None] for c in x.T)
    f = system.dynamics(xs, u, (), np)
    vals = sum(p[:, i, None] * np.asarray(f[i]) for i in range(system.state_dim))
    return np.where(ok, vals, np.inf).min(axis=1)


@pytest.mark.parametrize("system,cars,n", [(Car5D(), 1, 400), (Car5D.for_car(2), 1, 200),
                                           (NarrowPassage10D(), 2, 120)])
def test_hamiltonian_and_controls_match_brute_force(system, cars, n):
    rng = np.random.default_rng(7)
    x = limit_states(system, n, rng, cars)
    p = rng.normal(size=x.shape)
    p[: n // 8, 3::5] = 0.0  # ties: a zero switching function plays the box centre
    h_brute = brute_force_min(system, x, p, cars)
    xs, ps = tuple(x.T), tuple(p.T)
    h = system.hamiltonian(xs, ps, np)
    np.testing.assert_allclose(h, h_brute, rtol=1e-12, atol=1e-9)
    u = system.optimal_control(xs, ps, np)
    f = system.dynamics(xs, u, (), np)
    np.testing.assert_allclose(sum(pi * fi for pi, fi in zip(ps, f)), h_brute, rtol=1e-12, atol=1e-9)
    # the optimal controls are admissible: inside the box, and never pushing past a limit
    for car in range(cars):
        a, psi = u[2 * car], u[2 * car + 1]
        v, phi = x[:, 5 * car + 3], x[:, 5 * car + 4]
        assert np.all((a >= system.a_min) & (a <= system.a_max))
        assert np.all((psi >= -system.psi_max) & (psi <= system.psi_max))
        assert not np.any((v >= system.v_max) & (a > 0)) and not np.any((v <= system.v_min) & (a < 0))
        assert not np.any((phi >= system.phi_max) & (psi > 0))
        assert not np.any((phi <= -system.phi_max) & (psi < 0))
    # and the limits were exercised: some states had a control masked to 0
    assert np.any(np.asarray(u[0]) == 0.0)


@pytest.mark.parametrize("system", [Car5D(), NarrowPassage10D()])
def test_dissipation_bounds_the_slope_at_the_limits(system):
    cars = system.state_dim // 5
    rng = np.random.default_rng(8)
    x = limit_states(system, 300, rng, cars)
    p, eps = rng.normal(size=x.shape), 1e-6
    xs = tuple(x.T)
    alphas = system.dissipation_bounds(xs, np)
    for i in range(system.state_dim):
        dp = np.zeros_like(p)
        dp[:, i] = eps
        slope = (system.hamiltonian(xs, tuple((p + dp).T), np)
                 - system.hamiltonian(xs, tuple((p - dp).T), np)) / (2 * eps)
        assert np.all(np.abs(slope) <= np.broadcast_to(alphas[i], slope.shape) + 1e-6)
