"""The evaluation stage of a run: score each solver against the reference and roll out
its safety controller.

:data:`STAGE` is handed to :func:`reachbench.harness.run.execute` (by
:mod:`reachbench.pipeline`) and runs once every solver has filled ``ctx.values`` and
``ctx.models``. It adds, per solver:

* the count of its non-finite values on the evaluation set, and a refusal to score it
  if it has any (:func:`reachbench.evaluation.scoring.finite.check_finite`);
* value errors (:func:`reachbench.evaluation.scoring.metrics.value_errors`) on the run's grid at
  the chosen times, on the whole domain and on the band ``|V_ref| <= band_width``;
* BRT errors (:func:`reachbench.evaluation.scoring.metrics.brt_errors`) at the same times;
* rollout verification of the solver's safety controller and the delta-level
  recovery (:func:`reachbench.evaluation.certify.controller.verify_solver`).

The reference is the run's ``spec.reference`` when it ran; without one only the
rollouts (with each solver's own disturbance) are computed. Figures and reports
belong to :mod:`reachbench.reporting`.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from reachbench.core.hashing import canonical_json
from reachbench.evaluation.scoring.finite import check_finite
from reachbench.evaluation.scoring.values import score_samples, score_values
from reachbench.evaluation.scoring.sets import choose
from reachbench.evaluation.settings import EvaluationSettings, rollouts_supported, validate_options
from reachbench.evaluation.certify.controller import verify_solver
from reachbench.harness.run import Stage

log = logging.getLogger(__name__)

#: Uniform draws of the safety-filter study (only the feasible ones are rolled out).
DEFAULT_FILTER_SAMPLES = 200_000


def evaluate_run(ctx) -> None:
    """Add comparison metrics and rollout verification to the run."""
    settings = EvaluationSettings.from_options(ctx.request.options)
    horizon = float(ctx.request.times[-1])
    reference = ctx.request.reference
    ref = ctx.values.get(reference) if reference else None
    ref_model = ctx.models.get(reference) if reference else None
    others = [n for n in ctx.models if n != reference]
    nodes = ref is not None and all(n in ctx.values for n in others)
    evaluation_set = choose(ctx.system, ctx.request.grid, settings.eval_samples, nodes,
                            settings.seed)
    info: dict[str, Any] = {"reference": reference if ref_model is not None else None,
                            "settings": settings.to_dict(), "figures": [], "rollouts": {},
                            "set": evaluation_set.to_dict()}
    ctx.manifest["evaluation"] = info
    started = time.perf_counter()
    times = ctx.request.evaluation_times()
    info["times"] = list(times)
    # before any score: a solver NaN on most states must not be scored on the rest
    info["nonfinite"] = check_finite(ctx, evaluation_set, times, reference)
    for name, vf in ctx.values.items():
        ctx.add_metric(name, "brt_volume_pct", 100.0 * float(np.mean(vf.at(horizon) <= 0)), "%",
                       tau=horizon)
    plan = ctx.request.reference_plan
    low_keys = [k for k in ctx.low_values if k == reference or k.startswith(f"{reference}/")]
    if evaluation_set.kind == "samples":
        _sampled_volumes(ctx, evaluation_set, horizon)
    checked = [k for k in dict.fromkeys([reference] + low_keys)
               if reference and k in ctx.reference_checks]
    estimates = _estimates(ctx, checked, times, settings.band_width)  # once: bar and report
    if ref_model is None:
        ctx.note("evaluation: no reference in this run; value and BRT errors skipped")
    elif plan is not None and plan.kind == "bounds":
        _score_bound(ctx, reference, ref_model, others, evaluation_set, times, low_keys,
                     estimates)
    elif evaluation_set.kind == "nodes":
        for name in others:
            score_values(ctx, name, ctx.values[name], ref, times, settings.band_width)
    else:
        states = evaluation_set.states(ctx.system)
        for name in others:
            score_samples(ctx, name, ctx.models[name], ref_model, states, times,
                          settings.band_width)
    if checked:
        info["below_resolution"] = [f for k in checked
                                    for f in _reference_error(ctx, k, times, estimates)]
    reason = rollouts_supported(ctx.system, ctx.request.options)
    if plan is not None and plan.kind == "bounds" and settings.rollouts and not reason:
        from reachbench.evaluation.studies.three_way import evaluate_three_way

        three_way = evaluate_three_way(ctx, horizon, seed=settings.seed, dt=settings.dt)
        if three_way is not None:
            info["three_way"] = three_way
    if not settings.rollouts:
        ctx.note("evaluation: rollouts switched off")
    elif reason:
        ctx.note(f"evaluation: {reason}; rollouts skipped")
    else:
        settings.check_horizon(horizon)
        for name in ctx.models:
            for dist in _disturbances(settings.disturbance, name == reference,
                                      ref_model is not None):
                info["rollouts"][f"{name}/{dist}"] = verify_solver(ctx, name, dist, settings,
                                                                  horizon)
    if settings.rollouts and hasattr(ctx.system, "nominal_control"):
        _safety_filter(ctx, info, settings, reference)
    log.info("evaluation metrics took %.1f s", time.perf_counter() - started)
    _fill_parameters(ctx)


def _disturbances(choice: str, is_reference: bool, have_reference: bool) -> list[str]:
    if not have_reference:
        return ["own"]
    if choice == "both":
        return ["reference"] if is_reference else ["reference", "own"]
    if choice == "own" and is_reference:
        return ["reference"]  # the reference's own field is the reference
    return [choice]


def _safety_filter(ctx, info, settings, reference) -> None:
    """The least-restrictive filter of each solver on random scenarios (systems with a
    nominal controller): collisions without and with it, goals reached, interventions."""
    from reachbench.evaluation.studies.safety_filter import scenario_study

    info["filter_margin"] = settings.filter_margin
    studies = info.setdefault("safety_filter", {})
    for name, model in ctx.models.items():
        if name == reference:
            continue
        study = scenario_study(ctx.system, model, samples=DEFAULT_FILTER_SAMPLES,
                               rng=np.random.default_rng(settings.seed), dt=settings.dt,
                               margin=settings.filter_margin)
        studies[name] = study
        for part in ("nominal", "filtered", "filtered_all"):
            summary = study[part]
            for key in ("collision_rate", "intervention_rate"):
                if key == "intervention_rate" and part == "nominal":
                    continue
                ctx.add_metric(name, f"filter_{part}_{key}_pct", 100.0 * summary[key], "%",
                               details=canonical_json({"scenarios": summary["scenarios"],
                                                       "margin": settings.filter_margin}))
        f = study["filtered"]
        ctx.note(f"{name} safety filter (margin {settings.filter_margin:g}): of "
                 f"{study['feasible']:,} feasible starts, {study['nominal']['collisions']:,} "
                 f"collide with the nominal controllers; filtered, {f['collisions']:,} of "
                 f"those still collide and {f['reached']:,} reach both goals")


def _sampled_volumes(ctx, evaluation_set, horizon: float) -> None:
    """``brt_volume_pct`` of every model without grid values, from the sampled set, and
    every model's ``set_beyond_boundary_pct``."""
    from reachbench.evaluation.scoring.sets import share_interval

    states = evaluation_set.states(ctx.system)
    # the set at tau = 0: a set that adds nothing to it learnt the boundary condition only
    problem = ctx.request.options.get("problem") or ctx.system.default_problem
    x = tuple(np.asarray(states, dtype=float).T)
    initial = np.broadcast_to(ctx.system.boundary_value(x, problem, np), states.shape[:-1]) <= 0
    share0 = 100.0 * float(np.mean(initial))
    for name, model in ctx.models.items():
        v = np.asarray(model.value(states, horizon), dtype=float)
        k, n = int(np.sum(v <= 0)), int(np.sum(np.isfinite(v)))
        if name not in ctx.values:  # those on grid nodes have theirs from the nodes
            lo, hi = share_interval(k, n) if n else (float("nan"),) * 2
            ctx.add_metric(name, "brt_volume_pct", 100.0 * k / n if n else float("nan"), "%",
                           tau=horizon, details=canonical_json({
                               "states": n, "set": "samples", "ci95_pct": [100 * lo, 100 * hi]}))
        beyond = 100.0 * int(np.sum((v <= 0) & ~initial)) / n if n else float("nan")
        ctx.add_metric(name, "set_beyond_boundary_pct", beyond, "%", tau=horizon,
                       details=canonical_json({"states": n, "boundary_set_pct": share0}))
        if n:  # no line from values that are all non-finite
            ctx.note(f"{name}: its set at tau={horizon:g} holds {100.0 * k / n:.3g} % of the "
                     f"sampled domain, {beyond:.3g} % beyond the boundary condition's set "
                     f"({share0:.3g} % at tau=0)")


