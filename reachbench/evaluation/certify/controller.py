"""Rollout verification of one solver's controller and its delta-level recovery.

Protocol in :mod:`reachbench.evaluation.rollouts.simulation`, outcomes per problem type in
:mod:`reachbench.evaluation.rollouts.outcomes`, statistics in
:mod:`reachbench.evaluation.certify.statistics`. The metric names say what they count:
violations of states marked safe for avoid problems, failures to reach the target
(BRAT: or reaching the obstacle first) of states marked as able to reach it for
reach problems.

No verdict rests on extrapolated values: an *unverified* rollout (a good outcome
reached after leaving the disturbance field's box while its outcome was open) is
counted apart: the rate, its bound and the delta level count the failures seen, and
``rollout_unverified_as_failed_ucb_pct`` the bound with every unverified rollout
counted as a failure. A grid reference's field is nested in a solve on a box
``--rollout-box`` times as wide (2 by default), which leaves about no rollout
unverified (Air3D: 30 % left the domain, none the wider box).

One module over 300 lines: drawing, rolling out, recovering the level and recording the
rollouts of one solver are one sequence of steps over the same state.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict
from typing import Any

import numpy as np

from reachbench.core.hashing import canonical_json
from reachbench.evaluation.rollouts.outcomes import TERMS
from reachbench.evaluation.rollouts.query import query_mode, queried
from reachbench.evaluation.settings import EvaluationSettings

__all__ = ["verify_solver"]


def verify_solver(ctx, name: str, disturbance: str, settings: EvaluationSettings,
                  horizon: float) -> dict[str, Any]:
    """Roll out ``name``'s controller; add failure, conservatism and delta-level metrics.

    The problem type is the run's ``problem`` option (default the system's). With
    ``--scheduler`` or ``--rollout-workers`` the rollouts are split over dask workers
    (:mod:`reachbench.evaluation.distributed.pool`): the same outcomes and verdict.
    Returns the summary stored in the manifest (``evaluation.rollouts``).
    """
    from reachbench.evaluation.distributed.pool import pool_from_options

    pool = pool_from_options(ctx.request.options)
    try:
        return _verify(ctx, name, disturbance, settings, horizon, pool)
    finally:
        if pool is not None:
            pool.close()


def _verify(ctx, name, disturbance, settings, horizon, pool) -> dict[str, Any]:
    from reachbench.evaluation.rollouts.outcomes import problem_sense
    from reachbench.evaluation.rollouts.sampling import marked, sample_marked, sample_uniform
    from reachbench.evaluation.rollouts.simulation import simulate, step_count
    from reachbench.evaluation.certify.statistics import clopper_pearson_upper

    system, model = ctx.system, ctx.models[name]
    problem, sense = problem_sense(system, ctx.request.options.get("problem"))
    terms = TERMS[sense]
    reference = ctx.request.reference
    ref_model = ctx.models.get(reference) if reference else None
    if disturbance == "own" or ref_model is None:
        field = model
    else:  # the reference, nested in a wider solve where there is one (--rollout-box)
        field = ctx.rollout_fields.get(reference, ref_model)
    # --query: a foreign model is asked about the state itself (raw), as its own code
    # asks it; the project's own solvers about the recentred state of a game invariant
    # under moving every vehicle (collision9d), so that vehicles leaving the box together
    # do not leave the fields (the marked states are the model's own values either way).
    query = query_mode(ctx.request.options, name)
    if isinstance(getattr(ctx, "manifest", None), dict):  # a stage's context (tests: stand-ins)
        ctx.manifest.setdefault("rollout_queries", {})[name] = query
    same = field is model
    steer = queried(system, model, query)
    field = steer if same else queried(system, field, query)
    rng = np.random.default_rng(settings.seed)
    n = int(settings.samples or settings.scenario_size)
    started = time.perf_counter()
    given = settings.states is not None
    if given:  # the user's own states: no draw, those the model marks are rolled out
        from reachbench.core.state_file import read_states

        drawn = read_states(settings.states, system)
        v_all = np.asarray(model.value(drawn, horizon), dtype=float)
        keep = marked(v_all, 0.0, sense)
        x0, v0 = drawn[keep], v_all[keep]
    elif settings.sampling == "safe":
        x0, v0, drawn = sample_marked(system, model, n, horizon, rng, sense=sense)
    else:
        drawn = sample_uniform(system, n, rng)
        v_all = np.asarray(model.value(drawn, horizon), dtype=float)
        keep = marked(v_all, 0.0, sense)
        x0, v0 = drawn[keep], v_all[keep]

    def run(states, record=(), early_stop=True):
        if pool is not None and not len(record):  # a few recorded examples stay here
            return pool.simulate(system, states, steer, field, horizon=horizon, dt=settings.dt,
                                 problem=problem, early_stop=early_stop,
                                 progress=ctx.request.progress)
        return simulate(system, states, steer, field, horizon=horizon, dt=settings.dt,
                        record=record, progress=ctx.request.progress, problem=problem,
                        early_stop=early_stop)

    def bad(result):
        # Failures only. Unverified rollouts (outside the reference's box while the target
        # was in reach) are reported beside them, and the conservative bound below counts
        # them as failures; counting them in the delta-level too would leave Air3D's default
        # box (where ~30 % of the rollouts leave it) with no verdict at all. The fix is a
        # reference on a larger box, not a weaker count (see the README).
        return result.failed

    result = run(x0)
    elapsed = time.perf_counter() - started
    k, u, m = result.failures, result.unverified_count, result.n
    scope = {"disturbance": disturbance}
    sample = "given" if given else "drawn"
    details = canonical_json({"dt": settings.dt, "integrator": "euler",
                              "sampling": "given" if given else settings.sampling,
                              "seed": settings.seed, "drawn": int(drawn.shape[0]),
                              "horizon": horizon, "problem": problem, "query": query,
                              "sample": sample})
    ucb = clopper_pearson_upper(k, m) if m else float("nan")
    ucb_all = clopper_pearson_upper(k + u, m) if m else float("nan")

    def pct(count):
        return 100.0 * count / m if m else float("nan")

    ctx.add_metric(name, terms["marked"], m, "count", **scope, details=details)
    ctx.add_metric(name, terms["failures"], k, "count", **scope, details=details)
    ctx.add_metric(name, terms["rate"], pct(k), "%", **scope, details=details)
    ctx.add_metric(name, terms["ucb"], 100.0 * ucb, "%", **scope,
                   details=canonical_json({"confidence": 0.95, "method": "clopper-pearson one-sided",
                                  "counts": "failures", "sample": sample}))
    ctx.add_metric(name, "rollout_unverified_as_failed_ucb_pct", 100.0 * ucb_all, "%", **scope,
                   details=canonical_json({"confidence": 0.95, "method": "clopper-pearson one-sided",
                                  "counts": "failures + unverified", "sample": sample}))
    ctx.add_metric(name, "rollout_unverified", u, "count", **scope,
                   details=canonical_json({"meaning": "good outcome after leaving the disturbance "
                                             "field's box while the target was within reach"}))
    ctx.add_metric(name, "rollout_unverified_pct", pct(u), "%", **scope)
    if sense == "avoid":
        ctx.add_metric(name, "rollout_start_in_target", int(np.sum(result.target_time == 0.0)),
                       "count", **scope)
    if problem == "brat":
        ctx.add_metric(name, "rollout_obstacle_hits",
                       int(np.sum(~np.isnan(result.obstacle_time))), "count", **scope)
    ctx.add_metric(name, "rollout_left_domain_pct", pct(int(result.left_domain.sum())), "%",
                   **scope, details=canonical_json({"steps": "until the outcome was decided"}))
    ctx.add_metric(name, "rollout_steps_simulated_pct",
                   pct(float(result.steps_simulated.sum()) / step_count(horizon, settings.dt)), "%",
                   **scope, details=canonical_json({"early_stop": "target rate bound",
                                           "rate_bound": system.target_rate_bound()}))
    ctx.add_metric(name, "rollout_time", elapsed, "s", **scope)
    # A bound proves one side only: its "V > 0" is no proof of safety, so no conservatism.
    exact = getattr(ctx.request, "reference_plan", None) is None or \
        ctx.request.reference_plan.kind != "bounds"
    if ref_model is not None and name != reference and disturbance == "reference" and exact \
            and not given:  # conservatism is a share of the domain: a uniform draw only
        cons = _conservatism(model, ref_model, drawn, horizon, sense)
        truth = "reference V > 0" if sense == "avoid" else "reference V <= 0"
        ctx.add_metric(name, "conservatism_pct", cons, "%", **scope,
                       details=canonical_json({"drawn": int(drawn.shape[0]), "truth": truth}))
    ctx.note(f"{name} rollouts (disturbance from {_field_name(disturbance, name, reference)}): "
             f"{k} of {m} states {terms['claim']} {terms['fail']} ({100.0 * k / max(m, 1):.3g} %), "
             f"{u} unverified (left the reference's box in reach of the target); 95 % upper "
             f"bound {100 * ucb:.3g} %, {100 * ucb_all:.3g} % counting the unverified as "
             f"failures, {elapsed:.1f} s; queried {query}")
    summary = {"problem": problem, "sense": sense, "marked": m, "failures": k, "unverified": u,
               "dt": settings.dt, "time_s": elapsed, "query": query, "sample": sample}
    _save_rollouts(ctx, name, disturbance, result, v0)
    _record_examples(ctx, name, disturbance, result, v0, run, settings)
    if given:
        from reachbench.evaluation.rollouts.given import write_outcomes

        summary["states_file"] = write_outcomes(ctx.staging, name, disturbance, drawn, v_all,
                                                keep, result)
        ctx.note(f"{name} rollouts: the {int(drawn.shape[0])} states of {settings.states} were "
                 f"given, not drawn: the {TERMS[sense]['ucb']} bound holds for them, not for a "
                 f"uniform sample of the domain; each state's outcome is in "
                 f"{summary['states_file']}")
        if settings.rounds > 0:
            ctx.note(f"{name} delta-level recovery skipped: it draws its own samples beyond "
                     "each level, and --rollout-states gives the sample")
            summary["delta"] = {"skipped": "given states (--rollout-states)"}
    elif settings.rounds > 0 and settings.delta_method == "one-pass":
        from reachbench.evaluation.certify.protocols import one_pass

        # a uniform rollout sample is the one pass's own sample: not drawn twice
        reuse = (drawn, v_all, keep, bad(result)) if settings.sampling == "uniform" else None
        summary["delta"] = one_pass(ctx, name, lambda states: bad(run(states)), settings,
                                    horizon, scope, sense, reuse)
    elif settings.rounds > 0:
        first = (x0, v0, bad(result)) if m >= settings.scenario_size else None

        def sample(delta, count, gen):
            return sample_marked(system, model, count, horizon, gen, level=delta, sense=sense)[:2]

        rec = _recover(sample, lambda s: bad(run(s)), settings, first, sense)
        _add_delta_metrics(ctx, name, rec, scope, horizon, sense)
        summary["delta"] = {"delta": rec.delta, "verified": rec.verified,
                            "rounds": [_finite(asdict(r)) for r in rec.rounds]}
        if settings.verification == "icra2023":
            from reachbench.evaluation.certify.protocols import icra_volumes

            summary["icra2023"] = icra_volumes(ctx, name, model, rec.delta, rec.verified,
                                               lambda states: bad(run(states)), settings,
                                               horizon, scope, sense)
    return summary


def _recover(sample, verify, settings, first, sense):
    """:func:`~reachbench.evaluation.certify.statistics.recover_delta`, ending *not verified* (rather
    than with an error) once too few states are claimed beyond the level to draw a round.

    That happens when a round's failures (unverified rollouts among them) sit at the
    solver's most confident values: nothing it claims is left to verify.
    """
    from reachbench.evaluation.certify.statistics import DeltaRecovery, RecoveryRound, recover_delta

    done, last = [], {}  # (delta, values, failed) of every round rolled out
    if first is not None:
        done.append((0.0, first[1], np.asarray(first[2], dtype=bool)))

    def sample_(delta, n, rng):
        try:
            states, values = sample(delta, n, rng)
        except RuntimeError as exc:
            raise _Exhausted(delta) from exc
        last.update(delta=delta, values=values)
        return states, values

    def verify_(states):
        failed = np.asarray(verify(states), dtype=bool)
        done.append((last["delta"], last["values"], failed))
        return failed

    try:
        return recover_delta(sample_, verify_, epsilon=settings.epsilon, beta=settings.beta,
                             max_rounds=settings.rounds, seed=settings.seed + 1, first=first,
                             sense=sense)
    except _Exhausted as stop:
        # every round before had failures, else recover_delta would have returned
        pick = np.max if sense == "avoid" else np.min
        rounds = tuple(RecoveryRound(float(d), len(v), int(f.sum()), float(pick(v[f])))
                       for d, v, f in done)
        return DeltaRecovery(stop.delta, False, settings.epsilon, settings.beta,
                             settings.scenario_size, rounds)


class _Exhausted(RuntimeError):
    """Raised through :func:`recover_delta` when no round can be drawn beyond ``delta``."""

    def __init__(self, delta: float) -> None:
        super().__init__(f"too few states claimed beyond delta={delta:g} for a round")
        self.delta = delta


def _field_name(disturbance: str, name: str, reference: str | None) -> str:
    return f"{name} itself" if disturbance == "own" else f"the reference ({reference})"


def _conservatism(model, ref_model, drawn, horizon, sense="avoid") -> float:
    """Percentage of uniformly drawn states the reference marks (safe, or able to reach)
    that the solver does not mark."""
    from reachbench.evaluation.rollouts.sampling import marked

    v_ref = np.asarray(ref_model.value(drawn, horizon), dtype=float)
    v_sol = np.asarray(model.value(drawn, horizon), dtype=float)
    truth = marked(v_ref, 0.0, sense) & np.isfinite(v_sol)
    if not truth.any():
        return float("nan")
    return 100.0 * float(np.mean(~marked(v_sol[truth], 0.0, sense)))


def _add_delta_metrics(ctx, name, rec, scope, horizon, sense="avoid") -> None:
    from reachbench.evaluation.rollouts.sampling import marked

    terms = TERMS[sense]
    reference = ctx.request.reference
    vf, ref = ctx.values.get(name), ctx.values.get(reference) if reference else None
    rounds = canonical_json([_finite(asdict(r)) for r in rec.rounds])
    ctx.add_metric(name, "delta_level", rec.delta, "", **scope, details=rounds)
    ctx.add_metric(name, "delta_verified", float(rec.verified), "bool", **scope)
    ctx.add_metric(name, "delta_rounds", len(rec.rounds), "count", **scope)
    ctx.add_metric(name, "delta_samples", rec.samples, "count", **scope)
    ctx.add_metric(name, "delta_epsilon", rec.epsilon, "", **scope)
    ctx.add_metric(name, "delta_beta", rec.beta, "", **scope)
    if vf is not None:
        claimed = marked(vf.at(horizon), rec.delta, sense)
        ctx.add_metric(name, terms["volume"], 100.0 * float(claimed.mean()), "%", **scope)
        if ref is not None and ref.grid.shape == vf.grid.shape:
            wrong = claimed & ~marked(ref.at(horizon), 0.0, sense)
            ctx.add_metric(name, terms["false"], 100.0 * float(wrong.mean()), "%", **scope)
    claim = "{" + terms["set"].format(rec.delta) + "}"
    verdict = (f"with confidence 1 - {rec.beta:g}, at most {100 * rec.epsilon:.3g} % of "
               f"{claim} is {terms['bad']}" if rec.verified else
               f"not verified after {len(rec.rounds)} rounds (delta {rec.delta:.4g})")
    ctx.note(f"{name} delta-level recovery: {verdict}")


def _save_rollouts(ctx, name, disturbance, result, values) -> None:
    """The per-rollout outcomes; ``violated`` and ``first_violation`` keep their avoid
    names for the figures and mean :attr:`failed` and its event time for every problem."""
    from reachbench.core.io import atomic_open

    path = ctx.staging / "rollouts" / f"{name}-{disturbance}.npz"
    with atomic_open(path) as fh:
        np.savez_compressed(fh, x0=result.x0, value=values, min_target=result.min_target,
                            violated=result.failed, failed=result.failed,
                            unverified=result.unverified, first_violation=result.first_violation,
                            target_time=result.target_time, obstacle_time=result.obstacle_time,
                            left_domain=result.left_domain, steps=result.steps_simulated,
                            dt=result.dt, horizon=result.horizon, problem=result.problem,
                            sense=result.sense)


def _record_examples(ctx, name, disturbance, result, values, run, settings) -> None:
    """Re-simulate a few trajectories in full for the figure: failures first, then the
    marked states closest to the boundary, then random ones."""
    from reachbench.core.io import atomic_open

    if settings.record <= 0 or result.n == 0:
        return
    want = settings.record
    viol = np.flatnonzero(result.failed)[: want // 2].tolist()
    taken = set(viol)
    closest = np.argsort(values if result.sense == "avoid" else -np.asarray(values))
    near = [int(i) for i in closest if int(i) not in taken][: want // 4]
    rest = np.random.default_rng(settings.seed + 2).permutation(result.n).tolist()
    chosen = list(dict.fromkeys([*viol, *near, *rest]))[:want]
    again = run(result.x0[chosen], record=range(len(chosen)), early_stop=False)
    path = ctx.staging / "rollouts" / f"{name}-{disturbance}-examples.npz"
    with atomic_open(path) as fh:
        np.savez_compressed(fh, index=np.asarray(chosen), trajectories=again.trajectories,
                            violated=again.failed, unverified=again.unverified, x0=again.x0,
                            dt=again.dt)


def _finite(d: dict[str, Any]) -> dict[str, Any]:
    """``nan`` -> ``None`` so that the JSON stays standard."""
    return {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in d.items()}
