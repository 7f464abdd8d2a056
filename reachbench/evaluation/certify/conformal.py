"""The outlier-robust / conformal one pass in the L4DC 2024 paper's own terms.

Lin & Bansal (L4DC 2024, arXiv 2312.08604) fix the sample size ``N``, the confidence
``beta`` and the outliers ``k`` allowed, and *certify* the smallest ``eps`` those give:
``F(k; N, eps) = beta`` (:func:`~reachbench.evaluation.certify.one_pass.one_pass_epsilon`).
The level is the ``(k + 1)``-th worst violator's value (the recovered set keeps at most
``k`` of the sample's violators) and the *assured safe volume* is the share of the
domain claimed beyond it. Their Fig. 2 draws, for one sample, ``eps`` against that
volume as ``k`` grows: more outliers, a weaker ``eps`` and a larger set.
:func:`outlier_curve` computes those points; the figure is in
:mod:`reachbench.reporting.conformal_figure`.

Default sizes (their multi-vehicle study): ``N = 116,485``, ``beta = 1e-16``,
``k = 0``, which certifies ``eps = 10^-3.5`` (3.16e-4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reachbench.evaluation.certify.one_pass import (one_pass_delta, one_pass_epsilon,
                                                    one_pass_failure_bound)

#: The L4DC 2024 multi-vehicle sample size and confidence (eps = 10^-3.5 at k = 0).
L4DC_SAMPLES = 116_485
L4DC_BETA = 1e-16


def certified_epsilon(n: int, beta: float, outliers: int = 0) -> float:
    """The smallest ``eps`` with ``F(outliers; n, eps) <= beta``, exactly (not only to rounding).

    :func:`~reachbench.evaluation.certify.one_pass.one_pass_epsilon` solves ``F = beta`` to
    floating-point accuracy, so ``F`` at its answer may exceed ``beta`` in the last
    digits; this steps up by ulps until it does not, so that
    :func:`~reachbench.evaluation.certify.one_pass.one_pass_delta` accepts it.
    """
    eps = one_pass_epsilon(int(n), beta, int(outliers))
    for _ in range(64):
        if one_pass_failure_bound(int(outliers), int(n), eps) <= beta:
            return float(eps)
        eps = float(np.nextafter(eps, 1.0)) * (1.0 + 1e-12)
    raise ValueError(f"cannot certify an epsilon for n={n}, beta={beta:g}, k={outliers}")


@dataclass(frozen=True)
class CurvePoint:
    """One point of the eps-against-volume curve: ``k`` outliers allowed."""

    k: int
    epsilon: float
    delta: float
    volume_pct: float  # share of the volume states claimed at delta
    sample_volume_pct: float  # share of the rollout sample claimed at delta
    kept_violators: int


def _claimed_share(sorted_values: np.ndarray, level: float, sense: str) -> float:
    """Share of the (finite, ascending) ``sorted_values`` with ``V > level`` (avoid) or
    ``V <= level`` (reach)."""
    if sorted_values.size == 0:
        return float("nan")
    if sense == "avoid":
        count = sorted_values.size - np.searchsorted(sorted_values, level, side="right")
    else:
        count = np.searchsorted(sorted_values, level, side="right")
    return float(count) / sorted_values.size


def outlier_curve(values: np.ndarray, violated: np.ndarray, beta: float, max_outliers: int,
                  sense: str = "avoid", volume_values: np.ndarray | None = None
                  ) -> list[CurvePoint]:
    """The certified ``eps`` and the claimed volume for ``k = 0 .. max_outliers``.

    Parameters
    ----------
    values, violated : arrays (n,)
        The uniform sample's values and its violations (only claimed states are read).
    beta : float
        The confidence parameter, fixed for the whole curve.
    max_outliers : int
        The largest ``k`` (capped at ``n - 1``).
    sense : {"avoid", "reach"}
        Which side of the level is claimed.
    volume_values : array, optional
        Values on a larger uniform sample for the volume (default: ``values``); NaN
        counts as not claimed.

    Returns
    -------
    list of CurvePoint
        One per ``k``. Each point is a valid certificate on its own; reading several
        off one sample and keeping the best is choosing ``k`` after looking, which
        the guarantee does not cover (the figure says so).
    """
    v = np.asarray(values, dtype=float)
    n = v.size
    vol = v if volume_values is None else np.asarray(volume_values, dtype=float)
    finite_vol = np.sort(vol[np.isfinite(vol)])
    scale = finite_vol.size / max(vol.size, 1)  # NaN states are never claimed
    points = []
    for k in range(0, min(int(max_outliers), n - 1) + 1):
        eps = certified_epsilon(n, beta, k)
        res = one_pass_delta(v, violated, epsilon=eps, beta=beta, outliers=k, sense=sense)
        points.append(CurvePoint(k, eps, res.delta,
                                 100.0 * scale * _claimed_share(finite_vol, res.delta, sense),
                                 100.0 * res.safe_fraction, res.kept_violators))
    return points
