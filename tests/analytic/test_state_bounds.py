"""Input bounds that depend on the state: closed form, brute force, kernels, refusals.

* A velocity that must stay in ``[v_min, v_max]`` (its rate input masked at the
  limits) racing towards ``{v >= v_goal}`` has the closed form
  ``V(v, tau) = v_goal - min(v + c tau, v_max)``: the value saturates at the limit,
  where an unconstrained velocity would keep going. The grid solver reproduces it
  for either player driving the velocity, and for both at once.
* The Hamiltonian and the optimal inputs of a system whose bounds depend on the
  state in several ways agree with a brute-force extremum over a fine input
  lattice, at random states, on the limits and beyond them.
* The fused grid kernel and the generic path (the system's own Hamiltonian and
  dissipation) give the same solution: the kernels read the same bounds.
"""

from dataclasses import dataclass
from types import SimpleNamespace
from typing import ClassVar

import numpy as np
import pytest

import gridsolver as gs
from reachbench import Grid
from reachbench.core.errors import UsageError
from reachbench.core.systems.base import AbstractSystem, Box, ControlAffineSystem
from reachbench.core.systems.input_bounds import rate_limited


@dataclass(frozen=True)
class LimitedVelocity(ControlAffineSystem):
    """``v' = u + d`` with ``v`` limited to ``[v_min, v_max]`` through both inputs.

    ``driver`` picks who moves ``v``: ``"control"`` (reach; ``u in [-1, 1]``),
    ``"disturbance"`` (avoid: the disturbance drives ``v`` into the unsafe set,
    ``d in [-1, 1]``) or ``"both"`` (reach; ``u in [-1, 1]`` against ``d in [-0.5, 0.5]``).
    ``limits=False`` drops the masking (the unconstrained twin).
    """

    name: ClassVar[str] = "limitedvelocity"
    axis_names: ClassVar[tuple] = ("v",)
    driver: str = "control"
    limits: bool = True
    v_min: float = -1.0
    v_max: float = 1.0
    v_goal: float = 0.25
    horizon: float = 1.0

    @property
    def mode(self):
        return "avoid" if self.driver == "disturbance" else "reach"

    @property
    def rate(self) -> float:
        """The speed at which the driver closes in: ``c`` of the closed form."""
        return 0.5 if self.driver == "both" else 1.0

    domain = property(lambda self: Box((self.v_min,), (self.v_max,)))
    control_box = property(lambda self: Box(() if self.driver == "disturbance" else (-1.0,),
                                            () if self.driver == "disturbance" else (1.0,)))
    disturbance_box = property(lambda self: {"control": Box((), ()), "disturbance": Box((-1.0,), (1.0,)),
                                             "both": Box((-0.5,), (0.5,))}[self.driver])

    def _limited(self, box, x, xp):
        if not self.limits or not box.dim:
            return box.lo, box.hi
        lo, hi = rate_limited(x[0], self.v_min, self.v_max, box.lo[0], box.hi[0], xp)
        return (lo,), (hi,)

    def control_bounds(self, x, xp):
        return self._limited(self.control_box, x, xp)

    def disturbance_bounds(self, x, xp):
        return self._limited(self.disturbance_box, x, xp)

    def drift(self, x, xp):
        return (0.0,)

    def control_matrix(self, x, xp):
        return ((1.0,) * self.control_box.dim,)

    def disturbance_matrix(self, x, xp):
        return ((1.0,) * self.disturbance_box.dim,)

    def target(self, x, xp):
        return self.v_goal - x[0]

    def exact_value(self, x, tau, problem, xp):
        return self.v_goal - xp.minimum(x[0] + self.rate * tau, self.v_max)


# Measured on 101 nodes (max | mean error over tau = 0.5, 1): control and disturbance
# medium 0.030 | 0.0015; both medium 0.029 | 0.0017, very_high 0.016 | 0.0006, local
# 0.020 | 0.0008. The max sits at the kink v = v_max - c tau; halving the nodes
# raises the mean error 2.4-3.4 times.
@pytest.mark.parametrize("driver,accuracy,dissipation", [
    ("control", "medium", "global"), ("disturbance", "medium", "global"),
    ("both", "medium", "global"), ("both", "very_high", "global"), ("both", "medium", "local")])
