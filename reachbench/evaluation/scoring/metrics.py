"""Value and BRT error metrics on a common grid (pure numpy functions of arrays).

Volume convention
-----------------
Every node of the uniform evaluation grid stands for one cell of equal volume
(periodic axes hold no duplicate end point, so the nodes tile the domain; on
non-periodic axes the edge nodes count as full cells, a bias of order one cell
width, the same for every solver). A volume "as a percentage of the domain" is
therefore ``100 * (number of nodes) / (total number of nodes)``. Nodes where
either array is not finite are left out of both counts.

The BRT is ``{V <= 0}``; a node is *marked safe* when ``V > 0``.

The volume split names its two sides by the problem's sense (``system.mode``): for
*avoid*, ``{V <= 0}`` is the unsafe set, and a truly unsafe node marked safe
(``false_safe_pct``) is the dangerous side; for *reach* (reach-avoid included),
``{V <= 0}`` is the set that can reach the target, and a node marked able to reach it
that cannot (``false_reach_pct``) is the dangerous side (:data:`VOLUME_SPLIT`).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


def _pair(reference, approx) -> tuple[np.ndarray, np.ndarray]:
    ref = np.asarray(reference, dtype=float)
    app = np.asarray(approx, dtype=float)
    if ref.shape != app.shape:
        raise ValueError(f"reference shape {ref.shape} differs from approx shape {app.shape}")
    return ref, app


def value_errors(reference, approx, mask=None) -> dict[str, float]:
    """Pointwise errors of ``approx`` against ``reference`` over the nodes in ``mask``.

    Parameters
    ----------
    reference, approx : array_like
        Values on the same grid (any equal shapes).
    mask : array_like of bool, optional
        Nodes to include (default: all). Nodes where either array is not finite
        are always excluded.

    Returns
    -------
    dict
        ``mse`` (mean squared error), ``mae`` (mean absolute error),
        ``max_error`` (largest absolute error) and ``count`` (nodes used). With
        no node selected the three errors are ``nan``.
    """
    ref, app = _pair(reference, approx)
    keep = np.isfinite(ref) & np.isfinite(app)
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != ref.shape:
            raise ValueError(f"mask shape {mask.shape} differs from values shape {ref.shape}")
        keep &= mask
    n = int(keep.sum())
    if n == 0:
        return {"mse": float("nan"), "mae": float("nan"), "max_error": float("nan"), "count": 0}
    err = np.abs(app[keep] - ref[keep])
    return {"mse": float(np.mean(err**2)), "mae": float(np.mean(err)),
            "max_error": float(err.max()), "count": n}


def boundary_band(reference, width: float) -> np.ndarray:
    """Nodes within ``width`` (in value units) of the reference BRT boundary: ``|V_ref| <= width``.

    The targets of the systems are signed distances, so near the zero level set
    ``|V|`` approximates the distance to the boundary and ``width`` reads as a length.
    """
    if not width >= 0:
        raise ValueError(f"band width {width!r} must be non-negative")
    ref = np.asarray(reference, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.abs(ref) <= width


#: The two sides of the volume split per sense (``system.mode``), the dangerous one first.
VOLUME_SPLIT: Mapping[str, tuple[str, str]] = {
    "avoid": ("false_safe_pct", "false_unsafe_pct"),
    "reach": ("false_reach_pct", "false_unreach_pct"),
}


def split_names(sense: str) -> tuple[str, str, str]:
    """``(dangerous, conservative, bound)``: the split's metric names for ``sense``.

    ``bound`` names the 95 % upper end of the dangerous share on sampled states.

    Raises
    ------
    ValueError
        For a sense other than ``"avoid"`` and ``"reach"``.
    """
    if sense not in VOLUME_SPLIT:
        raise ValueError(f"sense {sense!r} is not one of {', '.join(VOLUME_SPLIT)}")
    danger, conservative = VOLUME_SPLIT[sense]
    return danger, conservative, danger.replace("_pct", "_ucb95_pct")


def split_label(metric: str) -> str:
    """``false_reach_pct`` -> ``false-reach``: a side of the split in running text."""
    return metric.removesuffix("_pct").replace("_", "-")


def brt_errors(reference, approx, sense: str = "avoid") -> dict[str, float]:
    """Disagreement of the BRTs ``{approx <= 0}`` and ``{reference <= 0}``.

    Percentages are of the whole domain volume (see the module's volume convention).

    Parameters
    ----------
    reference, approx : array_like
        Values on the same nodes.
    sense : {"avoid", "reach"}
        The problem's ``system.mode``: it names the two sides of the split.

    Returns
    -------
    dict
        For avoid, ``false_safe_pct``: truly unsafe (reference ``V <= 0``) but marked
        safe (approx ``V > 0``), the dangerous error, and ``false_unsafe_pct``: the
        reverse (conservatism). For reach, ``false_reach_pct``: marked able to reach
        the target (approx ``V <= 0``) but truly unable, the dangerous error, and
        ``false_unreach_pct``: the reverse. ``volume_error_pct``: their sum, the paper's
        "BRT volume error" (the symmetric difference); ``iou``: intersection over union of the
        two BRTs (1 when both are empty); ``reference_volume_pct`` and
        ``approx_volume_pct``: the two BRT volumes; ``volume_difference_pct``:
        approx minus reference volume (negative: optimistic).
    """
    ref, app = _pair(reference, approx)
    keep = np.isfinite(ref) & np.isfinite(app)
    total = int(keep.sum())
    if total == 0:  # callers refuse such a solver first (evaluation.scoring.finite.check_finite)
        raise ValueError("no node where both value arrays are finite")
    danger, conservative, _ = split_names(sense)
    in_ref = (ref <= 0) & keep
    in_app = (app <= 0) & keep
    missed = int(np.count_nonzero(in_ref & ~in_app))  # in the reference's set only
    added = int(np.count_nonzero(in_app & ~in_ref))  # in the solver's set only
    inter = int(np.count_nonzero(in_ref & in_app))
    union = inter + missed + added
    pct = 100.0 / total
    return {
        "volume_error_pct": (missed + added) * pct,
        danger: (missed if sense == "avoid" else added) * pct,
        conservative: (added if sense == "avoid" else missed) * pct,
        "iou": inter / union if union else 1.0,
        "reference_volume_pct": int(in_ref.sum()) * pct,
        "approx_volume_pct": int(in_app.sum()) * pct,
        "volume_difference_pct": (int(in_app.sum()) - int(in_ref.sum())) * pct,
    }


@dataclass(frozen=True)
class MetricInfo:
    """What a metric measures: its unit, which direction is better, one line of help.

    ``better`` is ``"lower"``, ``"higher"``, ``"equal"`` (any change is a change),
    or ``"info"`` (timings and counts that a regression check never fails on).
    """

    unit: str
    better: str
    help: str


#: Every metric this package writes, for reports, ``compare`` and ``check``.
METRICS: Mapping[str, MetricInfo] = {
    "mse": MetricInfo("", "lower", "mean squared error of V against the reference"),
    "mae": MetricInfo("", "lower", "mean absolute error of V against the reference"),
    "max_error": MetricInfo("", "lower", "largest absolute error of V against the reference"),
    "band_mse": MetricInfo("", "lower", "MSE on the band |V_ref| <= width around the BRT boundary"),
    "band_mae": MetricInfo("", "lower", "MAE on the band around the BRT boundary"),
    "band_max_error": MetricInfo("", "lower", "largest absolute error on the band"),
    "volume_error_pct": MetricInfo(
        "%", "lower", "BRT volume error: the two sides of the split (false-safe + false-unsafe, "
                      "or false-reach + false-unreach)"),
    "false_safe_pct": MetricInfo(
        "%", "lower", "avoid: truly unsafe states marked safe (dangerous)"),
    "false_unsafe_pct": MetricInfo("%", "lower", "avoid: truly safe states marked unsafe"),
    "false_reach_pct": MetricInfo(
        "%", "lower", "reach: states marked able to reach the target that cannot (dangerous)"),
    "false_unreach_pct": MetricInfo(
        "%", "lower", "reach: states able to reach the target marked unable"),
    "iou": MetricInfo("", "higher", "intersection over union of the two BRTs"),
    "brt_volume_pct": MetricInfo("%", "equal", "the solver's BRT volume"),
    "set_beyond_boundary_pct": MetricInfo(
        "%", "info", "sampled share in the solver's set but not in the boundary condition's"),
    "nonfinite_values": MetricInfo("count", "lower", "NaN or infinite values on the evaluation set"),
    "nonfinite_pct": MetricInfo("%", "lower", "share of the solver's values that are not finite"),
    "partial_score": MetricInfo(
        "bool", "equal", "1: scored on its finite part only (--score-finite-part)"),
    "false_safe_ucb95_pct": MetricInfo(
        "%", "lower", "two-sided 95 % Clopper-Pearson upper end of a sampled false-safe share"),
    "false_reach_ucb95_pct": MetricInfo(
        "%", "lower", "two-sided 95 % Clopper-Pearson upper end of a sampled false-reach share"),
    "volume_difference_pct": MetricInfo("%", "equal", "BRT volume minus the reference's"),
    "rollout_marked_safe": MetricInfo("count", "info", "rolled-out initial states marked safe"),
    "rollout_violations": MetricInfo("count", "lower", "marked-safe rollouts that entered the target"),
    "rollout_violation_rate_pct": MetricInfo("%", "lower", "violations among marked-safe rollouts"),
    "rollout_violation_ucb_pct": MetricInfo(
        "%", "lower", "one-sided 95 % Clopper-Pearson upper bound of the violation rate"),
    "rollout_unverified": MetricInfo(
        "count", "lower", "good outcomes after leaving the reference's box with the target in reach"),
    "rollout_unverified_pct": MetricInfo("%", "lower", "unverified rollouts among the marked"),
    "rollout_steps_simulated_pct": MetricInfo(
        "%", "info", "Euler steps simulated (early stop once the target is out of reach)"),
    "rollout_obstacle_hits": MetricInfo("count", "lower", "reach-avoid rollouts that hit the obstacle"),
    "rollout_marked_reach": MetricInfo("count", "info", "rolled-out states marked able to reach"),
    "rollout_failures": MetricInfo("count", "lower", "marked rollouts that did not reach the target"),
    "rollout_failure_rate_pct": MetricInfo("%", "lower", "failures among marked rollouts"),
    "rollout_failure_ucb_pct": MetricInfo(
        "%", "lower", "one-sided 95 % Clopper-Pearson upper bound of the failure rate"),
    "recovered_reach_volume_pct": MetricInfo("%", "higher", "volume of the recovered reach set"),
    "recovered_false_reach_pct": MetricInfo(
        "%", "lower", "volume of the recovered reach set the reference says cannot reach"),
    "rollout_unverified_as_failed_ucb_pct": MetricInfo(
        "%", "lower", "95 % upper bound of the failure rate counting unverified rollouts as failed"),
    "rollout_start_in_target": MetricInfo(
        "count", "lower", "violations at t = 0: marked safe although l(x0) <= 0"),
    "rollout_left_domain_pct": MetricInfo("%", "info", "marked-safe rollouts that left the domain box"),
    "conservatism_pct": MetricInfo("%", "lower", "truly safe sampled states the solver marks unsafe"),
    "rollout_time": MetricInfo("s", "info", "wall time of the rollouts"),
    "delta_level": MetricInfo("", "lower", "recovered delta: {V > delta} has no sampled violation"),
    "delta_rounds": MetricInfo("count", "info", "scenario rounds of the delta recovery"),
    "delta_samples": MetricInfo("count", "info", "samples per scenario round (N(eps, beta))"),
    "delta_verified": MetricInfo("bool", "higher", "1 when the last round had no violation"),
    "delta_epsilon": MetricInfo("", "info", "guaranteed violation-rate bound epsilon"),
    "delta_beta": MetricInfo("", "info", "confidence parameter beta (guarantee holds w.p. 1 - beta)"),
    "recovered_safe_volume_pct": MetricInfo("%", "higher", "volume of {V > delta}"),
    "recovered_false_safe_pct": MetricInfo("%", "lower", "volume of {V > delta} truly unsafe"),
    # the reference's own error (evaluation.resolution.reference_error)
    "reference_value_rms": MetricInfo("", "lower", "estimated RMS error of the reference itself"),
    "reference_value_max": MetricInfo("", "lower", "estimated largest error of the reference"),
    "reference_band_rms": MetricInfo("", "lower", "estimated RMS error of the reference on the band"),
    "reference_band_max": MetricInfo("", "lower", "estimated largest error of the reference on the band"),
    "reference_volume_uncertainty_pct": MetricInfo(
        "%", "lower", "volume whose sign the reference cannot certify (|V| <= its error)"),
    "reference_order": MetricInfo("", "info", "convergence order used for the estimate"),
    "reference_zero_level_rms": MetricInfo(
        "", "lower", "estimated RMS error of the reference at points of its zero level"),
    "reference_zero_level_max": MetricInfo(
        "", "lower", "estimated largest error of the reference at points of its zero level"),
    "reference_zero_level_order": MetricInfo(
        "", "info", "convergence order used for the zero-level estimate"),
    # against a bound reference (evaluation.scoring.bounds)
    "bound_certain_error_pct": MetricInfo(
        "%", "lower", "states a bound proves the solver wrong on (beyond its error bar)"),
    "bound_certain_error_ucb95_pct": MetricInfo(
        "%", "lower", "two-sided 95 % Clopper-Pearson upper end of the certain-error share"),
    "bound_certain_error_of_set_pct": MetricInfo(
        "%", "lower", "certain errors as a share of the inner bound's set / the solver's set"),
    "bound_set_pct": MetricInfo("%", "equal", "volume where the bound decides (beyond its bar)"),
    "reference_error_bar": MetricInfo(
        "", "info", "a bound's own error bar: its members' largest error near the zero level"),
    # the three-way region beyond an inner bound (evaluation.studies.three_way)
    "three_way_region_pct": MetricInfo(
        "%", "info", "volume the solver marks unsafe where the inner bound is above its bar"),
    "three_way_tested": MetricInfo("count", "info", "region states rolled out"),
    "three_way_consistent_pct": MetricInfo(
        "%", "higher", "tested states forced into a failure against both control strategies"),
    "three_way_escaped_pct": MetricInfo(
        "%", "lower", "tested states some control strategy escapes from (verified)"),
    "three_way_escaped_own_pct": MetricInfo(
        "%", "lower", "tested states the solver's own controller escapes from (verified)"),
    "three_way_escaped_bound_pct": MetricInfo(
        "%", "info", "tested states the bound's controller escapes from (verified)"),
    "three_way_unverified_pct": MetricInfo(
        "%", "lower", "tested states escaped only after leaving the disturbance field's box"),
    # the safety filter (evaluation.studies.safety_filter), systems with a nominal controller
    **{f"filter_{part}_{key}_pct": MetricInfo("%", better, f"{what}: {key.replace('_', ' ')}")
       for part, what in (("nominal", "nominal controllers on feasible starts"),
                          ("filtered", "filtered, from the starts that collide unfiltered"),
                          ("filtered_all", "filtered, from every feasible start"))
       for key, better in (("collision_rate", "lower"), ("intervention_rate", "info"))
       if not (part == "nominal" and key == "intervention_rate")},
    # written by the grid runner
    "solve_time": MetricInfo("s", "info", "grid solve wall time (0 work on a cache hit)"),
    "cache_hit": MetricInfo("bool", "info", "the ground truth came from the cache"),
    "time_steps": MetricInfo("count", "info", "time steps of the grid solve"),
    "grid_points": MetricInfo("count", "info", "nodes of the grid"),
    "brt_volume_fraction": MetricInfo("fraction", "equal", "the solver's BRT volume as a fraction"),
    # written by the neural runner
    "training_time": MetricInfo("s", "info", "neural training wall time"),
    "final_loss": MetricInfo("", "lower", "training loss at the last step"),
    "training_steps": MetricInfo("count", "info", "training steps done"),
    "grid_eval_time": MetricInfo("s", "info", "time to sample the network on the run's grid"),
    "parameters": MetricInfo("count", "info", "trainable parameters of the network"),
}


def metric_info(name: str) -> MetricInfo | None:
    """The :class:`MetricInfo` of ``name`` (``None`` for a metric this package does not know)."""
    return METRICS.get(name)
