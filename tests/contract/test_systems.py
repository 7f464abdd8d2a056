"""Every registered system honours the same contract, in numpy and in torch."""

import numpy as np
import pytest
import torch

from reachbench.core.systems import SYSTEMS, make_system

NAMES = sorted(SYSTEMS)


def _random_state(system, n, rng):
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    return lo + (hi - lo) * rng.random((n, system.state_dim))


def _full(v, n):
    return np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()


@pytest.fixture(params=NAMES)
def system(request):
    return make_system(request.param)


def test_numpy_and_torch_agree(system):
    rng = np.random.default_rng(0)
    n = 64
    x = _random_state(system, n, rng)
    p = rng.normal(size=(n, system.state_dim))
    xn, pn = tuple(x.T), tuple(p.T)
    xt = tuple(torch.tensor(x, dtype=torch.float64).unbind(-1))
    pt = tuple(torch.tensor(p, dtype=torch.float64).unbind(-1))
    pairs = [
        (system.hamiltonian(xn, pn, np), system.hamiltonian(xt, pt, torch)),
        (system.target(xn, np), system.target(xt, torch)),
    ]
    for a, b in zip(system.optimal_control(xn, pn, np), system.optimal_control(xt, pt, torch)):
        pairs.append((a, b))
    for a, b in zip(system.optimal_disturbance(xn, pn, np), system.optimal_disturbance(xt, pt, torch)):
        pairs.append((a, b))
    for a, b in zip(system.dissipation_bounds(xn, np), system.dissipation_bounds(xt, torch)):
        pairs.append((a, b))
    if system.has_obstacle:
        pairs.append((system.obstacle(xn, np), system.obstacle(xt, torch)))
    for a, b in pairs:
        b = b.numpy() if isinstance(b, torch.Tensor) else b
        np.testing.assert_allclose(_full(a, n), _full(b, n), rtol=1e-12, atol=1e-12)


def test_optimal_inputs_attain_the_hamiltonian(system):
    """H(x, p) = p . f(x, u*, d*), and no input pair in the box beats the roles."""
    rng = np.random.default_rng(1)
    n = 200
    x = tuple(_random_state(system, n, rng).T)
    p = tuple(rng.normal(size=(n, system.state_dim)).T)
    u = system.optimal_control(x, p, np)
    d = system.optimal_disturbance(x, p, np)
    f = system.dynamics(x, u, d, np)
    h = system.hamiltonian(x, p, np)
    np.testing.assert_allclose(_full(sum(pi * fi for pi, fi in zip(p, f)), n), _full(h, n), atol=1e-12)
    # perturbing either input within its bounds at x (state-dependent where the system
    # says so) never helps that player (avoid: the control maximises, the disturbance
    # minimises)
    def bounds(which, box):
        own = getattr(system, f"{which}_bounds", None)
        lo, hi = own(x, np) if own is not None else (box.lo, box.hi)
        return [(_full(a, n), _full(b, n)) for a, b in zip(lo, hi)]

    u_bounds = bounds("control", system.control_box)
    d_bounds = bounds("disturbance", system.disturbance_box)
    for a, b in u_bounds + d_bounds:
        assert np.all(a <= b)
    hn = _full(h, n)
    for _ in range(5):
        u_alt = tuple(lo + (hi - lo) * rng.random(n) for lo, hi in u_bounds)
        d_alt = tuple(lo + (hi - lo) * rng.random(n) for lo, hi in d_bounds)
        h_u = _full(sum(pi * fi for pi, fi in zip(p, system.dynamics(x, u_alt, d, np))), n)
        h_d = _full(sum(pi * fi for pi, fi in zip(p, system.dynamics(x, u, d_alt, np))), n)
        if system.control_sign > 0:
            assert np.all(h_u <= hn + 1e-12) and np.all(h_d >= hn - 1e-12)
        else:
            assert np.all(h_u >= hn - 1e-12) and np.all(h_d <= hn + 1e-12)


def test_dissipation_bounds_the_hamiltonian_slope(system):
    """alpha_i(x) >= |dH/dp_i| (finite differences of H in p)."""
    rng = np.random.default_rng(2)
    n, eps = 300, 1e-6
    x = tuple(_random_state(system, n, rng).T)
    p = rng.normal(size=(n, system.state_dim))
    alphas = system.dissipation_bounds(x, np)
    for i in range(system.state_dim):
        dp = np.zeros_like(p)
        dp[:, i] = eps
        slope = (system.hamiltonian(x, tuple((p + dp).T), np) - system.hamiltonian(x, tuple((p - dp).T), np)) / (2 * eps)
        assert np.all(np.abs(_full(slope, n)) <= _full(alphas[i], n) + 1e-6)


def test_domain_and_axes_are_consistent(system):
    assert len(system.axis_names) == system.state_dim == system.domain.dim
    for a in system.periodic_axes:
        assert 0 <= a < system.state_dim
    assert system.horizon > 0
    assert system.mode in ("avoid", "reach")
    params = system.parameters()
    assert "horizon" in params
