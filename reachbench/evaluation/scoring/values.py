"""Value and BRT errors of a solver against the run's reference, on the reference's nodes."""

from __future__ import annotations

from reachbench.core.hashing import canonical_json

#: The rule scores on sampled states ask of a reference (:mod:`reachbench.core.models`):
#: the states lie in the domain box, but a projection's or a bound's image of one may
#: leave its low grid's box, and a NaN there would drop the state from every score.
REFERENCE_OUTSIDE = "clamp"


# -- value and BRT errors -------------------------------------------------------------------
def score_values(ctx, name: str, vf, ref, times, band_width: float) -> None:
    """Value errors (full domain and boundary band) and BRT errors of ``vf`` against ``ref``."""
    from reachbench.evaluation.scoring.metrics import (boundary_band, brt_errors, split_label,
                                                       split_names, value_errors)

    sense = ctx.system.mode
    danger, conservative, _ = split_names(sense)
    if vf.grid.shape != ref.grid.shape:
        ctx.note(f"evaluation: {name} is on grid {vf.grid.shape}, the reference on "
                 f"{ref.grid.shape}; value errors skipped")
        return
    for tau in times:
        a, r = vf.at(tau), ref.at(tau)
        full = value_errors(r, a)
        band = value_errors(r, a, mask=boundary_band(r, band_width))
        details = canonical_json({"band_width": band_width, "band_nodes": band["count"]})
        for key in ("mse", "mae", "max_error"):
            ctx.add_metric(name, key, full[key], "", tau=tau)
            ctx.add_metric(name, f"band_{key}", band[key], "", tau=tau, details=details)
        brt = brt_errors(r, a, sense)
        for key, unit in (("volume_error_pct", "%"), (danger, "%"), (conservative, "%"),
                          ("iou", ""), ("volume_difference_pct", "%")):
            ctx.add_metric(name, key, brt[key], unit, tau=tau)
    final = max(times)
    last = [r for r in ctx.rows if r["solver"] == name and r.get("tau") == final]
    pick = {r["metric"]: r["value"] for r in last}
    ctx.note(f"{name} vs {ctx.request.reference} at tau={final:g}: MSE {pick['mse']:.3g}, BRT volume error "
             f"{pick['volume_error_pct']:.3g} % ({split_label(danger)} {pick[danger]:.3g} %, "
             f"the dangerous side; {split_label(conservative)} {pick[conservative]:.3g} %), "
             f"IoU {pick['iou']:.4f}")


def score_samples(ctx, name: str, model, ref_model, states, times, band_width: float) -> None:
    """Value and BRT errors of ``model`` against ``ref_model`` on sampled ``states``.

    The same metrics as :func:`score_values`; each volume share also gets its 95 %
    Clopper-Pearson interval (``*_ci95`` in ``details`` and an upper bound row for
    the dangerous one, ``false_safe_ucb95_pct`` or ``false_reach_ucb95_pct``).
    """
    import numpy as np

    from reachbench.evaluation.scoring.metrics import (boundary_band, brt_errors, split_label,
                                                       split_names, value_errors)
    from reachbench.evaluation.scoring.sets import share_interval

    sense = ctx.system.mode
    danger, conservative, bound = split_names(sense)
    n = states.shape[0]
    for tau in times:
        a = np.asarray(model.value(states, tau), dtype=float)
        r = np.asarray(ref_model.value(states, tau, outside=REFERENCE_OUTSIDE), dtype=float)
        full = value_errors(r, a)
        band = value_errors(r, a, mask=boundary_band(r, band_width))
        for key in ("mse", "mae", "max_error"):
            ctx.add_metric(name, key, full[key], "", tau=tau,
                           details=canonical_json({"states": full["count"], "set": "samples"}))
            ctx.add_metric(name, f"band_{key}", band[key], "", tau=tau,
                           details=canonical_json({"band_width": band_width,
                                                   "band_states": band["count"]}))
        brt = brt_errors(r, a, sense)
        missed, added = int(np.sum((r <= 0) & (a > 0))), int(np.sum((r > 0) & (a <= 0)))
        counts = {danger: missed if sense == "avoid" else added,
                  conservative: added if sense == "avoid" else missed,
                  "volume_error_pct": missed + added}
        for key, unit in (("volume_error_pct", "%"), (danger, "%"), (conservative, "%"),
                          ("iou", ""), ("volume_difference_pct", "%")):
            extra = {}
            if key in counts:
                lo, hi = share_interval(counts[key], n)
                extra = {"details": canonical_json({"ci95_pct": [100 * lo, 100 * hi],
                                                    "states": n})}
            ctx.add_metric(name, key, brt[key], unit, tau=tau, **extra)
        ctx.add_metric(name, bound, 100 * share_interval(counts[danger], n)[1], "%", tau=tau)
    final = max(times)
    pick = {r["metric"]: r["value"] for r in ctx.rows if r["solver"] == name and r.get("tau") == final}
    ctx.note(f"{name} vs {ctx.request.reference} at tau={final:g} on {n:,} sampled states: MSE "
             f"{pick['mse']:.3g}, BRT volume error {pick['volume_error_pct']:.3g} % "
             f"({split_label(danger)} {pick[danger]:.3g} %, 95 % bound {pick[bound]:.3g} %, "
             f"the dangerous side; {split_label(conservative)} {pick[conservative]:.3g} %)")
