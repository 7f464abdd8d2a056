"""Statistics of rollout verification: binomial bounds and scenario delta-level recovery.

The delta-level recovery follows Lin & Bansal (ICRA 2023, "Generating formal safety
assurances for high-dimensional reachability"): draw ``N(eps, beta)`` states the
solver marks safe beyond the current level ``delta``, roll them out with the
solver's controller against the worst-case disturbance, and while any of them
violates, raise ``delta`` to the largest value among the violators and draw a
fresh batch. Once a batch of ``N`` has no violation, ``{V > delta}`` has a
violation rate of at most ``eps`` with confidence at least ``1 - beta``
(scenario optimisation with one decision variable, delta).

Two delta-level methods are offered (:data:`DELTA_METHODS`); name the method with
every delta reported (:func:`describe_delta`):

``"rounds"`` (:func:`recover_delta`, the default)
    If it ends verified, with confidence ``1 - beta`` a state drawn uniformly from
    the recovered set ``{V > delta}`` violates with probability at most ``eps``: a
    rate *within* the set. The chance of a wrong "verified" is at most
    ``max_rounds * (1 - eps)^N`` (:func:`rounds_failure_bound`), far below ``beta``
    at ``N = scenario_sample_size(eps, beta)``. Costs up to ``max_rounds * N``
    rollouts of states drawn from ``{V > delta}``, and may end unverified (no
    guarantee).
``"one-pass"`` (:func:`one_pass_delta`; Lin & Bansal, L4DC 2024)
    One uniform sample of ``N`` states over the domain (rollouts needed only where
    ``V > 0``); ``delta`` is the ``(k + 1)``-th largest value among its violators.
    With confidence ``1 - beta``, the share of the domain that is marked safe yet
    violates is at most ``eps``. Always returns a level, and ``k`` outliers do not
    move it.

The rounds stay the default because, at the same ``(eps, beta)``, theirs is the
stronger statement, and the one this package reports elsewhere (violation rates
among the states marked safe): a rate of at most ``eps`` within ``{V > delta}`` means a
domain share of at most ``eps * P(V > delta)``, while a domain share of ``eps`` allows a
rate of ``eps / P(V > delta)`` within the set (10 % in a set covering 1 % of the
domain at ``eps = 1e-3``). Stored results keep their meaning, too. The one pass is the
better tool when the safe set covers much of the domain, when single outliers would
collapse the set (take ``k > 0``), or when rounds cost too much or end unverified. Its
domain share ``eps = eps_c * s`` roughly matches a within-set rate ``eps_c`` for a safe
share ``s``. That takes about ``ln(1 / beta) / (eps_c * s)`` uniform samples, of which
about ``ln(1 / beta) / eps_c`` fall in the set and need a rollout: fewer than one round.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

log = logging.getLogger(__name__)


def clopper_pearson_upper(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper confidence bound of a binomial rate.

    Parameters
    ----------
    k : int
        Observed events (violations), ``0 <= k <= n``.
    n : int
        Trials (rolled-out states marked safe).
    confidence : float
        Probability that the true rate lies below the bound (default 0.95).

    Returns
    -------
    float
        The bound in ``[0, 1]``: ``Beta(confidence; k + 1, n - k)``, and 1 when
        ``k == n``; ``nan`` when ``n == 0`` (no information).
    """
    from scipy.stats import beta

    if not 0 < confidence < 1:
        raise ValueError(f"confidence={confidence!r} must lie in (0, 1)")
    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return float("nan")
    if k == n:
        return 1.0
    return float(beta.ppf(confidence, k + 1, n - k))


