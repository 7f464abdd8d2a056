"""Scoring against a bound reference: only the errors the bound makes certain.

A bound (:mod:`reachbench.core.bounds`) knows one side of the true set. Against an
*inner* bound a solver can be shown to miss unsafe states (marked safe where the bound
proves them inside the BRT); against an *outer* one to claim too much (marked inside
where the bound proves them outside). Everything else -- value errors, the other
side's errors, IoU -- needs the true value and is not reported.

Only states beyond the bound's own error bar ``e`` count (its members are grid
solutions with errors of their own): the bar is the largest estimated error of any
member near its zero level (:func:`error_bar`), from the ``--reference-check``
solves. Without them ``e = 0`` and the report says that the count may include the
grids' own errors.
"""

from __future__ import annotations

import math

import numpy as np

from reachbench.core.bounds import certain_errors
from reachbench.core.hashing import canonical_json
from reachbench.evaluation.scoring.sets import share_interval
from reachbench.evaluation.scoring.values import REFERENCE_OUTSIDE


def error_bar(estimates, keys, tau: float) -> tuple[float, str]:
    """``(e, how)``: the largest near-zero-level error estimate of the members ``keys``.

    ``estimates`` maps ``(key, tau)`` to the member's
    :class:`~reachbench.evaluation.resolution.reference_error.ReferenceUncertainty` (Richardson
    from its coarser solves, with the safety factor). ``e`` is the maximum over members
    of the estimated largest error near its zero level (the larger of the band
    ``|V| <= band_width`` and the zero level itself, ``near_zero_max``): a state whose
    bound value lies beyond ``e`` keeps its sign under every member's error. ``0`` with
    ``how`` saying so when a member has no check.
    """
    bars = []
    for key in keys:
        est = estimates.get((key, tau))
        if est is None:
            return 0.0, (f"no error bar: {key} has no reference check "
                         "(--reference-check off or its grid too small); certain errors may "
                         "include the grids' own errors")
        value = est.near_zero_max if math.isfinite(est.near_zero_max) else est.value_max
        bars.append(float(value))
    return max(bars), "largest estimated error of a member near its zero level"


def score_bound(ctx, name: str, model, bound_model, states, times, side: str,
                bars: dict[float, float]) -> None:
    """Certain-error metrics of ``model`` against the bound ``bound_model`` on ``states``.

    Parameters
    ----------
    ctx : RunContext
        Receives the metric rows.
    name : str
        The solver scored.
    model, bound_model : value functions
        ``value(states, tau)`` of the solver and of the bound.
    states : ndarray, shape (N, n)
        The sampled evaluation set.
    times : sequence of float
        Times-to-go scored.
    side : str
        ``"inner"`` or ``"outer"``.
    bars : dict
        The bound's error bar per time (:func:`error_bar`).
    """
    n = states.shape[0]
    for tau in times:
        v = np.asarray(model.value(states, tau), dtype=float)
        b = np.asarray(bound_model.value(states, tau, outside=REFERENCE_OUTSIDE), dtype=float)
        e = float(bars[tau])
        c = certain_errors(b, v, side, e)
        of_set = c["decided"] if side == "inner" else c["marked"]
        what = ("the bound's certain set {B < -e}" if side == "inner"
                else "the solver's marked set {V <= 0}")
        for metric, count, total, whole in (
                ("bound_certain_error_pct", c["errors"], c["states"], "the domain"),
                ("bound_certain_error_of_set_pct", c["errors"], of_set, what),
                ("bound_set_pct", c["decided"], c["states"], "the domain")):
            share = 100.0 * count / total if total else float("nan")
            lo, hi = share_interval(count, total) if total else (float("nan"),) * 2
            ctx.add_metric(name, metric, share, "%", tau=tau, details=canonical_json(
                {"count": count, "of": total, "share_of": whole,
                 "ci95_pct": [100 * lo, 100 * hi], "side": side, "error_bar": e}))
        ucb = 100 * share_interval(c["errors"], c["states"])[1] if c["states"] else math.nan
        ctx.add_metric(name, "bound_certain_error_ucb95_pct", ucb, "%", tau=tau)
    final = max(times)
    pick = {r["metric"]: r["value"] for r in ctx.rows
            if r["solver"] == name and r.get("tau") == final}
    kind = "false-safe" if side == "inner" else "false-feasible"
    ctx.note(f"{name} vs the {side} bound {ctx.request.reference} at tau={final:g} on {n:,} "
             f"sampled states: certainly {kind} {pick['bound_certain_error_pct']:.3g} % of the "
             f"domain (95 % bound {pick['bound_certain_error_ucb95_pct']:.3g} %), "
             f"{pick['bound_certain_error_of_set_pct']:.3g} % of {what}; error bar "
             f"{bars[final]:.3g}")
