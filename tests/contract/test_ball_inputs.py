"""Ball (disc) input sets: the contract, check-system, numpy/torch parity and the grid.

The systems are a user's file written here (``reachbench check-system FILE.py:CLASS``
runs them): a 6-D planar rocket whose thrust lies in a disc of radius 250 (speeds to
200: magnitudes where fixed absolute tolerances fail), wrong variants of it, and
``x' = u`` with ``u`` in a disc, whose BRT is the disc of radius ``r0 + r T``.
"""

import math

import numpy as np
import pytest

from ball_systems import write_source
from reachbench.cli import main
from reachbench.core.systems import Ball, Box, make_system
from reachbench.core.systems.contract import CHECKS, check_hamiltonian, run_checks


GOOD = ["Rocket", "DiscReach", "DiscEvade"]


@pytest.fixture(scope="module")
def source(tmp_path_factory):
    return write_source(tmp_path_factory.mktemp("ball"))


def _system(source, cls):
    return make_system(f"{source}:{cls}")


@pytest.mark.parametrize("cls", GOOD)
@pytest.mark.parametrize("check", list(CHECKS))
def test_ball_systems_pass_every_contract_check(source, cls, check):
    assert CHECKS[check](_system(source, cls)) == []


def test_the_rocket_passes_check_system(source, capsys):
    rc = main(["check-system", f"{source}:Rocket"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert out.splitlines()[-1] == f"{len(CHECKS)} of {len(CHECKS)} checks passed"


@pytest.mark.parametrize("cls, words", [
    ("BoxCornerRocket", "optimal_control leaves its ball"),
    ("BoxCornerRocket", "H(x, p) != p . f(x, u*, d*)"),
    ("BackwardsRocket", "an input from the control ball beats optimal_control"),
    # a box set declared: corners outside the disc beat the disc's optimum
    ("BoxOnlyRocket", "an input from the control box beats optimal_control"),
])
def test_a_wrong_ball_player_is_caught(source, capsys, cls, words):
    rc = main(["check-system", f"{source}:{cls}"])
    out = capsys.readouterr().out
    assert rc == 1
    assert any(line.startswith("FAIL hamiltonian: ") and words in line
               for line in out.splitlines()), out


def test_the_hull_must_contain_the_ball(source):
    class Tight(_system(source, "DiscReach").__class__):
        @property
        def control_box(self):
            return Box((-0.5, -0.5), (0.5, 0.5))

    fails = CHECKS["structure"](Tight())
    assert len(fails) == 1 and "must contain the bounding box" in fails[0]


def test_state_dependent_bounds_beside_a_ball_are_refused(source):
    class Bounded(_system(source, "DiscReach").__class__):
        def control_bounds(self, x, xp):
            return (-0.5, -0.5), (0.5, 0.5)

    fails = CHECKS["structure"](Bounded())
    assert len(fails) == 1 and "control_bounds is overridden" in fails[0]


def test_relative_tolerance_admits_rounding_of_large_terms(source):
    """H summed another way differs from p . f by rounding relative to the terms involved,
    which a fixed tolerance of 1e-10 (1 + |H|) refuses where H nearly cancels; a real
    error of 1e-3 is still caught."""
    rocket = _system(source, "Rocket")

    class Reordered(rocket.__class__):
        def hamiltonian(self, x, p, xp):
            # a large term added and taken away again: exact in reals, ~1e-8 in floats
            big = 1e8 * (abs(p[0]) + abs(p[1]))
            return (super().hamiltonian(x, p, xp) + big) - big

    reordered = Reordered()
    rng = np.random.default_rng(1)  # the states and costates check_hamiltonian draws
    lo, hi = np.array(rocket.domain.lo), np.array(rocket.domain.hi)
    x = tuple((lo + (hi - lo) * rng.random((200, 6))).T)
    p = tuple(rng.normal(size=(200, 6)).T)
    h = reordered.hamiltonian(x, p, np)
    pf = sum(pi * fi for pi, fi in zip(p, rocket.dynamics(
        x, rocket.optimal_control(x, p, np), rocket.optimal_disturbance(x, p, np), np)))
    assert np.any(np.abs(h - pf) > 1e-10 * (1 + np.abs(h)))  # the former rule: a failure
    assert check_hamiltonian(reordered) == []

    class Off(rocket.__class__):
        def hamiltonian(self, x, p, xp):
            return super().hamiltonian(x, p, xp) + 1e-3 * (1 + abs(p[2]))

    assert any("H(x, p) != p . f" in line for line in check_hamiltonian(Off()))


def test_ball_formulas_in_closed_form(source):
    """H = p.f0 + s.c - r ||s|| (reach, s = G^T p), u* = c - r s/||s||, alpha as proven."""
    rocket = _system(source, "Rocket")
    rng = np.random.default_rng(4)
    x = tuple(rng.uniform(-1, 1, size=(6, 7)) * np.array([[150, 200, 200, 200, 3, 10]]).T)
    p = tuple(rng.normal(size=(6, 7)))
    c, s_ = np.cos(x[4]), np.sin(x[4])
    sw = (c * p[2] + s_ * p[3], -s_ * p[2] + c * p[3] + 0.3 * p[5])
    norm = np.hypot(*sw)
    drift = p[0] * x[2] + p[1] * x[3] - 9.81 * p[3] + p[4] * x[5]
    gust = 5.0 * np.abs(p[2])  # the disturbance maximises in reach mode
    assert np.allclose(rocket.hamiltonian(x, p, np), drift - 250 * norm + gust)
    u = rocket.optimal_control(x, p, np)
    assert np.allclose(u[0], -250 * sw[0] / norm) and np.allclose(u[1], -250 * sw[1] / norm)
    alphas = rocket.dissipation_bounds(x, np)
    assert np.allclose(alphas[2], np.abs(x[2]) * 0 + 250 * 1.0 + 5.0)  # ||(c, -s)|| = 1
    assert np.allclose(alphas[5], 250 * 0.3)
    assert rocket.speed_bound() is None  # |vx| in the drift depends on the state
    assert _system(source, "DiscReach").speed_bound() == pytest.approx(math.sqrt(2))


def test_zero_switching_plays_the_centre_with_finite_gradients(source):
    """B^T p = 0: u* is the centre; torch's gradient of H there is finite (not NaN)."""
    import torch

    evade = _system(source, "DiscEvade")
    x = (torch.zeros(3, dtype=torch.float64), torch.zeros(3, dtype=torch.float64))
    p = torch.zeros(2, 3, dtype=torch.float64, requires_grad=True)
    h = evade.hamiltonian(x, tuple(p), torch)
    h.sum().backward()
    assert torch.all(torch.isfinite(p.grad))
    d = evade.optimal_disturbance(x, tuple(p.detach()), torch)
    assert [float(v[0]) for v in d] == [0.2, -0.1]
    assert [float(v) for v in evade.optimal_disturbance((0.0, 0.0), (0.0, 0.0), np)] == [0.2, -0.1]


def test_ball_validation():
    with pytest.raises(ValueError, match="radius >= 0"):
        Ball((0.0,), -1.0)
    with pytest.raises(ValueError, match="at least one input"):
        Ball((), 1.0)
    assert Ball((1.0, -2.0), 0.5).box == Box((0.5, -2.5), (1.5, -1.5))


def test_grid_solution_converges_to_the_growing_disc(source):
    """x' = u, |u| <= 1: V = max(|x| - tau, 0) - r0 on the generic path (the compiled
    kernel takes boxes only). First order (upwind/RK1): the mean error halves as dx
    halves; WENO5/RK3 is far below it."""
    import gridsolver as gs
    from reachbench import Grid

    s = _system(source, "DiscReach")

    def solve(n, accuracy):
        grid = Grid.for_system(s, n)
        vf = gs.solve(s, grid, [0.0, s.horizon], gs.SolverSettings.with_accuracy(accuracy))
        assert vf.metadata["kernel"] == "generic"
        exact = s.exact_value(grid.components(), s.horizon, "brt", np)
        return grid, vf, float(np.abs(vf.final - exact).mean())

    errors = [solve(n, "low")[2] for n in (21, 41, 81)]
    # measured 0.050, 0.027, 0.0137
    assert errors[1] < 0.6 * errors[0] and errors[2] < 0.6 * errors[1] and errors[2] < 0.02, errors
    grid, vf, err = solve(41, "very_high")
    assert err < 2e-3  # measured 1.2e-3
    # the BRT is the disc of radius r0 + r T = 1.0 (to a node)
    r = np.hypot(*grid.components())
    inside, h = vf.final <= 0, grid.spacings[0]
    assert np.all(inside[r < 1.0 - h]) and not np.any(inside[r > 1.0 + h])


def test_every_check_runs_on_the_ball_systems(source):
    for cls in GOOD:
        assert run_checks(_system(source, cls)) == []


def test_the_training_residual_uses_the_ball_hamiltonian(source):
    """neural's HJI residual reads the system's torch H: dV/dtau - (-r ||p||) (reach)."""
    import torch

    from neural.training.losses import hji_residual

    s = _system(source, "DiscReach")
    x = torch.tensor([[0.3, 0.4], [1.0, -1.0]], dtype=torch.float64)
    p = torch.tensor([[3.0, 4.0], [0.0, 0.0]], dtype=torch.float64)
    dvdt = torch.tensor([0.1, 0.2], dtype=torch.float64)
    v = torch.full((2,), -10.0, dtype=torch.float64)  # below l: the PDE term decides
    r = hji_residual(s, "brt", x, v, dvdt, p)
    assert torch.allclose(r, torch.tensor([0.1 + 5.0, 0.2], dtype=torch.float64))


def test_rollouts_play_the_optimal_input_on_the_sphere(source):
    """Steering by u* = -x/|x| (the ball's optimum for grad V = x/|x|): a ring inside the
    BRT (|x| = 0.9 < r0 + r T = 1) reaches the target, a ring outside (1.1) does not."""
    from reachbench.evaluation.rollouts.simulation import simulate

    class Radial:
        def gradient(self, x, tau):
            return x / np.linalg.norm(x, axis=1, keepdims=True)

    s = _system(source, "DiscReach")
    angles = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    ring = np.stack([np.cos(angles), np.sin(angles)], axis=1)
    field = Radial()
    inside = simulate(s, 0.9 * ring, field, field, horizon=s.horizon, dt=0.01)
    outside = simulate(s, 1.1 * ring, field, field, horizon=s.horizon, dt=0.01)
    assert not inside.failed.any() and outside.failed.all()
    assert np.all(inside.min_target <= 0)
    # at full thrust towards the centre for T = 0.5: radius 0.6, l = 0.1 (Euler is exact)
    assert np.allclose(outside.min_target, 0.1, atol=1e-9)


def test_the_hj_peer_refuses_a_ball_system(source, monkeypatch):
    """hj's adapter hands hj_reachability boxes: a ball would be solved as its hull."""
    from types import SimpleNamespace

    from reachbench.core.errors import UsageError
    from reachbench.harness import solvers
    from reachbench.harness.runners import hj

    monkeypatch.setattr(solvers, "module_available", lambda name: True)
    request = SimpleNamespace(system=_system(source, "DiscReach"), options={})
    with pytest.raises(UsageError, match="disc_reach draws an input from a ball"):
        hj.validate_options(request)