def test_limited_velocity_matches_the_closed_form(driver, accuracy, dissipation):
    s = LimitedVelocity(driver=driver)
    settings = gs.SolverSettings.with_accuracy(accuracy, dissipation=dissipation)
    means = []
    for nodes in (51, 101):
        grid = Grid.for_system(s, nodes)
        vf = gs.solve(s, grid, [0.0, 0.5, 1.0], settings, problem="brt")
        err = np.abs(vf.values - np.stack([s.exact_value(grid.components(), t, "brt", np)
                                           for t in vf.times]))
        means.append(err.mean(axis=1).max())
        # the limit holds the value: at v_max it is l(v_max) at every time
        np.testing.assert_allclose(vf.values[:, -1], s.v_goal - s.v_max, atol=1e-12)
    assert err.max() < 0.045 and means[1] < 0.004, (err.max(), means)
    assert means[1] < 0.7 * means[0]  # converging


def test_without_the_limits_the_value_runs_past_them():
    """The unconstrained twin misses the closed form by about ``c tau`` at the limit:
    the masking, not the boundary extrapolation, makes the other test pass."""
    s = LimitedVelocity(limits=False)
    grid = Grid.for_system(s, 101)
    vf = gs.solve(s, grid, [0.0, 1.0], gs.SolverSettings.with_accuracy("medium"), problem="brt")
    exact = s.exact_value(grid.components(), 1.0, "brt", np)
    assert vf.values[-1, -1] < exact[-1] - 0.9


def test_optimal_control_holds_the_limit_and_rollouts_stay_in():
    """At ``v_max`` the control that wants to go faster is held at 0; an Euler rollout
    with the optimal input never passes the limit by more than one step."""
    s = LimitedVelocity()
    p_down = (np.full(3, -1.0),)  # V falls with v: the reaching control pushes v up
    u = s.optimal_control((np.array([0.0, 1.0, 1.5]),), p_down, np)[0]
    np.testing.assert_array_equal(u, [1.0, 0.0, 0.0])
    v, dt = np.linspace(-1.0, 1.0, 50), 0.01
    for _ in range(400):
        u = s.optimal_control((v,), (np.full_like(v, -1.0),), np)[0]
        v = v + dt * s.dynamics((v,), (u,), (), np)[0]
    assert v.max() <= s.v_max + dt and v.min() >= s.v_max - 1e-12


# -- brute force ---------------------------------------------------------------------

@dataclass(frozen=True)
class Coupled(ControlAffineSystem):
    """Two states, two controls, one disturbance; bounds depending on the state three ways:
    ``u0`` rate-limited by ``x0 in [-1, 1]``, ``u1`` smoothly in ``x1``, ``d0``
    rate-limited by ``x1 in [-0.5, 0.5]``. State-dependent input matrices too."""

    name: ClassVar[str] = "coupled2d"
    axis_names: ClassVar[tuple] = ("x0", "x1")
    mode: str = "avoid"
    horizon: float = 0.5

    domain = property(lambda self: Box((-1.0, -0.5), (1.0, 0.5)))
    control_box = property(lambda self: Box((-1.0, -2.0), (1.0, 2.0)))
    disturbance_box = property(lambda self: Box((-1.0,), (1.0,)))

    def control_bounds(self, x, xp):
        lo0, hi0 = rate_limited(x[0], -1.0, 1.0, -1.0, 1.0, xp)
        return (lo0, -1.5 + 0.5 * xp.cos(x[1])), (hi0, 1.0 + 0.5 * xp.sin(x[1]) ** 2)

    def disturbance_bounds(self, x, xp):
        lo, hi = rate_limited(x[1], -0.5, 0.5, -1.0, 1.0, xp)
        return (lo,), (hi,)

    def drift(self, x, xp):
        return (0.2 * x[1], -0.3 * x[0])

    def control_matrix(self, x, xp):
        return ((1.0, 0.5 * x[1]), (0.0, 1.0))

    def disturbance_matrix(self, x, xp):
        return ((0.4,), (1.0 + 0.5 * x[0],))

    def target(self, x, xp):
        return xp.sqrt(x[0] ** 2 + x[1] ** 2) - 0.3


def _admissible_lattice(lo, hi, n=21):
    """Per state, a lattice over each input's interval, endpoints included: (N, n**m, m)."""
    axes = [a[:, None] + (b - a)[:, None] * np.linspace(0.0, 1.0, n) for a, b in zip(lo, hi)]
    grids = np.meshgrid(*[np.arange(n)] * len(axes), indexing="ij")
    return np.stack([ax[:, g.ravel()] for ax, g in zip(axes, grids)], axis=-1)


