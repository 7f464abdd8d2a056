"""The one-pass delta level: robust scenario optimisation, or split conformal prediction.

Lin & Bansal (L4DC 2024, arXiv 2312.08604): one uniform sample of ``N`` states, the level
the ``(k + 1)``-th largest value among its violators (:func:`one_pass_delta`), and the
sizes ``(N, eps, beta, k)`` that certify it. Offered beside the scenario rounds of
:mod:`reachbench.evaluation.certify.statistics`, which stay the default (that module's
docstring says why).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from reachbench.evaluation.certify.statistics import check_rate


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
    check_rate("epsilon", epsilon)
    check_rate("beta", beta)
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
    :func:`~reachbench.evaluation.certify.statistics.scenario_sample_size` takes 1,582 and
    75,683. Outliers cost samples: 1,640 for ``outliers = 5`` at ``eps = 0.01, beta = 1e-3``.
    """
    check_rate("epsilon", epsilon)
    check_rate("beta", beta)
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

    check_rate("beta", beta)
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
        ``"one-pass"`` (a key of :data:`~reachbench.evaluation.certify.statistics.DELTA_METHODS`).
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
    check_rate("epsilon", epsilon)
    check_rate("beta", beta)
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
