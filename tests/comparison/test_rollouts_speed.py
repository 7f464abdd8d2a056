"""The rollout's shortcuts change no outcome: no disturbance field is asked where there is
no disturbance, and early stop keeps every verdict of the three-car (9-D) game."""

import numpy as np

from reachbench import make_system
from reachbench.evaluation.rollouts.sampling import sample_uniform
from reachbench.evaluation.rollouts.simulation import simulate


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


def test_the_value_kernel_is_the_value_functions_clamped_value_bit_for_bit():
    from reachbench import Grid, ValueFunction
    from reachbench.evaluation.rollouts.fields import GridGradient

    system = make_system("dubins3d")
    grid = Grid.for_system(system, 17)
    rng = np.random.default_rng(5)
    vf = ValueFunction(rng.normal(size=(3, *grid.shape)), np.array([0.0, 0.4, 1.0]), grid)
    lo, hi = np.asarray(system.domain.lo), np.asarray(system.domain.hi)
    x = rng.uniform(lo - 0.3, hi + 0.3, (3000, 3))  # some beyond the box, headings wrapped
    fast = GridGradient(vf)
    fast._parallel_min = 1000
    for tau in (0.0, 0.4, 0.65, 1.0):
        for n in (7, 3000):  # the serial and the parallel kernel
            np.testing.assert_array_equal(fast.value(x[:n], tau),
                                          vf.value(x[:n], tau, outside="clamp"))


def test_a_pairwise_bound_controller_rolls_out_the_same_with_the_fast_fields():
    """multivehicle9d's pairwise bound (members on random pair grids): the fast fields of
    gradient_field give the bound's numbers and the same rollout outcomes."""
    from reachbench import Grid, ValueFunction
    from reachbench.core.bounds import BoundValue
    from reachbench.core.projection import ProjectedValue
    from reachbench.evaluation.rollouts.fields import gradient_field

    system = make_system("multivehicle9d")
    bound = system.bounds()["pairwise"]
    rng = np.random.default_rng(6)
    members = []
    for m in bound.members:
        grid = Grid.for_system(m.system, 9)
        values = rng.normal(size=(2, *grid.shape)) + m.system.target(tuple(grid.states().T), np) \
            .reshape(grid.shape)
        members.append(ProjectedValue(ValueFunction(values, np.array([0.0, 1.0]), grid), m))
    slow = BoundValue(members, bound.side, [m.name for m in bound.members])
    fast = gradient_field(slow)
    x0 = sample_uniform(system, 120, np.random.default_rng(7))
    for tau in (0.0, 0.3, 1.0):
        np.testing.assert_array_equal(fast.value(x0, tau), slow.value(x0, tau))
        np.testing.assert_array_equal(fast.active(x0, tau), slow.active(x0, tau))

    class Plain:  # the bound without the fast fields (gradient_field leaves it alone)
        def gradient(self, x, tau):
            return slow.gradient(x, tau)

    a = simulate(system, x0, slow, slow, horizon=1.0, dt=0.04, early_stop=True)
    b = simulate(system, x0, Plain(), Plain(), horizon=1.0, dt=0.04, early_stop=True)
    _same(a, b)
    assert 0 < a.violations < a.n


def test_the_pairwise_heading_bound_is_sound_and_never_looser_than_the_rate_bound():
    """l after any turn inputs over the time left stays above l - target_fall_bound, and
    the bound is at most 2 v t (the rate bound), attained by two cars head on."""
    system = make_system("multivehicle9d")
    rng = np.random.default_rng(8)
    x = sample_uniform(system, 400, rng)
    dt, steps = 0.01, 60
    fall = system.target_fall_bound(tuple(x.T), steps * dt, np)
    assert np.all(fall >= 0) and np.all(fall <= 2 * system.velocity * steps * dt + 1e-12)
    l0 = system.target(tuple(x.T), np)
    for trial in range(20):  # random and adversarial-looking bang-bang turn rates
        y = x.copy()
        sign = rng.choice([-1.0, 1.0], size=(x.shape[0], 3))
        for k in range(steps):
            u = sign * system.omega_max if trial % 2 else \
                rng.choice([-1.0, 1.0], size=(x.shape[0], 3)) * system.omega_max
            f = system.dynamics(tuple(y.T), tuple(u.T), (), np)
            y += dt * np.stack(np.broadcast_arrays(*f), axis=-1)
            lk = system.target(tuple(y.T), np)
            assert np.all(lk >= l0 - fall - 1e-12)
    head_on = np.zeros((1, 9))
    head_on[0, [0, 2, 4, 5]] = (-0.5, 0.5, 0.0, 0.9)  # cars 1, 2 on a line; car 3 far off
    head_on[0, 6:] = (0.0, np.pi, 0.0)
    t = 0.3
    np.testing.assert_allclose(system.target_fall_bound(tuple(head_on.T), t, np),
                               2 * system.velocity * t, rtol=1e-12)


def test_the_heading_bound_stops_three_car_rollouts_sooner_with_the_same_verdicts():
    from reachbench.core.systems.multivehicle9d import MultiVehicle9D

    class RateOnly(MultiVehicle9D):
        target_fall_bound = None  # the rule "l > 2 v t_left" alone

    system, plain = make_system("multivehicle9d"), RateOnly()
    x0 = sample_uniform(system, 600, np.random.default_rng(9))
    ctrl = Steer(9, seed=4)
    a = simulate(system, x0, ctrl, ctrl, horizon=1.0, dt=0.01, early_stop=True)
    b = simulate(plain, x0, ctrl, ctrl, horizon=1.0, dt=0.01, early_stop=True)
    _same(a, b, ("failed", "unverified", "target_time"))
    assert 0 < a.violations < a.n
    assert np.all(a.steps_simulated <= b.steps_simulated)
    assert a.steps_simulated.mean() < 0.95 * b.steps_simulated.mean()