def _coupled_bounds_by_hand(x):
    """The admissible boxes of :class:`Coupled` written out, independently of rate_limited."""
    x0, x1 = x
    u0_lo = np.where(x0 <= -1.0, 0.0, -1.0)
    u0_hi = np.where(x0 >= 1.0, 0.0, 1.0)
    d_lo = np.where(x1 <= -0.5, 0.0, -1.0)
    d_hi = np.where(x1 >= 0.5, 0.0, 1.0)
    return ((u0_lo, -1.5 + 0.5 * np.cos(x1)), (u0_hi, 1.0 + 0.5 * np.sin(x1) ** 2)), ((d_lo,), (d_hi,))


def _coupled_states(rng, n=300):
    x = np.column_stack([rng.uniform(-1.3, 1.3, n), rng.uniform(-0.7, 0.7, n)])
    x[:40, 0] = rng.choice([-1.0, 1.0], 40)  # exactly on the limits
    x[40:80, 1] = rng.choice([-0.5, 0.5], 40)
    return x


def _pf(system, x, p, u, d):
    """``p . f(x, u, d)`` for lattices u (N, K, m), d (N, J, q): (N, K, J)."""
    xs = tuple(c[:, None, None] for c in x.T)
    us = tuple(u[:, :, None, j] for j in range(u.shape[-1]))
    ds = tuple(d[:, None, :, j] for j in range(d.shape[-1]))
    f = system.dynamics(xs, us, ds, np)
    return sum(p[:, i, None, None] * np.asarray(f[i]) for i in range(len(f)))


def test_hamiltonian_and_optimal_inputs_match_brute_force():
    s, rng = Coupled(), np.random.default_rng(3)
    x = _coupled_states(rng)
    p = rng.normal(size=x.shape)
    (ulo, uhi), (dlo, dhi) = _coupled_bounds_by_hand(tuple(x.T))
    ulat, dlat = _admissible_lattice(ulo, uhi), _admissible_lattice(dlo, dhi)
    vals = _pf(s, x, p, ulat, dlat)  # avoid: max over u of min over d
    h_brute = vals.min(axis=2).max(axis=1)
    xs, ps = tuple(x.T), tuple(p.T)
    np.testing.assert_allclose(s.hamiltonian(xs, ps, np), h_brute, atol=1e-12)
    u, d = s.optimal_control(xs, ps, np), s.optimal_disturbance(xs, ps, np)
    for val, lo, hi in zip((*u, *d), (*ulo, *dlo), (*uhi, *dhi)):
        assert np.all((val >= lo - 1e-12) & (val <= hi + 1e-12))
    f = s.dynamics(xs, u, d, np)
    np.testing.assert_allclose(sum(pi * fi for pi, fi in zip(ps, f)), h_brute, atol=1e-12)
    # each optimal input is a best response on its own: u* against the worst d, d* against any u
    u_star = np.stack(u, axis=-1)[:, None, :]
    np.testing.assert_allclose(_pf(s, x, p, u_star, dlat).min(axis=2)[:, 0], h_brute, atol=1e-12)


def test_dissipation_uses_the_state_bounds_and_bounds_the_slope():
    s, rng = Coupled(), np.random.default_rng(4)
    x = _coupled_states(rng)
    p, eps = rng.normal(size=x.shape), 1e-6
    xs = tuple(x.T)
    alphas = s.dissipation_bounds(xs, np)
    (ulo, uhi), (dlo, dhi) = _coupled_bounds_by_hand(xs)
    um = [np.maximum(np.abs(a), np.abs(b)) for a, b in zip(ulo, uhi)]
    dm = np.maximum(np.abs(dlo[0]), np.abs(dhi[0]))
    by_hand = (np.abs(0.2 * x[:, 1]) + um[0] + np.abs(0.5 * x[:, 1]) * um[1] + 0.4 * dm,
               np.abs(0.3 * x[:, 0]) + um[1] + np.abs(1.0 + 0.5 * x[:, 0]) * dm)
    for a, b in zip(alphas, by_hand):
        np.testing.assert_allclose(a, b, atol=1e-12)
    for i in range(2):
        dp = np.zeros_like(p)
        dp[:, i] = eps
        slope = (s.hamiltonian(xs, tuple((p + dp).T), np) - s.hamiltonian(xs, tuple((p - dp).T), np)) / (2 * eps)
        assert np.all(np.abs(slope) <= alphas[i] + 1e-6)


