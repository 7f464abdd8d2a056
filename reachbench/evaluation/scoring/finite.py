"""Non-finite values on the evaluation set: counted for every solver, refused unless asked.

Every error metric leaves out the states where either value is not finite (see
:mod:`reachbench.evaluation.scoring.metrics`). That is right for a stray node, and wrong for a
network that is NaN on most of the domain: its "MSE" and "BRT volume error" would
come from the few states where it happens to be finite, and read as a result. So
before anything is scored, :func:`check_finite` counts the non-finite values of each
solver at the scored times (the metrics ``nonfinite_values`` and ``nonfinite_pct``)
and refuses, as a diverged computation (exit 3), to score a solver that has any --
unless the run was given ``--score-finite-part``; then the solver is scored on its
finite part and labelled partial (the metric ``partial_score`` = 1, a run note, and
the report's first lines).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from reachbench.core.errors import Diverged


def _values(ctx, name: str, evaluation_set, states, times) -> list[np.ndarray]:
    if evaluation_set.kind == "nodes" and name in ctx.values:
        return [np.asarray(ctx.values[name].at(tau)) for tau in times]
    return [np.asarray(ctx.models[name].value(states, tau), dtype=float) for tau in times]


def check_finite(ctx, evaluation_set, times, reference: str | None) -> dict[str, Any]:
    """Count non-finite values of every solver; refuse (or label) the scored ones that have any.

    Parameters
    ----------
    ctx
        The run context (``ctx.values``, ``ctx.models``, ``ctx.request.options``).
    evaluation_set
        The :class:`~reachbench.evaluation.scoring.sets.EvaluationSet` the solvers are scored on.
    times
        The scored times-to-go.
    reference
        The reference's name (its count is recorded; it is not refused here: a
        reference solve that diverges is refused by its own solver).

    Returns
    -------
    dict
        ``{solver: {"nonfinite": k, "values": n, "partial": bool}}`` (for the manifest).

    Raises
    ------
    Diverged
        A scored solver with a non-finite value and no ``--score-finite-part``, or one
        with no finite value at all.
    """
    allow = bool(ctx.request.options.get("score_finite_part"))
    states = evaluation_set.states(ctx.system) if evaluation_set.kind == "samples" else None
    counts: dict[str, Any] = {}
    for name in ctx.models:
        if evaluation_set.kind == "nodes" and name not in ctx.values:
            continue  # scored on nodes only through its grid values
        arrays = _values(ctx, name, evaluation_set, states, times)
        total = sum(a.size for a in arrays)
        bad = sum(int(np.count_nonzero(~np.isfinite(a))) for a in arrays)
        counts[name] = {"nonfinite": bad, "values": total, "partial": False}
        ctx.add_metric(name, "nonfinite_values", bad, "count")
        ctx.add_metric(name, "nonfinite_pct", 100.0 * bad / total if total else 0.0, "%")
        if not bad:
            continue
        where = (f"{name}: {bad:,} of its {total:,} values on the evaluation set "
                 f"({100.0 * bad / total:.3g} %, {evaluation_set.kind}, tau in "
                 f"{', '.join(f'{t:g}' for t in times)}) are NaN or infinite")
        if name == reference:
            ctx.note(f"{where}; those states are left out of every score against it")
            continue
        if bad == total:
            raise Diverged(f"{where}: there is nothing finite to score; check the model "
                           "(all-NaN weights?) or its --checkpoint")
        if not allow:
            raise Diverged(f"{where}; its scores would come from the rest only, so it is not "
                           "scored: fix the model, or pass --score-finite-part to score the "
                           "finite part (labelled partial)")
        counts[name]["partial"] = True
        ctx.add_metric(name, "partial_score", 1.0, "bool")
        ctx.note(f"{where}; PARTIAL: scored on its finite part only (--score-finite-part)")
    return counts
