"""The rollout's shortcuts change no outcome: no disturbance field is asked where there is
no disturbance, and early stop keeps every verdict of the three-car (9-D) game."""

import numpy as np

from reachbench import make_system
from reachbench.evaluation.rollouts import sample_uniform, simulate


class Steer:
    """A state-dependent field: each car turns by the sign of a fixed mix of the state
    (enough to make some rollouts collide and others not)."""

    def __init__(self, dim, seed=0):
        self.w = np.random.default_rng(seed).normal(size=(dim, dim))
        self.calls = 0

    def gradient(self, x, tau):
        self.calls += 1
        return np.sin(3.0 * x @ self.w) + 0.1 * tau


class Refuses:
    """A disturbance field that must never be asked (the system has no disturbance)."""

    def gradient(self, x, tau):
        raise AssertionError("the disturbance field was queried")


def _same(a, b, names=("failed", "unverified", "target_time", "left_domain")):
    for name in names:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_a_system_without_a_disturbance_never_asks_the_disturbance_field():
    for name in ("dubins3d", "multivehicle9d"):
        system = make_system(name)
        assert system.disturbance_box.dim == 0
        x0 = sample_uniform(system, 300, np.random.default_rng(1))
        ctrl = Steer(system.state_dim)
        other = Steer(system.state_dim)  # the controller's numbers from another object
        res = simulate(system, x0, ctrl, Refuses(), horizon=1.0, dt=0.01)
        ref = simulate(system, x0, ctrl, other, horizon=1.0, dt=0.01)
        assert other.calls == 0
        _same(res, ref)
        assert 0 < res.violations < res.n  # the test rolls out both outcomes


def test_early_stop_keeps_every_three_car_verdict_and_saves_steps():
    system = make_system("multivehicle9d")
    x0 = sample_uniform(system, 600, np.random.default_rng(2))
    ctrl = Steer(9, seed=3)
    full = simulate(system, x0, ctrl, ctrl, horizon=1.0, dt=0.01)
    early = simulate(system, x0, ctrl, ctrl, horizon=1.0, dt=0.01, early_stop=True, chunk=250)
    _same(full, early, ("failed", "unverified", "target_time"))  # left_domain: steps simulated
    assert 0 < full.violations < full.n
    assert early.steps_simulated.mean() < 0.9 * full.steps_simulated.mean()
    # a stop before the end is a certain outcome: in the target, or every pair out of reach
    stopped = (early.steps_simulated < 100) & ~early.failed
    assert stopped.any()
    assert np.all(full.min_target[stopped] > 0)
