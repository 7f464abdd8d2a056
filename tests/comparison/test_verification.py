"""Clopper-Pearson bounds, scenario sample sizes and the delta-level recovery loop."""

import numpy as np
import pytest

from reachbench.evaluation.certify.statistics import (clopper_pearson_lower, clopper_pearson_upper,
                                                      recover_delta, scenario_sample_size)


def test_clopper_pearson_zero_events_has_a_closed_form():
    for n in (10, 1000, 20000):
        assert clopper_pearson_upper(0, n) == pytest.approx(1 - 0.05 ** (1 / n), rel=1e-9)


def test_clopper_pearson_reference_numbers():
    # deepreach.md: 9 violations of 5,000 -> 0.18 %, one-sided 95 % bound 0.31 %
    assert clopper_pearson_upper(9, 5000) == pytest.approx(0.003139, abs=2e-6)
    assert clopper_pearson_lower(9, 5000) < 9 / 5000 < clopper_pearson_upper(9, 5000)


def test_clopper_pearson_edges():
    assert clopper_pearson_upper(5, 5) == 1.0
    assert np.isnan(clopper_pearson_upper(0, 0))
    assert clopper_pearson_lower(0, 7) == 0.0
    with pytest.raises(ValueError):
        clopper_pearson_upper(3, 2)
    with pytest.raises(ValueError):
        clopper_pearson_upper(1, 10, confidence=1.5)


def test_scenario_sample_size_matches_lin_and_bansal():
    assert scenario_sample_size(1e-3, 1e-16) == 75683
    assert scenario_sample_size(0.02, 1e-4) == 1022
    with pytest.raises(ValueError):
        scenario_sample_size(0.0, 0.1)


def _uniform_sampler(delta, n, rng):
    values = rng.uniform(delta, 1.0, size=n)
    return values[:, None], values


def test_recover_delta_finds_the_violating_level():
    # states with V below 0.3 violate: delta must end just below 0.3, and verified
    rec = recover_delta(_uniform_sampler, lambda x: x[:, 0] < 0.3, epsilon=0.01, beta=1e-3,
                        max_rounds=5, seed=1)
    assert rec.verified
    assert 0.29 < rec.delta < 0.3
    assert rec.rounds[0].delta == 0.0 and rec.rounds[0].violations > 0
    assert rec.rounds[-1].violations == 0
    assert rec.samples == scenario_sample_size(0.01, 1e-3)


def test_recover_delta_without_violations_keeps_zero():
    rec = recover_delta(_uniform_sampler, lambda x: np.zeros(len(x), bool), epsilon=0.05,
                        beta=0.01)
    assert rec.verified and rec.delta == 0.0 and len(rec.rounds) == 1


def test_recover_delta_gives_up_after_max_rounds():
    rec = recover_delta(_uniform_sampler, lambda x: np.ones(len(x), bool), epsilon=0.05,
                        beta=0.01, max_rounds=2)
    assert not rec.verified and len(rec.rounds) == 2


def test_recover_delta_reuses_a_first_round():
    x = np.array([[0.1], [0.5]])
    first = (x, x[:, 0], np.array([True, False]))
    rec = recover_delta(_uniform_sampler, lambda s: np.zeros(len(s), bool), epsilon=0.05,
                        beta=0.01, first=first)
    assert rec.rounds[0].samples == 2 and rec.delta == 0.1 and rec.verified
