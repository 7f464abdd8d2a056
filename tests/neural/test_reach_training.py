"""The residual weight's sign convention and schedule per problem sense, held by a closed form.

The quick profile weighs negative HJI residuals 4x, tuned on the avoid problem Air3D,
and lowers the weight to 1.5x once the curriculum is done. Issue 19 asked whether a
reach problem needs other settings. Measured against the grid (dubins3d reach) and
the closed form (integrator2d reach), the sign is right for both senses: the mirrored
``grow`` leaves more false-reach. The late *drop* is not: a lower weight lowers V,
which for avoid grows the BRT (the safe side) but for reach grows the reach set (the
dangerous side, false-reach). So a reach problem keeps its weight
(``reach_weight_final``). The two training tests hold both: the first fails with the
settings before issue 19 (reach's final weight 1.5) and passes with the fixed ones,
the second fails with the sign mirrored.
"""

import numpy as np
import pytest
import torch

import neural
from neural.training.losses import sense, sign_weights, step_weights, training_loss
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
    with pytest.raises(UsageError, match="reach_weight_final"):
        neural.resolve_profile("quick", {"reach_weight_final": "-1"})


def test_the_late_weight_drops_for_avoid_only():
    quick = neural.resolve_profile("quick")
    late = round(0.9 * quick.total_steps)  # after negative_weight_until (0.7)
    assert step_weights(quick, "avoid", 0) == step_weights(quick, "reach", 0) == (4.0, 1.0)
    assert step_weights(quick, "avoid", late) == (quick.negative_weight_final, 1.0) == (1.5, 1.0)
    assert step_weights(quick, "reach", late) == (quick.reach_weight_final, 1.0)
    assert quick.reach_weight_final > quick.negative_weight_final
    grow = quick.replace({"reach_weighting": "grow"})
    assert step_weights(grow, "reach", late) == (1.0, quick.reach_weight_final)


def test_a_stored_configuration_keeps_the_reach_weight_it_trained_with():
    """Before reach_weight_final, reach problems used negative_weight_final."""
    old = neural.resolve_profile("quick").to_dict()
    del old["reach_weight_final"]
    assert neural.TrainingConfig.from_dict(old).reach_weight_final == old["negative_weight_final"]


# integrator2d, reach, no disturbance: the set grows from a disc of radius 0.25 to the
# disc plus the square [-1, 1]^2 by T = 1 (closed form), in a [-2, 2]^2 box.
def _closed_form_scores(tmp_path, steps: int, **settings) -> tuple[float, float]:
    """(false-reach in % of the domain, MSE) of a small net at tau = T, V clamped to l."""
    system = make_system("integrator2d", {"d_max": 0.0, "radius": 0.25})
    config = neural.resolve_profile("ci", {
        "steps": steps, "negative_weight": 4.0, "negative_weight_until": 0.7,
        "negative_weight_final": 1.5, **settings})  # quick's weights on ci's net
    name = "-".join(f"{k}={v}" for k, v in settings.items())
    model = neural.train(system, config, tmp_path / name, seed=0, threads=1).model
    g = np.linspace(-2.0, 2.0, 161)
    x = np.stack([a.ravel() for a in np.meshgrid(g, g, indexing="ij")], axis=1)
    exact = system.exact_value((x[:, 0], x[:, 1]), 1.0, "brt", np)
    with torch.no_grad():
        v = model(torch.tensor(x, dtype=torch.float32), torch.ones(len(x))).numpy()
    v = np.minimum(v, system.target((x[:, 0], x[:, 1]), np))
    return 100.0 * float(np.mean((v <= 0) & (exact > 0))), float(np.mean((v - exact) ** 2))


def test_a_reach_problem_keeps_its_late_weight(tmp_path):
    """Measured on seeds 0-3 (1,000 steps): reach_weight_final 1.5 (before issue 19)
    2.67 / 3.01 / 2.74 / 0.93 % false-reach, MSE 0.071 / 0.078 / 0.085 / 0.059;
    4.0 (quick now) 0.78 / 1.12 / 0.17 / 0.33 %, MSE 0.055 / 0.060 / 0.065 / 0.051."""
    before, before_mse = _closed_form_scores(tmp_path, 1000, reach_weight_final=1.5)
    now, now_mse = _closed_form_scores(
        tmp_path, 1000, reach_weight_final=neural.resolve_profile("quick").reach_weight_final)
    assert now < 0.5 * before, (now, before)
    assert now_mse < before_mse, (now_mse, before_mse)


def test_the_reach_rule_keeps_false_reach_below_the_mirrored_ones(tmp_path):
    """Measured (300 steps, seeds 0 / 1; the test runs seed 0): shrink 5.9 / 2.6 %, grow
    10.7 / 7.0 % false-reach; at 1,000 steps (seeds 0-2) shrink 2.7-3.0 %, grow 4.0-5.6 %."""
    configured, _ = _closed_form_scores(
        tmp_path, 300, reach_weight_final=1.5,
        reach_weighting=neural.resolve_profile("quick").reach_weighting)
    mirrored, _ = _closed_form_scores(tmp_path, 300, reach_weight_final=1.5,
                                      reach_weighting="grow")
    assert configured < 0.75 * mirrored, (configured, mirrored)
    assert configured < 9.0 < mirrored, (configured, mirrored)
