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
``"one-pass"`` (:func:`~reachbench.evaluation.certify.one_pass.one_pass_delta`; L4DC 2024)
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


#: Identifiers of the delta-level methods; reported with every delta (:func:`describe_delta`).
DELTA_METHODS = {
    "rounds": "scenario rounds, Lin & Bansal ICRA 2023",
    "one-pass": "one-pass robust scenario / split conformal, Lin & Bansal L4DC 2024",
}
DEFAULT_DELTA_METHOD = "rounds"


def check_rate(name: str, value: float) -> None:
    """Raise ``ValueError`` unless the rate ``value`` (``epsilon``, ``beta``) lies in (0, 1)."""
    if not 0 < value < 1:
        raise ValueError(f"{name}={value!r} must lie in (0, 1)")


def rounds_failure_bound(epsilon: float, n: int, max_rounds: int) -> float:
    """The probability bound of a wrong ``verified`` from :func:`recover_delta`.

    ``min(1, max_rounds * (1 - eps)^n)``: each round tests a level fixed before its
    batch, a clean batch of ``n`` at a level whose rate exceeds ``eps`` has
    probability at most ``(1 - eps)^n``, and the run stops at one of at most
    ``max_rounds`` such tests (union bound). At ``n = scenario_sample_size(eps, beta)``
    it is at most ``max_rounds * beta^2 * e^-2``, below ``beta`` for ``max_rounds <= 7``.
    """
    check_rate("epsilon", epsilon)
    return float(min(1.0, max_rounds * math.exp(n * math.log1p(-epsilon))))


def describe_delta(result, sense: str = "avoid") -> str:
    """One line naming the method, the level and its guarantee, for either method:
    ``result`` is a :class:`DeltaRecovery` or a
    :class:`~reachbench.evaluation.certify.one_pass.OnePassDelta`.

    ``sense`` is the one ``recover_delta`` ran with (a :class:`DeltaRecovery` does
    not record it); a one-pass result names its own claim.
    """
    if not isinstance(result, DeltaRecovery):  # a one-pass result names its own claim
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
