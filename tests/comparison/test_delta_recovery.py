"""Delta-level recovery on a 1-D game whose answer is known in closed form.

The disturbance wins by c = 0.5 per second, so the true BRT at T = 1 is
|x| <= r + c T. An optimistic "solver" believes the speed is only c' = 0.2:
V = |x| - r - c' T marks |x| in (r + c' T, r + c T] safe, where V ranges up to
(c - c') T = 0.3. Its controller is still optimal (it steers away from the
target), so exactly those states violate and the recovered level is 0.3.
"""

import numpy as np
import pytest

from conftest import exact_vf
from reachbench import ValueFunction
from reachbench.evaluation.rollouts.sampling import sample_marked_safe
from reachbench.evaluation.rollouts.simulation import simulate
from reachbench.evaluation.certify.statistics import recover_delta


def test_delta_recovery_finds_the_optimism_of_a_too_small_brt(losing_integrator):
    system = losing_integrator
    ref = exact_vf(system)
    grid = ref.grid
    x = grid.axes[0]
    optimistic = np.stack([np.abs(x) - system.radius - 0.2 * t for t in ref.times])
    approx = ValueFunction(optimistic, ref.times, grid)

    def sample(delta, n, rng):
        return sample_marked_safe(system, approx, n, 1.0, rng, level=delta)[:2]

    def verify(states):
        return simulate(system, states, approx, ref, horizon=1.0, dt=0.01).violated

    rec = recover_delta(sample, verify, epsilon=0.01, beta=1e-3, max_rounds=6, seed=0)
    assert rec.verified
    assert rec.rounds[0].violations > 100
    assert 0.3 - 0.02 < rec.delta <= 0.3 + 1e-6
    # the recovered set {V > delta} is (almost exactly) the true safe set |x| > 1
    recovered = float(np.mean(approx.at(1.0) > rec.delta))
    truth = float(np.mean(ref.at(1.0) > 0))
    assert recovered == pytest.approx(truth, abs=0.01)
    assert not np.any((approx.at(1.0) > rec.delta) & (ref.at(1.0) < -1e-9))  # off the boundary node