def clopper_pearson_lower(k: int, n: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson lower confidence bound (0 when ``k == 0``)."""
    from scipy.stats import beta

    if n < 0 or not 0 <= k <= max(n, 0):
        raise ValueError(f"need 0 <= k <= n, got k={k}, n={n}")
    if n == 0:
        return float("nan")
    if k == 0:
        return 0.0
    return float(beta.ppf(1.0 - confidence, k, n - k + 1))


def scenario_sample_size(epsilon: float, beta: float, n_params: int = 1) -> int:
    """Samples a scenario program with ``n_params`` decision variables needs.

    ``N = ceil((2 / epsilon) * (ln(1 / beta) + n_params))``: with ``N`` i.i.d.
    samples and no violation left, the violation probability of the solution is
    at most ``epsilon`` with confidence ``1 - beta`` (Lin & Bansal use
    ``epsilon = 1e-3``, ``beta = 1e-16``: ``N = 75,683``).
    """
    if not 0 < epsilon < 1:
        raise ValueError(f"epsilon={epsilon!r} must lie in (0, 1)")
    if not 0 < beta < 1:
        raise ValueError(f"beta={beta!r} must lie in (0, 1)")
    n = (2.0 / epsilon) * (-math.log(beta) + n_params)  # -log(beta): no overflow at tiny beta
    if not math.isfinite(n):
        raise ValueError(f"epsilon={epsilon!r} is too small for a finite sample size")
    return int(math.ceil(n))


@dataclass(frozen=True)
class RecoveryRound:
    """One scenario round: the level it sampled beyond, its size and violations."""

    delta: float
    samples: int
    violations: int
    max_violating_value: float  # nan when there was no violation


@dataclass(frozen=True)
class DeltaRecovery:
    """The outcome of :func:`recover_delta`.

    ``verified`` is True when the last round had no violation: then ``{V > delta}``
    violates with probability at most ``epsilon`` at confidence ``1 - beta``.
    """

    delta: float
    verified: bool
    epsilon: float
    beta: float
    samples: int
    rounds: tuple[RecoveryRound, ...] = field(default_factory=tuple)


#: ``sample(delta, n, rng) -> (states (n, dim), values (n,))`` with every value > delta.
Sampler = Callable[[float, int, np.random.Generator], tuple[np.ndarray, np.ndarray]]
#: ``rollout(states) -> bool array``: True where the closed loop violated.
Verifier = Callable[[np.ndarray], np.ndarray]


def recover_delta(sample: Sampler, verify: Verifier, *, epsilon: float = 1e-3,
                  beta: float = 1e-16, max_rounds: int = 5, n_samples: int | None = None,
                  seed: int = 0, first: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
                  sense: str = "avoid") -> DeltaRecovery:
    """Raise ``delta`` until a fresh batch marked safe beyond it has no violation.

    For ``sense="reach"`` the claimed set is ``{V <= delta}`` (the solver claims the
    target can be reached) and ``delta <= 0`` is *lowered* instead, each time to the
    float just below the smallest value among the states that failed, so that
    those states leave the claimed set; ``verified`` then bounds the failure rate
    in ``{V <= delta}``, and ``max_violating_value`` holds that smallest value.

    Parameters
    ----------
    sample : callable
        ``sample(delta, n, rng) -> (states, values)``: ``n`` states with ``V > delta``
        (``V <= delta`` for ``sense="reach"``).
    verify : callable
        ``verify(states) -> violated`` (bool array).
    epsilon, beta : float
        The guarantee sought; they set ``N`` by :func:`scenario_sample_size`.
    max_rounds : int
        Rounds before giving up (``verified`` is then False).
    n_samples : int, optional
        Override ``N`` (the guarantee is then reported for the ``epsilon`` that
        this ``N`` supports at ``beta``).
    seed : int
        Seed of the sampling generator.
    first : (states, values, violated), optional
        An already rolled-out first round at ``delta = 0`` (reused, not redrawn).
    sense : {"avoid", "reach"}
        Which side of ``delta`` the solver claims its good outcome on (see above).

    Returns
    -------
    DeltaRecovery
    """
    if max_rounds < 1:
        raise ValueError(f"max_rounds={max_rounds!r} must be at least 1")
    if sense not in ("avoid", "reach"):
        raise ValueError(f"sense={sense!r} is not 'avoid' or 'reach'")
    n = scenario_sample_size(epsilon, beta) if n_samples is None else int(n_samples)
    if n_samples is not None:
        # the epsilon that N samples certify at this beta: invert the sample-size formula
        epsilon = min(1.0 - 1e-12, 2.0 * (math.log(1.0 / beta) + 1.0) / n)
    rng = np.random.default_rng(seed)
    delta, rounds = 0.0, []
    for r in range(max_rounds):
        if r == 0 and first is not None:
            states, values, violated = first
        else:
            states, values = sample(delta, n, rng)
            violated = np.asarray(verify(states), dtype=bool)
        k = int(violated.sum())
        pick = np.max if sense == "avoid" else np.min
        worst = float(pick(values[violated])) if k else float("nan")
        rounds.append(RecoveryRound(delta, int(len(values)), k, worst))
        log.info("delta round %d: delta=%.4g, %d samples, %d violations", r + 1, delta, len(values), k)
        if k == 0:
            return DeltaRecovery(delta, True, epsilon, beta, n, tuple(rounds))
        if sense == "avoid":
            delta = max(delta, worst)
        else:  # {V <= delta} is closed: step just below the worst failing value
            delta = min(delta, float(np.nextafter(worst, -np.inf)))
    return DeltaRecovery(delta, False, epsilon, beta, n, tuple(rounds))


# ---------------------------------------------------------------------------------------
# One-pass delta level: robust scenario optimisation = split conformal prediction
# (Lin & Bansal, L4DC 2024, arXiv 2312.08604). Offered beside the rounds above; the
# rounds stay the default (module docstring says why).
# ---------------------------------------------------------------------------------------

#: Identifiers of the delta-level methods; reported with every delta (:func:`describe_delta`).
DELTA_METHODS = {
    "rounds": "scenario rounds, Lin & Bansal ICRA 2023",
    "one-pass": "one-pass robust scenario / split conformal, Lin & Bansal L4DC 2024",
}
DEFAULT_DELTA_METHOD = "rounds"


def _check_rate(name: str, value: float) -> None:
    if not 0 < value < 1:
        raise ValueError(f"{name}={value!r} must lie in (0, 1)")


def _first_true(pred: Callable[[int], bool], lo: int, hi: int) -> int:
    """The least integer in ``(lo, hi]`` where a monotone ``pred`` holds, given
    ``pred(lo)`` false and ``pred(hi)`` true (bisection)."""
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if pred(mid) else (mid, hi)
    return hi


def one_pass_failure_bound(k: int, n: int, epsilon: float) -> float:
    """``F(k; n, eps) = sum_{i=0}^{k} C(n, i) eps^i (1 - eps)^(n - i)``, the binomial CDF.

    The probability, over the ``n`` samples, that the one-pass level with ``k`` allowed
    outliers leaves more than ``epsilon`` of the sampling distribution marked safe yet
    violating (an upper bound; equality when ``V`` is continuous among violators).
    """
    # P(Bin(n, eps) <= k) = 1 - I_eps(k + 1, n - k): the regularised incomplete beta is
    # exact at large n and tiny eps (scipy's bdtr is not) and 100x quicker than binom.cdf.
    from scipy.special import betaincc

    if k < 0:
        return 0.0
    if k >= n:
        return 1.0
    return float(betaincc(k + 1, n - k, epsilon))


def one_pass_outliers(n: int, epsilon: float, beta: float) -> int:
    """The most outliers ``k`` that ``n`` samples allow: the largest with ``F(k; n, eps) <= beta``.

    More outliers give a lower level (a larger recovered set) at the same
    ``(epsilon, beta)``; ``k`` depends on ``(n, epsilon, beta)`` only, never on the
    sample, which the guarantee needs.

    Raises
    ------
    ValueError
        When not even ``k = 0`` meets ``beta`` (``(1 - eps)^n > beta``): ``n`` is below
        :func:`one_pass_sample_size`.
    """
    _check_rate("epsilon", epsilon)
    _check_rate("beta", beta)
    if one_pass_failure_bound(0, n, epsilon) > beta:
        raise ValueError(f"n={n} samples cannot certify epsilon={epsilon:g} at beta={beta:g}; "
                         f"need n >= {one_pass_sample_size(epsilon, beta)}")
    # F rises with k: the first k past beta lies in (0, n], since F(n; n, eps) = 1
    return _first_true(lambda k: one_pass_failure_bound(k, n, epsilon) > beta, 0, n) - 1


def one_pass_sample_size(epsilon: float, beta: float, outliers: int = 0) -> int:
    """The fewest i.i.d. samples ``N`` with ``F(outliers; N, eps) <= beta``.

    For ``outliers = 0`` this is ``ceil(ln(beta) / ln(1 - eps))`` (about
    ``ln(1 / beta) / eps``): 688 at ``eps = 0.01, beta = 1e-3`` and 36,823 at
    Lin & Bansal's ``eps = 1e-3, beta = 1e-16``, where one round of
    :func:`scenario_sample_size` takes 1,582 and 75,683. Outliers cost samples: 1,640
    for ``outliers = 5`` at ``eps = 0.01, beta = 1e-3``.
    """
    _check_rate("epsilon", epsilon)
    _check_rate("beta", beta)
    if outliers < 0:
        raise ValueError(f"outliers={outliers!r} must be zero or positive")
    # F(k; N, eps) falls as N grows: double an upper bracket, then bisect.
    lo, hi = outliers, max(2 * (outliers + 1), 2)  # F(k; k, eps) = 1 > beta
    while one_pass_failure_bound(outliers, hi, epsilon) > beta:
        lo, hi = hi, 2 * hi
        if hi > 2**62:
            raise ValueError(f"epsilon={epsilon!r} is too small for a finite sample size")
    return _first_true(lambda n: one_pass_failure_bound(outliers, n, epsilon) <= beta, lo, hi)


def one_pass_epsilon(n: int, beta: float, outliers: int = 0) -> float:
    """The smallest ``eps`` that ``n`` samples with ``outliers`` allowed certify at ``beta``.

    The solution of ``F(outliers; n, eps) = beta``, i.e. the upper ``beta`` quantile of
    ``Beta(outliers + 1, n - outliers)``: the one-sided Clopper-Pearson bound at
    confidence ``1 - beta`` (computed from the upper tail, exact at tiny ``beta``
    where ``1 - beta`` rounds to 1).
    """
    from scipy.special import betainccinv

    _check_rate("beta", beta)
    if not 0 <= outliers < n:
        raise ValueError(f"need 0 <= outliers < n, got outliers={outliers}, n={n}")
    return float(betainccinv(outliers + 1, n - outliers, beta))


@dataclass(frozen=True)
class OnePassDelta:
    """The outcome of :func:`one_pass_delta`.

    Attributes
    ----------
    delta : float
        The level: states with ``V > delta`` stay marked safe.
    k : int
        Outliers allowed: sample violators that may stay marked safe.
    n : int
        Samples (i.i.d. from the sampling distribution, uniform on the domain).
    epsilon, beta : float
        The guarantee: ``P(V > delta and violates) <= epsilon`` with confidence ``1 - beta``.
    floor : float
        The level below which delta is never put (the solver's own, 0).
    violators : int
        Sample violators marked safe at ``floor``.
    kept_violators : int
        Sample violators still marked safe at ``delta`` (at most ``k``).
    safe_fraction : float
        Share of the sample claimed at ``delta`` (marked safe, or for reach problems able to
        reach: the recovered volume, as a fraction of the domain when the sample is
        uniform on it).
    failure_bound : float
        ``F(k; n, epsilon) <= beta``: the confidence actually reached is ``1 - failure_bound``.
    method : str
        ``"one-pass"`` (a key of :data:`DELTA_METHODS`).
    guarantee : str
        The guarantee in words.
    """

    delta: float
    k: int
    n: int
    epsilon: float
    beta: float
    floor: float
    violators: int
    kept_violators: int
    safe_fraction: float
    failure_bound: float
    method: str
    guarantee: str


def one_pass_delta(values: np.ndarray, violated: np.ndarray, *, epsilon: float = 1e-3,
                   beta: float = 1e-16, outliers: int | None = None,
                   floor: float = 0.0, sense: str = "avoid") -> OnePassDelta:
    """The one-pass level: the ``(k + 1)``-th largest value among the sample's violators.

    For ``sense="reach"`` (reach BRTs, BRSs and BRATs) the claimed set is
    ``{V <= delta}``, a *violator* is a state that failed (did not reach the target, or
    met the obstacle first), and the order flips: ``delta`` is the float just below the
    ``(k + 1)``-th *smallest* value among the violators claimed at ``floor`` (so that it
    leaves the closed set), at most ``floor``. It is the avoid rule applied to ``-V``,
    so the guarantee is the same.

    Parameters
    ----------
    values : array (n,)
        The solver's value ``V(x_i, T)`` at ``n`` i.i.d. states drawn uniformly from the
        domain (any fixed distribution works; the guarantee is then under it, though
        the ``guarantee`` text names the uniform one). NaN counts as never marked safe.
    violated : bool array (n,)
        True where the rollout from ``x_i`` violated. Only states with
        ``V > floor`` are read, so the others need no rollout (pass False).
    epsilon, beta : float
        The guarantee sought (see Notes).
    outliers : int, optional
        ``k``, fixed before looking at the sample; by default the largest ``k`` that
        ``(n, epsilon, beta)`` allow (:func:`one_pass_outliers`), which recovers the
        largest set. Choosing ``k`` from the sample itself voids the guarantee.
    floor : float
        The returned level is at least ``floor`` (default 0: no state the solver marks
        unsafe becomes safe). Raising a level only shrinks ``{V > delta}``, so the
        guarantee holds for any floor; ``-inf`` gives the bare order statistic.

    Returns
    -------
    OnePassDelta
        ``delta = max(floor, w_(k+1))``, ``w_(1) >= w_(2) >= ...`` the values of the
        sample violators, and ``delta = floor`` when there are at most ``k`` of them
        above it (in particular when there is none: the solver's own set stands).

    Raises
    ------
    ValueError
        On mismatched or empty input, or when ``n`` cannot certify ``(epsilon, beta)``
        with ``k`` outliers (``F(k; n, epsilon) > beta``).

    Notes
    -----
    Let ``P`` be the sampling distribution, ``u(x)`` the violation indicator and
    ``R(d) = P{V > d and u = 1}`` (non-increasing, right-continuous in ``d``). Then

        ``P^n[ R(delta) > epsilon ] <= F(k; n, epsilon) <= beta``,

    for every ``V``, ``u`` and ``P``, ties included. Proof: put
    ``d* = inf{d : R(d) <= epsilon}``; ``R(delta) > epsilon`` only if ``delta < d*``,
    which needs at most ``k`` sample violators in ``A = {V >= d*, u = 1}``; and
    ``P(A) = lim_{d -> d*-} R(d) >= epsilon``, so that count is
    ``Binomial(n, P(A))`` and is at most ``k`` with probability at most
    ``F(k; n, epsilon)``. It is robust scenario optimisation with one decision
    variable and ``k`` discarded constraints (Campi & Garatti 2011), and split
    conformal prediction with the score ``V`` on violators (``-inf`` elsewhere): its
    miscoverage ``R(delta)`` is stochastically at most ``Beta(k + 1, n - k)`` (equal in
    law when ``V`` is continuous among violators and the floor does not bind), so
    ``E[R(delta)] <= (k + 1) / (n + 1)``.

    The bound is on a share of the *domain*, not a rate within the recovered set: the
    rate within it is ``R(delta) / P(V > delta)``, up to ``epsilon / safe_fraction``.
    """
    v = np.asarray(values, dtype=float).ravel()
    bad = np.asarray(violated, dtype=bool).ravel()
    n = v.size
    if n == 0 or bad.size != n:
        raise ValueError(f"need as many violation flags as values (> 0), got {bad.size} and {n}")
    _check_rate("epsilon", epsilon)
    _check_rate("beta", beta)
    k = one_pass_outliers(n, epsilon, beta) if outliers is None else int(outliers)
    if k < 0:
        raise ValueError(f"outliers={outliers!r} must be zero or positive")
    failure = one_pass_failure_bound(k, n, epsilon)
    if failure > beta:
        raise ValueError(f"{n} samples with {k} outliers certify epsilon={epsilon:g} only at "
                         f"beta={failure:.3g} > {beta:g}; need n >= "
                         f"{one_pass_sample_size(epsilon, beta, k)}")
    if sense == "avoid":
        w = np.sort(v[bad & (v > floor)])[::-1]  # violators marked safe at the floor, NaN dropped
        delta = float(w[k]) if w.size > k else float(floor)
        safe = v > delta
        claim, fail = f"marked safe (V > {delta:.4g})", "violates"
    elif sense == "reach":
        w = np.sort(v[bad & (v <= floor)])  # failures claimed at the floor, NaN dropped
        with np.errstate(under="ignore"):  # a failure at V = 0 steps to a subnormal
            delta = float(np.nextafter(w[k], -np.inf)) if w.size > k else float(floor)
        safe = v <= delta
        claim, fail = f"marked able to reach the target (V <= {delta:.4g})", "fails"
    else:
        raise ValueError(f"sense={sense!r} is not 'avoid' or 'reach'")
    guarantee = (f"with confidence >= 1 - {failure:.3g} (asked 1 - {beta:g}), a state drawn "
                 f"uniformly from the domain is {claim} and {fail} with "
                 f"probability <= {epsilon:g} ({n} samples, {k} outliers allowed)")
    return OnePassDelta(delta=delta, k=k, n=n, epsilon=float(epsilon), beta=float(beta),
                        floor=float(floor), violators=int(w.size),
                        kept_violators=int(np.sum(safe & bad)),
                        safe_fraction=float(safe.mean()), failure_bound=failure,
                        method="one-pass", guarantee=guarantee)


def rounds_failure_bound(epsilon: float, n: int, max_rounds: int) -> float:
    """The probability bound of a wrong ``verified`` from :func:`recover_delta`.

    ``min(1, max_rounds * (1 - eps)^n)``: each round tests a level fixed before its
    batch, a clean batch of ``n`` at a level whose rate exceeds ``eps`` has
    probability at most ``(1 - eps)^n``, and the run stops at one of at most
    ``max_rounds`` such tests (union bound). At ``n = scenario_sample_size(eps, beta)``
    it is at most ``max_rounds * beta^2 * e^-2``, below ``beta`` for ``max_rounds <= 7``.
    """
    _check_rate("epsilon", epsilon)
    return float(min(1.0, max_rounds * math.exp(n * math.log1p(-epsilon))))


def describe_delta(result: DeltaRecovery | OnePassDelta, sense: str = "avoid") -> str:
    """One line naming the method, the level and its guarantee, for either method.

    ``sense`` is the one ``recover_delta`` ran with (a :class:`DeltaRecovery` does
    not record it); a one-pass result names its own claim.
    """
    if isinstance(result, OnePassDelta):
        return f"delta = {result.delta:.4g} [{DELTA_METHODS['one-pass']}]: {result.guarantee}"
    rounds = len(result.rounds)
    claimed = f"{{V > {result.delta:.4g}}}" if sense == "avoid" else f"{{V <= {result.delta:.4g}}}"
    if result.verified:
        text = (f"with confidence >= 1 - {result.beta:g}, a state drawn uniformly from "
                f"{claimed} fails with probability <= {result.epsilon:g} "
                f"({rounds} rounds of {result.samples} samples)")
    else:
        text = f"not verified after {rounds} rounds of {result.samples} samples: no guarantee"
    return f"delta = {result.delta:.4g} [{DELTA_METHODS['rounds']}]: {text}"
