"""Rollouts ask a solver about the recentred state of a translation-invariant game."""

import numpy as np

from reachbench.core.systems import make_system
from reachbench.evaluation.rollouts.recentring import Recentred, recentred
from reachbench.evaluation.rollouts.simulation import outside_domain


class _Probe:
    """Records the states it is asked about."""

    def __init__(self):
        self.seen = []

    def value(self, x, tau, **kw):
        self.seen.append(np.array(x))
        return x[:, 0]

    def gradient(self, x, tau, **kw):
        self.seen.append(np.array(x))
        return np.zeros_like(x)


def test_vehicles_leaving_the_box_together_stay_in_the_field():
    system = make_system("collision9d")
    rng = np.random.default_rng(0)
    x = rng.uniform(system.domain.lo, system.domain.hi, (50, 9)) * 0.3
    far = x.copy()
    for base in (0, 3, 6):  # every vehicle moved by the same offset, far out of the box
        far[:, base] += 7.0
        far[:, base + 1] -= 5.0
    assert outside_domain(system, far).all()
    probe = _Probe()
    field = recentred(system, probe)
    assert isinstance(field, Recentred) and recentred(system, field) is field
    assert not field.extrapolated(far).any()
    field.gradient(far, 1.0)
    np.testing.assert_allclose(probe.seen[-1], system.recentre(x), atol=1e-12)
    # a pair that drifts apart beyond the box's reach is still extrapolated
    apart = x.copy()
    apart[:, 6] += 2.0 * (system.domain.hi[6] - system.domain.lo[6])
    assert field.extrapolated(apart).all()


def test_a_system_without_recentring_is_queried_as_it_is():
    probe = _Probe()
    assert recentred(make_system("air3d"), probe) is probe


def test_the_fast_gradient_field_of_a_bound_gives_the_same_numbers(game, bound_value):
    """gradient_field routes a bound's grid members through the fused kernel, unchanged."""
    from reachbench.evaluation.rollouts.fields import gradient_field

    rng = np.random.default_rng(3)
    lo, hi = np.asarray(game.domain.lo), np.asarray(game.domain.hi)
    x = rng.uniform(lo - 0.5, hi + 0.5, (400, 9))  # some images leave the pair boxes
    for field in (bound_value, recentred(game, bound_value)):
        fast = gradient_field(field)
        assert fast is not field
        for tau in (0.0, 0.37, 1.0):
            np.testing.assert_allclose(fast.gradient(x, tau), field.gradient(x, tau),
                                       rtol=1e-10, atol=1e-10)
            np.testing.assert_array_equal(fast.value(x, tau), field.value(x, tau))
        np.testing.assert_array_equal(fast.extrapolated(x), field.extrapolated(x))
    # the bound is translation-invariant already: recentring keeps its own test
    np.testing.assert_array_equal(recentred(game, bound_value).extrapolated(x),
                                  bound_value.extrapolated(x))
