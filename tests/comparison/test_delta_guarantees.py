"""Both delta-level guarantees, checked by simulation on a problem whose truth is exact.

States are uniform on the unit square and the true unsafe set is ``{x1 < A}``: a state
violates exactly when it lies there (no dynamics needed). The "solver" is deliberately
wrong, ``V = x1 - A + C x2``, so it marks the sliver ``A - C x2 < x1 < A`` safe. For a
level ``0 <= d <= C`` the closed forms are

* domain share marked safe yet unsafe: ``R(d) = P(V > d, x1 < A) = (C - d)^2 / (2 C)``;
* share marked safe: ``S(d) = P(V > d) = 1 - A + C / 2 - d``;
* rate within the marked-safe set: ``rho(d) = R(d) / S(d)``.

The one pass bounds ``R`` and the rounds bound ``rho``. Each guarantee is "wrong with
probability at most beta", so each is repeated over many seeded trials with a beta that
makes failures observable, and the failure count is compared with its binomial law at
a tolerance of 1e-4 (the seeds fix the outcome; the tolerance keeps a change of seed
from flaking).
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.stats import binom

from reachbench.evaluation.certify.one_pass import (OnePassDelta, one_pass_delta, one_pass_epsilon,
                                                    one_pass_failure_bound, one_pass_outliers,
                                                    one_pass_sample_size)
from reachbench.evaluation.certify.statistics import (DEFAULT_DELTA_METHOD, DELTA_METHODS,
                                                      describe_delta, recover_delta,
                                                      rounds_failure_bound, scenario_sample_size)

A, C = 0.3, 0.2
TRIALS = 2000
TOL = 1e-4  # two-sided tail mass allowed to the binomial failure counts


def joint_risk(d):
    """``R(d)``: the share of the square marked safe at level ``d >= 0`` yet unsafe."""
    d = np.clip(d, 0.0, C)
    return (C - d) ** 2 / (2 * C)


def safe_share(d):
    """``S(d)``: the share of the square marked safe at level ``0 <= d <= C``."""
    return 1 - A + C / 2 - d


def within_rate(d):
    return joint_risk(d) / safe_share(d)


def level_for_risk(epsilon):
    """The lowest level with ``R(d) <= epsilon``: the one pass aims just above it."""
    return C - math.sqrt(2 * C * epsilon)


def draw(n, rng):
    """``n`` uniform states: their values under the wrong solver and their violation."""
    x = rng.random((n, 2))
    return x[:, 0] - A + C * x[:, 1], x[:, 0] < A


def sample_marked_safe(delta, n, rng):
    """``n`` states uniform on ``{V > delta}`` by rejection (acceptance is above one half)."""
    states = np.empty((0, 2))
    while len(states) < n:
        x = rng.random((2 * n, 2))
        states = np.concatenate([states, x[x[:, 0] - A + C * x[:, 1] > delta]])
    states = states[:n]
    return states, states[:, 0] - A + C * states[:, 1]


def violates(states):
    return states[:, 0] < A


def assert_at_most(failures, rate):
    """``failures`` of ``TRIALS`` is no more than a rate of ``rate`` allows."""
    assert failures <= binom.ppf(1 - TOL, TRIALS, rate), (failures, rate * TRIALS)


def assert_about(failures, rate):
    """``failures`` of ``TRIALS`` matches a rate of exactly ``rate`` (the bound is tight)."""
    lo, hi = binom.ppf(TOL / 2, TRIALS, rate), binom.ppf(1 - TOL / 2, TRIALS, rate)
    assert lo <= failures <= hi, (failures, rate * TRIALS)


# --- the one pass ----------------------------------------------------------------------

@pytest.mark.parametrize("n, epsilon, beta", [(1000, 0.02, 0.1),  # k = 13 outliers allowed
                                              (45, 0.05, 0.1)])   # the fewest samples, k = 0
def test_one_pass_guarantee_holds_and_is_tight(n, epsilon, beta):
    rng = np.random.default_rng(20240)
    k = one_pass_outliers(n, epsilon, beta)
    bound = one_pass_failure_bound(k, n, epsilon)
    failures = 0
    for _ in range(TRIALS):
        result = one_pass_delta(*draw(n, rng), epsilon=epsilon, beta=beta)
        assert result.k == k and result.kept_violators <= k
        failures += joint_risk(result.delta) > epsilon
    assert bound <= beta
    assert_at_most(failures, beta)
    # V is continuous and the level aimed at lies above the floor 0, so the failure
    # probability is exactly F(k; n, eps): the bound is not loose
    assert_about(failures, bound)


def test_one_pass_is_not_vacuous_with_many_samples():
    rng = np.random.default_rng(7)
    values, bad = draw(200_000, rng)
    target = level_for_risk(0.02)  # 0.1106
    result = one_pass_delta(values, bad, epsilon=0.02, beta=0.1)
    assert target <= result.delta <= target + 0.005
    assert result.safe_fraction == pytest.approx(safe_share(target), abs=0.01)
    # its guarantee is a share of the domain; the rate within the set is larger
    assert within_rate(result.delta) > 0.02
    # with no outlier allowed the level tends to the exact one, C: nothing unsafe kept
    strict = one_pass_delta(values, bad, epsilon=1e-4, beta=0.1, outliers=0)
    assert C - 0.005 <= strict.delta < C
    assert strict.kept_violators == 0


# --- the rounds ------------------------------------------------------------------------

def run_rounds(epsilon, beta, max_rounds, n_samples=None):
    return [recover_delta(sample_marked_safe, violates, epsilon=epsilon, beta=beta,
                          max_rounds=max_rounds, n_samples=n_samples, seed=seed)
            for seed in range(TRIALS)]


def test_rounds_guarantee_holds_at_the_scenario_sample_size():
    epsilon, beta, rounds = 0.05, 0.1, 5
    results = run_rounds(epsilon, beta, rounds)
    assert results[0].samples == scenario_sample_size(epsilon, beta) == 133
    failures = sum(r.verified and within_rate(r.delta) > epsilon for r in results)
    # a batch beyond the raised level can still hold a violator: a few trials use all rounds
    assert sum(r.verified for r in results) >= 0.95 * TRIALS
    assert_at_most(failures, beta)
    # the scenario N is conservative: the union bound over rounds is far below beta
    bound = rounds_failure_bound(epsilon, 133, rounds)
    assert bound < beta**2
    assert_at_most(failures, bound)


def test_rounds_guarantee_holds_where_failures_are_frequent():
    # 20 samples a round: a first batch at delta = 0 (rate 0.125) is clean 7 % of the time
    results = run_rounds(0.05, 0.1, 3, n_samples=20)
    reported = results[0].epsilon  # the eps that 20 samples support at beta by the formula
    assert reported == pytest.approx(2 * (math.log(10) + 1) / 20)
    assert_at_most(sum(r.verified and within_rate(r.delta) > reported for r in results), 0.1)
    # the sharp bound, for a fixed eps below the first rate, against observed failures
    failures = sum(r.verified and within_rate(r.delta) > 0.1 for r in results)
    assert failures >= 0.5 * TRIALS * (1 - within_rate(0.0)) ** 20  # observable
    assert_at_most(failures, rounds_failure_bound(0.1, 20, 3))


def test_rounds_are_not_vacuous_with_many_samples():
    rec = recover_delta(sample_marked_safe, violates, epsilon=1e-3, beta=1e-3, seed=3)
    assert rec.verified and rec.rounds[0].violations > 1000
    assert C - 0.005 <= rec.delta < C
    assert within_rate(rec.delta) <= 1e-3


# --- edge cases and helpers ------------------------------------------------------------

def test_one_pass_without_violators_keeps_the_solver_level():
    values = np.linspace(-1.0, 1.0, 101)
    result = one_pass_delta(values, np.zeros(101, bool), epsilon=0.05, beta=0.1)
    assert result.delta == 0.0 and result.violators == 0 and result.kept_violators == 0
    assert result.safe_fraction == pytest.approx(50 / 101)
    bare = one_pass_delta(values, np.zeros(101, bool), epsilon=0.05, beta=0.1,
                          floor=-math.inf)
    assert bare.delta == -math.inf and bare.safe_fraction == 1.0


def test_one_pass_ignores_violators_the_solver_already_marks_unsafe():
    values = np.linspace(-1.0, 1.0, 101)
    bad = values < 0  # every violator has V <= 0: the solver is right
    result = one_pass_delta(values, bad, epsilon=0.05, beta=0.1)
    assert result.delta == 0.0 and result.violators == 0


def test_one_pass_takes_the_k_plus_first_largest_violator():
    values = np.linspace(0.001, 1.0, 1000)
    bad = np.zeros(1000, bool)
    bad[[100, 400, 700, 900]] = True
    result = one_pass_delta(values, bad, epsilon=0.05, beta=0.1, outliers=2)
    assert result.delta == values[400] and result.kept_violators == 2
    assert result.violators == 4
    # at most k violators above the floor: the floor stands
    assert one_pass_delta(values, bad, epsilon=0.05, beta=0.1, outliers=4).delta == 0.0
    # the default k is the largest that n allows
    assert one_pass_delta(values, bad, epsilon=0.05, beta=0.1).k == one_pass_outliers(
        1000, 0.05, 0.1)


def test_one_pass_ties_leave_no_violator_at_the_level():
    values = np.array([0.5, 0.5, 0.5, 0.2, 0.1] + [0.05] * 95)
    bad = np.array([True, True, True, False, True] + [False] * 95)
    result = one_pass_delta(values, bad, epsilon=0.1, beta=0.1, outliers=1)
    assert result.delta == 0.5 and result.kept_violators == 0  # V > delta is strict


def test_one_pass_treats_nan_as_never_safe():
    values = np.array([np.nan, 0.3, 0.2] + [0.1] * 97)
    bad = np.array([True, True, False] + [False] * 97)
    result = one_pass_delta(values, bad, epsilon=0.1, beta=0.1, outliers=0)
    assert result.delta == 0.3 and result.violators == 1
    assert result.safe_fraction == 0.0


def test_one_pass_refuses_what_it_cannot_certify():
    values, bad = np.ones(10), np.zeros(10, bool)
    with pytest.raises(ValueError, match="need n >= 45"):
        one_pass_delta(values, bad, epsilon=0.05, beta=0.1)
    with pytest.raises(ValueError, match="outliers certify"):
        one_pass_delta(np.ones(45), np.zeros(45, bool), epsilon=0.05, beta=0.1, outliers=1)
    with pytest.raises(ValueError, match="as many"):
        one_pass_delta(values, bad[:5], epsilon=0.05, beta=0.1)
    with pytest.raises(ValueError, match="as many"):
        one_pass_delta(np.array([]), np.array([], bool))
    with pytest.raises(ValueError, match="zero or positive"):
        one_pass_delta(np.ones(100), np.zeros(100, bool), epsilon=0.05, beta=0.1,
                       outliers=-1)
    with pytest.raises(ValueError, match="epsilon"):
        one_pass_delta(values, bad, epsilon=0.0)


def test_one_pass_result_is_frozen_and_names_its_method():
    result = one_pass_delta(np.linspace(-1, 1, 100), np.zeros(100, bool), epsilon=0.05,
                            beta=0.1)
    assert isinstance(result, OnePassDelta) and result.method == "one-pass"
    with pytest.raises(dataclasses.FrozenInstanceError):
        result.delta = 1.0  # type: ignore[misc]
    line = describe_delta(result)
    assert DELTA_METHODS["one-pass"] in line and "domain" in line and "delta = 0" in line


def test_describe_delta_names_the_rounds():
    rec = recover_delta(sample_marked_safe, violates, epsilon=0.05, beta=0.1, seed=0)
    assert DEFAULT_DELTA_METHOD == "rounds"
    line = describe_delta(rec)
    assert DELTA_METHODS["rounds"] in line and f"delta = {rec.delta:.4g}" in line
    assert "drawn uniformly from {V >" in line
    assert "drawn uniformly from {V <=" in describe_delta(rec, sense="reach")
    stuck = recover_delta(sample_marked_safe, lambda s: np.ones(len(s), bool), epsilon=0.05,
                          beta=0.1, max_rounds=2, seed=0)
    assert "no guarantee" in describe_delta(stuck)


@pytest.mark.parametrize("epsilon, beta", [(0.01, 1e-3), (0.05, 0.1), (1e-3, 1e-16)])
@pytest.mark.parametrize("k", [0, 1, 5])
def test_one_pass_sample_size_is_the_fewest(epsilon, beta, k):
    n = one_pass_sample_size(epsilon, beta, k)
    assert one_pass_failure_bound(k, n, epsilon) <= beta < one_pass_failure_bound(k, n - 1,
                                                                                   epsilon)
    assert one_pass_outliers(n, epsilon, beta) == k
    if k == 0:
        assert n == math.ceil(math.log(beta) / math.log1p(-epsilon))


def test_one_pass_sample_sizes_beside_the_rounds():
    assert one_pass_sample_size(1e-3, 1e-16) == 36823  # one round: 75,683
    assert one_pass_sample_size(0.01, 1e-3) == 688     # one round: 1,582
    with pytest.raises(ValueError, match="zero or positive"):
        one_pass_sample_size(0.01, 1e-3, -1)
    with pytest.raises(ValueError, match="need n >="):
        one_pass_outliers(44, 0.05, 0.1)


@pytest.mark.parametrize("n, k, beta", [(688, 0, 1e-3), (1000, 13, 0.1), (75683, 20, 1e-16)])
def test_one_pass_epsilon_inverts_the_bound(n, k, beta):
    eps = one_pass_epsilon(n, beta, k)
    assert one_pass_failure_bound(k, n, eps) == pytest.approx(beta, rel=1e-6)
    with pytest.raises(ValueError, match="outliers < n"):
        one_pass_epsilon(n, beta, n)


def test_rounds_failure_bound_is_below_beta_at_the_scenario_size():
    for epsilon, beta in [(1e-3, 1e-16), (0.01, 1e-3), (0.05, 0.1), (0.2, 0.5)]:
        n = scenario_sample_size(epsilon, beta)
        assert rounds_failure_bound(epsilon, n, 7) <= beta
    assert rounds_failure_bound(0.5, 1, 5) == 1.0
