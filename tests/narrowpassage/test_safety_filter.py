"""The least-restrictive filter: nominal away from the boundary, optimal near it."""

import numpy as np
import pytest

from reachbench.core.systems import make_system
from reachbench.evaluation.studies.safety_filter import filter_active, scenario_study, simulate_filtered


@pytest.fixture(scope="module")
def joint():
    return make_system("narrowpassage10d")


def _starts():
    return np.array([[-6, -1.4, 0, 4, 0, 6, 1.4, -np.pi, 4, 0],
                     [-5, -1.2, 0.1, 3, 0.1, 5, 1.2, 3.0, 5, -0.1]], float)


def test_far_from_the_boundary_the_filter_never_changes_the_input(joint, linear_field):
    x0 = _starts()
    plain = simulate_filtered(joint, x0, None, duration=1.0, record=[0, 1], stop_when_decided=False)
    deep = linear_field(np.zeros(10), -10.0)  # V = -10 everywhere: deep inside the feasible set
    kept = simulate_filtered(joint, x0, deep, duration=1.0, margin=0.5, record=[0, 1],
                             stop_when_decided=False)
    np.testing.assert_array_equal(kept.trajectories, plain.trajectories)
    np.testing.assert_array_equal(kept.inputs, plain.inputs)
    assert kept.interventions.sum() == 0 and not kept.overridden.any()


def test_near_the_boundary_it_plays_the_optimal_input(joint, linear_field):
    x0 = _starts()
    rng = np.random.default_rng(0)
    field = linear_field(rng.normal(size=10), 0.0)
    res = simulate_filtered(joint, x0, field, duration=0.5, margin=0.1, record=[0, 1],
                            stop_when_decided=False)
    steps = res.inputs.shape[1]
    for r in range(2):
        for k in range(steps):
            x = res.trajectories[r, k]
            active = filter_active(field.value(x[None], 4.0), 0.1)[0]
            assert res.overridden[r, k] == active
            if active:
                want = joint.optimal_control(tuple(x[:, None]), tuple(field.a[:, None]), np)
            else:
                want = joint.nominal_control(tuple(x[:, None]), np)
            np.testing.assert_allclose(res.inputs[r, k], np.ravel(want))
    assert res.overridden.any() and not res.overridden.all()  # both branches exercised


def test_only_the_filtered_inputs_are_overridden(joint, linear_field):
    x0 = _starts()
    always = linear_field(np.ones(10), 100.0)  # V > 0 everywhere: the filter always acts
    res = simulate_filtered(joint, x0, always, duration=0.25, filtered=[False, False, True, True],
                            record=[0, 1], stop_when_decided=False)
    for r in range(2):
        for k in range(res.inputs.shape[1]):
            x = res.trajectories[r, k]
            nominal = np.ravel(joint.nominal_control(tuple(x[:, None]), np))
            optimal = np.ravel(joint.optimal_control(tuple(x[:, None]), tuple(always.a[:, None]), np))
            np.testing.assert_allclose(res.inputs[r, k, :2], nominal[:2])
            np.testing.assert_allclose(res.inputs[r, k, 2:], optimal[2:])


def test_nominal_cars_collide_head_on_and_each_alone_passes(joint):
    """The nominal controllers are the collision course of paper Fig. 4: together they
    collide; car 1 alone nudges round the stranded car and reaches its goal."""
    res = simulate_filtered(joint, _starts()[:1], None, duration=4.0)
    assert res.collided[0]
    car1 = make_system("car5d")
    alone = simulate_filtered(car1, _starts()[:1, :5], None, duration=4.0)
    assert alone.reached[0] and not alone.collided[0]


def test_scenario_study_counts(joint, linear_field):
    rng = np.random.default_rng(1)
    # "feasible" = car 1 left of x = -3: a synthetic set, the counts must add up
    field = linear_field(np.eye(10)[0], 3.0)
    out = scenario_study(joint, field, samples=400, rng=rng, duration=0.5, margin=0.2,
                         min_feasible=0)
    assert out["feasible"] == out["nominal"]["scenarios"] == out["filtered_all"]["scenarios"]
    assert out["filtered"]["scenarios"] == out["nominal"]["collisions"]
    assert 0 < out["feasible"] < 400 and out["sampled"] == 400


def test_a_small_feasible_set_is_drawn_again_until_it_gives_enough_scenarios(joint,
                                                                            linear_field):
    field = linear_field(np.eye(10)[0], 3.0)  # about 5/16 of the draws are feasible
    out = scenario_study(joint, field, samples=200, rng=np.random.default_rng(2),
                         duration=0.05, margin=0.2, min_feasible=150)
    assert out["feasible"] >= 150 and out["sampled"] % 200 == 0 and out["sampled"] > 200
    capped = scenario_study(joint, field, samples=200, rng=np.random.default_rng(2),
                            duration=0.05, margin=0.2, min_feasible=10_000, max_rounds=3)
    assert capped["sampled"] == 600 and capped["feasible"] < 10_000


def test_bad_options_are_refused(joint):
    with pytest.raises(ValueError, match="margin"):
        simulate_filtered(joint, _starts(), None, duration=0.1, margin=-1.0)
    with pytest.raises(ValueError, match="tau"):
        simulate_filtered(joint, _starts(), None, duration=0.1, tau="later")
