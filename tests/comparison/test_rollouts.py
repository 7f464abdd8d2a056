"""Closed-loop rollouts: provably safe and deliberately bad controllers on analytic systems."""

import numpy as np
import pytest

from conftest import exact_vf
from reachbench import Grid, ValueFunction, make_system
from reachbench.evaluation.rollouts.fields import GridGradient
from reachbench.evaluation.rollouts.sampling import sample_marked_safe, sample_uniform
from reachbench.evaluation.rollouts.simulation import outside_domain, simulate, step_count


class Flipped:
    """A deliberately bad controller: steers along -grad V, i.e. towards the target."""

    def __init__(self, model):
        self.model = model

    def gradient(self, x, tau):
        return -self.model.gradient(x, tau)


def test_optimal_controller_of_a_winning_game_never_violates(safe_integrator):
    vf = exact_vf(safe_integrator)
    rng = np.random.default_rng(0)
    x0, v0, _ = sample_marked_safe(safe_integrator, vf, 2000, 1.0, rng)
    assert np.all(v0 > 0)
    res = simulate(safe_integrator, x0, vf, vf, horizon=1.0, dt=0.01)
    assert res.violations == 0
    assert np.all(res.min_target > 0)
    # the control wins by 0.5 per second: the distance never shrinks
    assert np.allclose(res.min_target, np.abs(x0[:, 0]) - safe_integrator.radius)


def test_a_controller_steering_into_the_target_violates_exactly_where_expected(safe_integrator):
    vf = exact_vf(safe_integrator)
    x0 = np.linspace(0.55, 2.0, 300)[:, None]
    res = simulate(safe_integrator, x0, Flipped(vf), vf, horizon=1.0, dt=0.01)
    # u and d both push inwards at 1.5 per second: violated iff |x0| - r <= 1.5 T
    expected = x0[:, 0] - 0.5 <= 1.5
    near = np.abs(x0[:, 0] - 2.0) < 0.02  # the last state sits on the boundary
    assert res.violations > 200
    assert np.array_equal(res.violated[~near], expected[~near])
    hit = res.violated & ~near
    assert np.allclose(res.first_violation[hit], (x0[hit, 0] - 0.5) / 1.5, atol=0.011)


def test_losing_game_violates_inside_the_true_brt_only(losing_integrator):
    ref = exact_vf(losing_integrator)
    x0 = np.linspace(-2.0, 2.0, 401)[:, None]
    res = simulate(losing_integrator, x0, ref, ref, horizon=1.0, dt=0.01)
    truth = np.abs(x0[:, 0]) <= 0.5 + 0.5 * 1.0 - 1e-9
    edge = np.abs(np.abs(x0[:, 0]) - 1.0) < 1e-6
    assert np.array_equal(res.violated[~edge], truth[~edge])


def test_periodic_wrap_and_pure_drift_match_the_closed_form():
    system = make_system("advection2d")
    x0 = sample_uniform(system, 500, np.random.default_rng(3))

    class NoInputs:
        def gradient(self, x, tau):
            return np.zeros_like(x)

    res = simulate(system, x0, NoInputs(), NoInputs(), horizon=1.0, dt=0.05, record=[0, 7])
    ks = np.arange(21) * 0.05
    shifted = x0[:, None, :] + ks[None, :, None] * np.array([system.c1, system.c2])
    expected = (np.sin(shifted[..., 0]) + np.cos(shifted[..., 1]) - system.offset).min(axis=1)
    assert np.allclose(res.min_target, expected, atol=1e-12)
    traj = res.trajectories
    assert traj.shape == (2, 21, 2)
    assert np.all((traj >= -np.pi) & (traj < np.pi))  # wrapped onto [-pi, pi)


def test_chunking_and_recording_do_not_change_results():
    system = make_system("air3d")
    grid = Grid.for_system(system, 11)
    comps = grid.components(sparse=False)
    vals = np.stack([system.target(comps, np) - 0.1 * t for t in (0.0, 0.5, 1.0)])
    vf = ValueFunction(vals, np.array([0.0, 0.5, 1.0]), grid)
    x0 = sample_uniform(system, 64, np.random.default_rng(1))
    a = simulate(system, x0, vf, vf, horizon=1.0, dt=0.02)
    b = simulate(system, x0, vf, vf, horizon=1.0, dt=0.02, chunk=40, record=[3, 40])
    assert np.array_equal(a.min_target, b.min_target)
    assert np.array_equal(a.left_domain, b.left_domain)
    assert np.allclose(b.trajectories[:, 0], x0[[3, 40]])


def test_grid_gradient_matches_the_value_function():
    system = make_system("air3d")
    grid = Grid.for_system(system, (9, 8, 10))
    rng = np.random.default_rng(2)
    vf = ValueFunction(rng.normal(size=(3, 9, 8, 10)), np.array([0.0, 0.4, 1.0]), grid)
    x = np.column_stack([rng.uniform(-1.3, 1.3, 200), rng.uniform(-1.3, 1.3, 200),
                         rng.uniform(-9, 9, 200)])
    fast = GridGradient(vf)
    for tau in (0.0, 0.25, 0.4, 0.9, 1.0):
        assert np.allclose(fast.gradient(x, tau), vf.gradient(x, tau, outside="clamp"),
                           rtol=0, atol=1e-12)


def test_states_leaving_the_box_are_flagged(safe_integrator):
    vf = exact_vf(safe_integrator)
    x0 = np.array([[1.9], [-1.95], [1.0]])
    res = simulate(safe_integrator, x0, vf, vf, horizon=1.0, dt=0.01)
    assert res.left_domain.tolist() == [True, True, False]
    assert outside_domain(safe_integrator, np.array([[2.5], [0.0]])).tolist() == [True, False]


def test_step_count_needs_a_whole_number_of_steps():
    assert step_count(1.0, 0.0025) == 400
    with pytest.raises(ValueError, match="whole number"):
        step_count(1.0, 0.003)
    with pytest.raises(ValueError):
        step_count(1.0, -0.1)


def test_rejection_sampling_keeps_only_marked_safe_states(safe_integrator):
    vf = exact_vf(safe_integrator)
    xs, vs, drawn = sample_marked_safe(safe_integrator, vf, 500, 1.0, np.random.default_rng(4),
                                       level=0.5)
    assert xs.shape == (500, 1) and np.all(vs > 0.5) and len(drawn) >= 500
    assert np.all(np.abs(xs[:, 0]) > 1.0 - 1e-9)
    with pytest.raises(RuntimeError, match="cannot draw"):
        sample_marked_safe(safe_integrator, vf, 10, 1.0, np.random.default_rng(4), level=5.0,
                           max_draws=5000)
