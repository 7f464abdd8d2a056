"""The delta-level protocols beyond the rounds: the one pass, and the papers' own terms.

* :func:`one_pass` -- the one-pass level (``--delta-method one-pass``, every problem
  sense): one uniform sample, rollouts from its claimed part, the level an order
  statistic of the violators' values (:func:`~reachbench.evaluation.certify.one_pass.one_pass_delta`).
  With ``--outliers k`` (and under ``--verification l4dc2024``) ``k`` is fixed and eps
  certified from ``(N, beta, k)``; the L4DC preset adds the assured volume on
  ``volume_samples`` fresh uniform states and the eps-against-volume curve (their Fig. 2).
* :func:`icra_volumes` -- after the rounds of ``--verification icra2023``: the learned
  and recovered volumes on ``volume_samples`` uniform states (ICRA 2023: 1,000,000) and
  the violation rate of the recovered set by mass sampling: ``mass_samples`` of those
  states in the recovered set rolled out.

A "violation" is the sense's failure (:mod:`reachbench.evaluation.rollouts.outcomes`): entering
the target for avoid problems, failing to reach it (or meeting the obstacle first) for
reach problems; the claimed set is ``{V > delta}`` or ``{V <= delta}``.
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Any

import numpy as np

from reachbench.core.hashing import canonical_json
from reachbench.evaluation.rollouts.outcomes import TERMS

#: Words per sense in the metric names.
WORDS = {"avoid": ("safe", "violation"), "reach": ("reach", "failure")}
#: Seed offset of the volume states (the rollouts use ``seed``, the rounds ``seed + 1``).
VOLUME_SEED = 3
#: Folder of a run with the eps-against-volume curves, one ``<solver>-<disturbance>.npz`` each
#: (not under ``rollouts/``, whose files are all per-rollout outcomes).
CURVES = "outlier_curves"


def one_pass(ctx, name: str, failed, settings, horizon: float, scope: dict, sense: str,
             reuse=None) -> dict[str, Any]:
    """The one-pass delta level of ``name`` (Lin & Bansal 2024); its metrics and summary.

    ``failed(states) -> bool array`` rolls states out; ``reuse = (states, values, claimed,
    failed_claimed)`` is a uniform sample already rolled out (its claimed part), used
    instead of a fresh one.
    """
    from reachbench.evaluation.rollouts.sampling import marked, sample_uniform
    from reachbench.evaluation.certify.one_pass import one_pass_delta, one_pass_sample_size
    from reachbench.evaluation.certify.statistics import describe_delta

    model = ctx.models[name]
    if reuse is not None:
        states, values, claimed, bad = reuse
        n = int(values.shape[0])
        violated = np.zeros(n, dtype=bool)
        violated[claimed] = bad
    else:
        n = int(settings.samples or one_pass_sample_size(settings.epsilon, settings.beta))
        states = sample_uniform(ctx.system, n, np.random.default_rng(settings.seed + 1))
        values = np.asarray(model.value(states, horizon), dtype=float)
        violated = np.zeros(n, dtype=bool)
        claimed = marked(values, 0.0, sense)
        if claimed.any():
            violated[claimed] = failed(states[claimed])
    res = one_pass_delta(values, violated, epsilon=settings.epsilon, beta=settings.beta,
                         outliers=settings.outliers, sense=sense)
    how = "eps certified from (N, beta, k)" if settings.certified else "eps given, k the most allowed"
    details = canonical_json({"method": res.method, "k": res.k, "guarantee": res.guarantee,
                              "how": how})
    ctx.add_metric(name, "delta_level", res.delta, "", **scope, details=details)
    ctx.add_metric(name, "delta_verified", 1.0, "bool", **scope, details=details)
    ctx.add_metric(name, "delta_rounds", 1, "count", **scope)
    ctx.add_metric(name, "delta_samples", n, "count", **scope)
    ctx.add_metric(name, "delta_epsilon", res.epsilon, "", **scope, details=canonical_json(
        {"how": how}))
    ctx.add_metric(name, "delta_beta", res.beta, "", **scope)
    ctx.add_metric(name, "delta_outliers", res.k, "count", **scope)
    ctx.add_metric(name, "delta_violators", res.violators, "count", **scope, details=canonical_json(
        {"meaning": f"sample states claimed at level 0 that {TERMS[sense]['fail']}"}))
    ctx.add_metric(name, "delta_kept_violators", res.kept_violators, "count", **scope)
    ctx.add_metric(name, TERMS[sense]["volume"], 100.0 * res.safe_fraction, "%", **scope,
                   details=canonical_json({"from": f"{n} uniform samples"}))
    ctx.note(f"{name} delta-level: {describe_delta(res)}")
    summary = {"delta": res.delta, "verified": True, "method": res.method, "k": res.k,
               "epsilon": res.epsilon, "samples": n, "violators": res.violators}
    if settings.verification == "l4dc2024":
        summary["l4dc2024"] = _l4dc(ctx, name, model, values, violated, res, settings, horizon,
                                    scope, sense)
    return summary


def _volume_values(ctx, model, settings, horizon: float):
    """``volume_samples`` uniform states (their own seed) and the model's values there."""
    from reachbench.evaluation.rollouts.sampling import sample_uniform

    count = int(settings.volume_samples or 0)
    if count <= 0:
        return None, None
    states = sample_uniform(ctx.system, count, np.random.default_rng(settings.seed + VOLUME_SEED))
    return states, np.asarray(model.value(states, horizon), dtype=float)


