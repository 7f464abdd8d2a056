"""Regression baselines for ``reachbench check``: tolerances, verdicts, reading and updating.

Baseline files are CSV with one row per metric key and the columns
``solver, metric, tau, disturbance, value, unit, better, abs_tol, rel_tol``:
``better`` is ``lower``, ``higher``, ``equal`` (two-sided) or ``info`` (never
fails); a metric is *worse than allowed* when it moved in the bad direction by
more than ``max(abs_tol, rel_tol * |baseline value|)``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

from reachbench.core.errors import UsageError

BASELINE_COLUMNS = ("solver", "metric", "tau", "disturbance", "value", "unit", "better",
                    "abs_tol", "rel_tol")
#: Columns a baseline cannot do without; ``tau``, ``disturbance`` and ``unit`` read as
#: empty where absent (a metric without a time-to-go or disturbance source).
REQUIRED = ("solver", "metric", "value", "better", "abs_tol", "rel_tol")
BASELINE_FIX = "write one with --update"
DIRECTIONS = ("lower", "higher", "equal", "info")


def default_tolerance(metric: str, value: float, trained: bool) -> tuple[str, float, float]:
    """``(better, abs_tol, rel_tol)`` for a metric entering a baseline with ``--update``.

    The grid solver is deterministic: its accuracy metrics get tight tolerances. A
    trained network is not reproducible across thread counts, CPUs and library
    versions (one vs two torch threads moved the ``ci`` model's band MSE by 20 %
    and its rollout violation rate by 5 points), so its metrics may double before a
    check fails: the check catches broken training or metrics, not noise. Rollout
    counts get slack for the few states whose bang-bang inputs flip on rounding.
    """
    from reachbench.evaluation.scoring.metrics import metric_info

    info = metric_info(metric)
    better = info.better if info else "equal"
    if metric.startswith(("rollout_", "delta_", "recovered_", "conservatism")):
        if metric == "delta_verified":
            return better, 1.0 if trained else 0.0, 0.0
        if metric == "rollout_violations":
            return better, 25.0 if trained else 5.0, 0.5
        if metric.endswith("_pct"):
            return better, 10.0 if trained else 1.0, 0.5
        return better, 0.5 if trained else 0.02, 0.5
    if not trained:
        # Values agree to round-off across CPUs; a BRT volume may still flip a node whose
        # |V| is at round-off level, so volumes get a few nodes' slack (0.01 % of 31^3 is 3).
        if metric.endswith("_pct"):
            return better, 0.01, 0.0
        if metric.endswith("_fraction"):
            return better, 1e-4, 0.0
        return better, 1e-9, 1e-6
    if metric.endswith("_pct"):
        return better, 2.0, 0.5
    if metric == "iou":
        return better, 0.1, 0.0
    return better, 1e-6, 1.0


@dataclass(frozen=True)
class CheckRow:
    """One baseline metric compared with the run."""

    key: tuple[str, str, str, str]
    baseline: float
    current: float
    better: str
    allowed: float
    status: str  # "ok", "worse", "improved", "changed" (info metrics)


def _allowed(base: float, abs_tol: float, rel_tol: float) -> float:
    return max(abs_tol, rel_tol * abs(base)) if math.isfinite(base) else abs_tol


def judge(base: float, current: float, better: str, allowed: float) -> str:
    """``ok``, ``worse``, ``improved`` or ``changed`` for one metric (see the module docstring)."""
    if math.isnan(base) and math.isnan(current):
        return "ok"
    if math.isnan(base) or math.isnan(current):
        return "changed" if better == "info" else "worse"
    diff = current - base
    if abs(diff) <= allowed:
        return "ok"
    if better == "info":
        return "changed"
    if better == "equal":
        return "worse"
    bad = diff > 0 if better == "lower" else diff < 0
    return "worse" if bad else "improved"


def read_baseline(path: str | os.PathLike):
    """Read and validate a baseline CSV (see the module docstring).

    Raises
    ------
    UsageError
        When the file is not a baseline (see :func:`reachbench.reporting.tables.read_table`), or a
        row has an unknown direction or a tolerance that is not a non-negative number.
    """
    from reachbench.reporting.tables import read_metrics

    frame = read_metrics(path, REQUIRED, BASELINE_FIX)
    frame["better"] = [str(b or "").strip() for b in frame["better"]]
    for line, better in frame["better"].items():
        if better not in DIRECTIONS:
            raise UsageError(f"{path}, line {line}: better={better!r} is not one of "
                             f"{', '.join(DIRECTIONS)}")
    for col in ("abs_tol", "rel_tol"):
        # NaN fails both comparisons: an empty tolerance is refused as well.
        bad = frame.loc[~(frame[col] >= 0), col]
        if len(bad):
            got = "is empty" if math.isnan(bad.iloc[0]) else f"{bad.iloc[0]:g} is negative"
            raise UsageError(f"{path}, line {bad.index[0]}: {col} {got}; tolerances are "
                             "non-negative numbers")
    return frame


def check_run(run_frame, baseline) -> list[CheckRow]:
    """Compare every baseline metric with the run.

    Raises
    ------
    UsageError
        When the baseline names a metric key the run does not have.
    """
    from reachbench.reporting.tables import key_label, row_key

    have = {row_key(r): float(r["value"]) for r in run_frame.to_dict("records")}
    out, missing = [], []
    for r in baseline.to_dict("records"):
        key = row_key(r)
        if key not in have:
            missing.append(key)
            continue
        base = float(r["value"])
        allowed = _allowed(base, float(r["abs_tol"]), float(r["rel_tol"]))
        out.append(CheckRow(key, base, have[key], r["better"], allowed,
                            judge(base, have[key], r["better"], allowed)))
    if missing:
        names = ", ".join(f"{k[0]}/{key_label(k)}" for k in missing[:3])
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise UsageError(f"baseline names metric(s) the run does not have: {names}{more}")
    return out


def updated_baseline(run_frame, old=None, trained=None):
    """The baseline for ``run_frame``: old directions and tolerances kept, defaults for new keys.

    ``info`` metrics (timings, counts) enter only if the old baseline had them.
    ``trained`` maps a solver to whether it is a trained model (its run's solver
    record); a solver it does not know gets a trained model's loose tolerances.
    """
    import pandas as pd

    from reachbench.evaluation.scoring.metrics import metric_info
    from reachbench.reporting.tables import row_key

    keep = {}
    if old is not None:
        keep = {row_key(r): r for r in old.to_dict("records")}
    rows = []
    for r in run_frame.to_dict("records"):
        key = row_key(r)
        value = float(r["value"])
        if key in keep:
            o = keep[key]
            better, abs_tol, rel_tol = o["better"], float(o["abs_tol"]), float(o["rel_tol"])
        else:
            info = metric_info(key[1])
            if info is not None and info.better == "info":
                continue
            better, abs_tol, rel_tol = default_tolerance(key[1], value,
                                                         (trained or {}).get(key[0], True))
        rows.append({"solver": key[0], "metric": key[1], "tau": key[2], "disturbance": key[3],
                     "value": value, "unit": r.get("unit") if isinstance(r.get("unit"), str) else "",
                     "better": better, "abs_tol": abs_tol, "rel_tol": rel_tol})
    return pd.DataFrame(rows, columns=list(BASELINE_COLUMNS))