def test_speed_bound_uses_the_hull_and_holds():
    s = LimitedVelocity(driver="both")
    # the hull [-1, 1] + [-0.5, 0.5] bounds |v'| at every state: 1.5
    assert s.has_state_bounds and s.speed_bound() == pytest.approx(1.5)
    rng = np.random.default_rng(5)
    v = rng.uniform(-3.0, 3.0, 1000)
    (ulo,), (uhi,) = s.control_bounds((v,), np)
    (dlo,), (dhi,) = s.disturbance_bounds((v,), np)
    u, d = ulo + (uhi - ulo) * rng.random(v.size), dlo + (dhi - dlo) * rng.random(v.size)
    assert np.all(np.abs(s.dynamics((v,), (u,), (d,), np)[0]) <= s.speed_bound() + 1e-12)
    assert Coupled().speed_bound() is None  # its drift depends on the state
    from reachbench.core.systems import make_system
    plain = make_system("integrator1d")
    assert not plain.has_state_bounds and plain.speed_bound() == pytest.approx(1.5)


# -- the kernels read the same bounds as the contract ----------------------------------

@dataclass(frozen=True)
class ThroughHamiltonian(AbstractSystem):
    """:class:`Coupled` seen only through its Hamiltonian: the solver's generic path."""

    name: ClassVar[str] = "coupled2d_generic"
    axis_names: ClassVar[tuple] = ("x0", "x1")
    mode: str = "avoid"
    horizon: float = 0.5
    inner: Coupled = Coupled()

    domain = property(lambda self: self.inner.domain)
    control_box = property(lambda self: self.inner.control_box)
    disturbance_box = property(lambda self: self.inner.disturbance_box)

    def target(self, x, xp):
        return self.inner.target(x, xp)

    def dynamics(self, x, u, d, xp):
        return self.inner.dynamics(x, u, d, xp)

    def hamiltonian(self, x, p, xp):
        return self.inner.hamiltonian(x, p, xp)

    def optimal_control(self, x, p, xp):
        return self.inner.optimal_control(x, p, xp)

    def optimal_disturbance(self, x, p, xp):
        return self.inner.optimal_disturbance(x, p, xp)

    def dissipation_bounds(self, x, xp):
        return self.inner.dissipation_bounds(x, xp)


@pytest.mark.parametrize("accuracy", ["low", "very_high"])
def test_fused_kernel_matches_the_generic_path(accuracy):
    s = Coupled()
    grid = Grid.for_system(s, (31, 21))
    settings = gs.SolverSettings.with_accuracy(accuracy)
    fused = gs.solve(s, grid, [0.0, 0.25, 0.5], settings)
    generic = gs.solve(ThroughHamiltonian(), grid, [0.0, 0.25, 0.5], settings)
    assert fused.metadata["kernel"] == "affine" and generic.metadata["kernel"] == "generic"
    np.testing.assert_allclose(fused.values, generic.values, atol=1e-10)
    # and the bounds matter: the constant boxes give another solution
    boxed = gs.solve(_Boxed(), grid, [0.0, 0.25, 0.5], settings)
    assert np.max(np.abs(boxed.values - fused.values)) > 1e-2


@dataclass(frozen=True)
class _Boxed(Coupled):
    """:class:`Coupled` with its constant hull boxes."""

    def control_bounds(self, x, xp):
        return ControlAffineSystem.control_bounds(self, x, xp)

    def disturbance_bounds(self, x, xp):
        return ControlAffineSystem.disturbance_bounds(self, x, xp)


def test_float32_solve_with_state_bounds():
    s = LimitedVelocity(driver="both")
    grid = Grid.for_system(s, 101)
    settings = gs.SolverSettings.with_accuracy("medium", dtype="float32")
    vf = gs.solve(s, grid, [0.0, 1.0], settings, problem="brt")
    ref = gs.solve(s, grid, [0.0, 1.0], gs.SolverSettings.with_accuracy("medium"), problem="brt")
    assert vf.values.dtype == np.float32
    np.testing.assert_allclose(vf.values, ref.values, atol=1e-5)  # the same scheme, rounded


def test_hj_refuses_state_bounds_in_one_line(monkeypatch):
    from reachbench.harness import solvers
    from reachbench.harness.runners import hj

    monkeypatch.setattr(solvers, "module_available", lambda name: True)
    request = SimpleNamespace(system=Coupled(), options={})
    with pytest.raises(UsageError, match="coupled2d has input bounds that depend on the state") as err:
        hj.validate_options(request)
    assert "\n" not in str(err.value)