def _l4dc(ctx, name, model, values, violated, res, settings, horizon, scope, sense) -> dict:
    """The assured volume on the volume states and the eps-against-volume curve."""
    from reachbench.core.io import atomic_open
    from reachbench.evaluation.certify.conformal import outlier_curve
    from reachbench.evaluation.rollouts.sampling import marked

    word = WORDS[sense][0]
    _, vol = _volume_values(ctx, model, settings, horizon)
    out: dict[str, Any] = {"epsilon": res.epsilon, "k": res.k, "n": res.n, "beta": res.beta}
    if vol is not None:
        assured = 100.0 * float(np.mean(marked(vol, res.delta, sense)))
        learned = 100.0 * float(np.mean(marked(vol, 0.0, sense)))
        info = canonical_json({"states": int(vol.size), "delta": res.delta, "k": res.k,
                               "epsilon": res.epsilon, "beta": res.beta, "n": res.n})
        ctx.add_metric(name, f"l4dc2024_assured_{word}_volume_pct", assured, "%", **scope,
                       details=info)
        ctx.add_metric(name, f"l4dc2024_learned_{word}_volume_pct", learned, "%", **scope,
                       details=info)
        out.update(assured_volume_pct=assured, learned_volume_pct=learned,
                   volume_states=int(vol.size))
    ctx.add_metric(name, "l4dc2024_certified_epsilon", res.epsilon, "", **scope,
                   details=canonical_json({"n": res.n, "beta": res.beta, "k": res.k}))
    curve = outlier_curve(values, violated, res.beta, settings.curve_outliers, sense,
                          volume_values=vol)
    rows = [asdict(p) for p in curve]
    path = ctx.staging / CURVES / f"{name}-{scope.get('disturbance', 'reference')}.npz"
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_open(path) as fh:
        np.savez_compressed(fh, **{key: np.asarray([r[key] for r in rows]) for key in rows[0]},
                            n=res.n, beta=res.beta, sense=sense)
    out["curve"] = rows
    ctx.note(f"{name} L4DC 2024 one pass: N = {res.n:,}, beta = {res.beta:g}, k = {res.k} -> "
             f"certified eps = {res.epsilon:.3g}, level {res.delta:.4g}; assured {word} volume "
             f"{out.get('assured_volume_pct', float('nan')):.2f} % of the domain "
             f"(learned {out.get('learned_volume_pct', float('nan')):.2f} %)")
    return out


def icra_volumes(ctx, name: str, model, delta: float, verified: bool, failed, settings,
                 horizon: float, scope: dict, sense: str) -> dict[str, Any]:
    """ICRA 2023's closing estimates: learned and recovered volume, mass-sampled violation rate.

    ``failed(states) -> bool array`` rolls states out (the run's own closed loop).
    """
    from reachbench.evaluation.rollouts.sampling import marked
    from reachbench.evaluation.certify.statistics import clopper_pearson_upper

    word, bad = WORDS[sense]
    states, vol = _volume_values(ctx, model, settings, horizon)
    if vol is None:
        return {}
    learned = marked(vol, 0.0, sense)
    recovered = marked(vol, delta, sense)
    info = canonical_json({"states": int(vol.size), "delta": delta, "verified": verified})
    ctx.add_metric(name, f"icra2023_learned_{word}_volume_pct", 100.0 * float(learned.mean()),
                   "%", **scope, details=info)
    ctx.add_metric(name, f"icra2023_recovered_{word}_volume_pct",
                   100.0 * float(recovered.mean()), "%", **scope, details=info)
    out = {"learned_volume_pct": 100.0 * float(learned.mean()),
           "recovered_volume_pct": 100.0 * float(recovered.mean()),
           "volume_states": int(vol.size), "delta": delta, "verified": verified}
    m = min(int(settings.mass_samples or 0), int(recovered.sum()))
    if m > 0:
        # the first m recovered volume states: uniform within the recovered set
        pick = np.flatnonzero(recovered)[:m]
        k = int(np.sum(failed(states[pick])))
        ucb = clopper_pearson_upper(k, m)
        details = canonical_json({"rolled_out": m, "from": f"{vol.size} uniform states",
                                  "confidence": 0.95, "method": "clopper-pearson one-sided"})
        ctx.add_metric(name, f"icra2023_recovered_{bad}_rate_pct", 100.0 * k / m, "%", **scope,
                       details=details)
        ctx.add_metric(name, f"icra2023_recovered_{bad}_ucb_pct", 100.0 * ucb, "%", **scope,
                       details=details)
        ctx.add_metric(name, "icra2023_mass_samples", m, "count", **scope)
        out.update(mass_samples=m, mass_failures=k, mass_rate_pct=100.0 * k / m,
                   mass_ucb_pct=100.0 * ucb)
    ctx.note(f"{name} ICRA 2023 volumes on {vol.size:,} uniform states: learned {word} "
             f"{out['learned_volume_pct']:.2f} %, recovered (level {delta:.4g}) "
             f"{out['recovered_volume_pct']:.2f} %" +
             (f"; mass-sampled {bad} rate {out['mass_rate_pct']:.3g} % of {m:,}"
              if m > 0 else ""))
    return out
