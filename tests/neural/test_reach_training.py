"""The residual weight's sign convention per problem sense, held by a closed-form reach problem.

The quick profile weighs one sign of the HJI residual 4x (1.5x late), tuned on the
avoid problem Air3D. Issue 19 asked whether a reach problem needs the mirrored sign;
measured on the closed-form reach problems (reports/BENCHMARKS.md, "issue 19") it does
not: the mirrored weight leaves the reach set too large (false-reach) where the
configured one does not. The last test trains both and keeps it that way.
"""

import numpy as np
import pytest
import torch

import neural
from neural.losses import sense, sign_weights, training_loss
from reachbench.core.errors import UsageError
from reachbench.core.systems import make_system


def test_each_rule_weighs_its_sign():
    assert sign_weights("avoid", 4.0, "shrink") == (4.0, 1.0)
    assert sign_weights("reach", 4.0, "grow") == (1.0, 4.0)
    assert sign_weights("reach", 4.0, "neutral") == (1.0, 1.0)
    with pytest.raises(ValueError, match="mirrored"):
        sign_weights("reach", 4.0, "mirrored")


def test_the_sense_is_the_systems_mode():
    assert sense(make_system("air3d")) == "avoid"
    assert sense(make_system("integrator1d")) == "reach"
    assert sense(make_system("integrator1d", {"mode": "avoid"})) == "avoid"
    assert sense(make_system("narrowpassage10d")) == "reach"  # reach-avoid: the reach rule


def test_positive_residuals_weigh_positive_weight_times_more():
    system = make_system("integrator1d")
    x = torch.tensor([[5.0], [5.0], [5.0]])  # far outside the target: r = dV/dtau - H
    h = system.hamiltonian((x[:, 0],), (torch.zeros(3),), torch)
    dvdt = torch.tensor([0.3, -0.1, -0.2]) + h
    loss = training_loss(system, "brt", "exact", x, torch.ones(3), torch.zeros(3), dvdt,
                         torch.zeros(3, 1), None, pde_active=True, pde_weight=1.0, kind="l1",
                         negative_weight=2.0, positive_weight=4.0)
    assert float(loss.total) == pytest.approx((4 * 0.3 + 2 * 0.1 + 2 * 0.2) / 3)


def test_the_profiles_name_the_rule_of_each_sense():
    quick = neural.resolve_profile("quick")
    assert (quick.avoid_weighting, quick.reach_weighting) == ("shrink", "shrink")
    assert neural.resolve_profile("quick", {"reach_weighting": "grow"}).reach_weighting == "grow"
    with pytest.raises(UsageError, match="reach_weighting='mirrored'"):
        neural.resolve_profile("quick", {"reach_weighting": "mirrored"})


def _false_reach(tmp_path, rule: str) -> float:
    """% of the domain a tiny net marks able to reach that cannot, at tau = T."""
    # integrator2d, reach, no disturbance: the set grows from a disc of 0.25 to the
    # disc plus the square [-1, 1]^2 by T = 1 (closed form), in a [-2, 2]^2 box.
    system = make_system("integrator2d", {"d_max": 0.0, "radius": 0.25})
    config = neural.resolve_profile("ci", {
        "steps": 300, "negative_weight": 4.0, "negative_weight_until": 0.7,
        "negative_weight_final": 1.5, "reach_weighting": rule})  # quick's weights
    model = neural.train(system, config, tmp_path / rule, seed=0, threads=1).model
    g = np.linspace(-2.0, 2.0, 161)
    x = np.stack([a.ravel() for a in np.meshgrid(g, g, indexing="ij")], axis=1)
    exact = system.exact_value((x[:, 0], x[:, 1]), 1.0, "brt", np)
    with torch.no_grad():
        v = model(torch.tensor(x, dtype=torch.float32), torch.ones(len(x))).numpy()
    return 100.0 * float(np.mean((v <= 0) & (exact > 0)))


def test_the_reach_rule_keeps_false_reach_below_the_mirrored_ones(tmp_path):
    """Measured on four seeds: shrink 3.1-6.6 %, grow 7.4-11.3 % false-reach."""
    configured = _false_reach(tmp_path, neural.resolve_profile("quick").reach_weighting)
    mirrored = _false_reach(tmp_path, "grow")
    assert configured < 0.75 * mirrored, (configured, mirrored)
    assert configured < 9.0 < mirrored, (configured, mirrored)