def _score_bound(ctx, reference, bound_model, others, evaluation_set, times, keys,
                 estimates) -> None:
    """Certain-error metrics against a bound, beyond the bound's own error bar."""
    from reachbench.evaluation.scoring.bounds import error_bar, score_bound

    bars = {}
    for tau in times:
        bars[tau], how = error_bar(estimates, keys, tau)
        ctx.add_metric(reference, "reference_error_bar", bars[tau], "", tau=tau,
                       details=canonical_json({"how": how, "members": list(keys)}))
    if not bars[max(times)] > 0:
        ctx.note(f"evaluation: {how}")
    states = evaluation_set.states(ctx.system)
    for name in others:
        score_bound(ctx, name, ctx.models[name], bound_model, states, times,
                    bound_model.side, bars)


def _estimates(ctx, keys, times, band_width: float) -> dict:
    """``{(key, tau): ReferenceUncertainty}`` of every checked reference (or bound member)."""
    from reachbench.evaluation.resolution.reference_error import estimate_reference_error

    return {(key, tau): estimate_reference_error(
                ctx.values.get(key) or ctx.low_values[key], ctx.reference_checks[key],
                tau=tau, band_width=band_width)
            for key in keys for tau in times}


def _reference_error(ctx, reference: str, times, estimates) -> list[dict[str, Any]]:
    """The reference's own error bar (metrics of the reference) and the solver metrics it
    cannot resolve."""
    from dataclasses import asdict

    from reachbench.evaluation.resolution.flags import below_resolution

    flags = []
    for tau in times:
        est = estimates[(reference, tau)]
        for metric, (value, unit) in est.metrics().items():
            ctx.add_metric(reference, metric, value, unit, tau=tau,
                           details=canonical_json({"method": est.method}))
        flags += [asdict(f) for f in below_resolution(ctx.rows, est)]
    final = max(times)
    ctx.note(f"reference {reference}'s own error at tau={final:g}: RMS {est.value_rms:.2g}, "
             f"band RMS {est.band_rms:.2g}, zero level RMS {est.zero_level_rms:.2g} (max "
             f"{est.zero_level_max:.2g}, order {est.zero_level_order:.2g}), BRT volume "
             f"uncertainty {est.volume_uncertainty_pct:.2g} %")
    for f in flags:
        if f["tau"] == final:
            ctx.note(f"below the reference's resolution: {f['solver']} {f['metric']} "
                     f"{f['value']:.3g} ({f['reason']})")
    return flags


def _fill_parameters(ctx) -> None:
    """The ``parameters`` column: what each solver's record says determines its numbers."""
    cache: dict[str, str] = {}
    for row in ctx.rows:
        if "parameters" in row:
            continue
        name = row["solver"]
        if name not in cache:
            record = ctx.records.get(name)
            cache[name] = canonical_json(dict(record.parameters) if record else {})
        row["parameters"] = cache[name]


STAGE = Stage("evaluation", evaluate_run, validate_options)
