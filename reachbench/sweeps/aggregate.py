"""A sweep's numbers: the tidy ``sweep.csv`` and the summary over replicates.

``sweep.csv`` holds one row per cell and metric: the cell's name, its parameter
values as columns, then the run's own key columns (solver, metric, tau, disturbance),
value and unit, read from each finished cell's ``metrics.csv``. The summary keeps the
spec's metrics for the scored solvers (every solver but the reference) at the last
time-to-go a metric has (tau = T) and, for rollout metrics, the reference's
disturbance; it groups the rows by solver and the swept parameters other than seeds,
and gives n, mean, std (n - 1), min and max over the seeds of each group.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from reachbench.sweeps.spec import SweepSpec

#: Columns of sweep.csv after the cell's parameters.
METRIC_COLUMNS = ("solver", "metric", "tau", "disturbance", "value", "unit")
SUMMARY_STATS = ("n", "mean", "std", "min", "max")


def tidy(spec: SweepSpec, folders: Mapping[str, Path]):
    """The tidy frame of the cells in ``folders`` (cell name -> finished run folder)."""
    import pandas as pd

    from reachbench.reporting.tables import read_metrics

    values = {c.name: c.values for c in spec.cells()}
    frames = []
    for name, folder in folders.items():
        frame = read_metrics(Path(folder) / "metrics.csv")
        frame = frame[[c for c in METRIC_COLUMNS if c in frame.columns]].copy()
        frame.insert(0, "cell", name)
        for i, (param, value) in enumerate(values[name].items()):
            frame.insert(1 + i, param, value)
        frames.append(frame)
    columns = ["cell", *spec.parameters, *METRIC_COLUMNS]
    if not frames:
        return pd.DataFrame(columns=columns)
    return pd.concat(frames, ignore_index=True)[columns]


def reference_of(folder: Path) -> str | None:
    """The name of the reference a cell was scored against (from its manifest)."""
    import json

    manifest = json.loads((Path(folder) / "manifest.json").read_text(encoding="utf-8"))
    ref = manifest.get("reference") or {}
    return ref.get("name") if isinstance(ref, dict) else None


def selected(frame, spec: SweepSpec, reference: str | None):
    """The rows the summary and figures use (see the module docstring), one per cell and metric."""
    import pandas as pd

    rows = frame[frame["metric"].isin(spec.metrics)]
    if reference is not None:
        rows = rows[rows["solver"] != reference]
    keep = []
    for (_solver, _metric), part in rows.groupby(["solver", "metric"], sort=False):
        taus = [t for t in part["tau"].unique() if t != ""]
        if taus:
            part = part[part["tau"] == max(taus, key=float)]
        dists = list(part["disturbance"].unique())
        if len(dists) > 1:
            part = part[part["disturbance"] == ("reference" if "reference" in dists
                                                else sorted(dists)[0])]
        keep.append(part)
    return pd.concat(keep, ignore_index=True) if keep else rows.iloc[0:0]


def summary(rows, spec: SweepSpec) -> list[dict[str, Any]]:
    """One record per (metric, solver, group): the statistics of :data:`SUMMARY_STATS`.

    ``rows`` is :func:`selected`'s frame. Each record also holds ``vs_best``: its mean
    over the best group's mean for that metric and solver (lower is better, except for
    metrics that are better higher, where the ratio is best / mean).
    """
    from reachbench.evaluation.scoring.metrics import metric_info

    groups = list(spec.groups)
    out = []
    for metric in spec.metrics:
        part = rows[rows["metric"] == metric]
        for solver, by_solver in part.groupby("solver", sort=False):
            records = []
            keys = by_solver.groupby(groups, sort=False) if groups else [((), by_solver)]
            for key, g in keys:
                key = key if isinstance(key, tuple) else (key,)
                v = [float(x) for x in g["value"] if not math.isnan(float(x))]
                rec = {"metric": metric, "solver": solver, **dict(zip(groups, key)),
                       "tau": g["tau"].iloc[0], "disturbance": g["disturbance"].iloc[0],
                       "n": len(v), "mean": _stat(v, "mean"), "std": _stat(v, "std"),
                       "min": min(v) if v else math.nan, "max": max(v) if v else math.nan,
                       "unit": g["unit"].iloc[0]}
                records.append(rec)
            info = metric_info(metric)
            _ratios(records, higher=bool(info and info.better == "higher"))
            out += records
    return out


def _stat(v: Sequence[float], what: str) -> float:
    if not v:
        return math.nan
    mean = sum(v) / len(v)
    if what == "mean":
        return mean
    return math.sqrt(sum((x - mean) ** 2 for x in v) / (len(v) - 1)) if len(v) > 1 else math.nan


def _ratios(records: list[dict[str, Any]], higher: bool) -> None:
    means = [r["mean"] for r in records if math.isfinite(r["mean"])]
    best = (max(means) if higher else min(means)) if means else math.nan
    for r in records:
        if not math.isfinite(r["mean"]) or not math.isfinite(best):
            r["vs_best"] = math.nan
        elif higher:
            r["vs_best"] = best / r["mean"] if r["mean"] else math.inf
        else:
            r["vs_best"] = r["mean"] / best if best else (1.0 if r["mean"] == 0 else math.inf)


def write_tables(folder: Path, frame, records: list[dict[str, Any]], spec: SweepSpec) -> list[str]:
    """Write ``sweep.csv`` and ``summary.csv`` atomically; their names."""
    import pandas as pd

    from reachbench.core.io import atomic_open

    columns = ["metric", "solver", *spec.groups, "tau", "disturbance", *SUMMARY_STATS,
               "vs_best", "unit"]
    for name, table in (("sweep.csv", frame), ("summary.csv", pd.DataFrame(records, columns=columns))):
        with atomic_open(folder / name, "w") as fh:
            table.to_csv(fh, index=False)
    return ["sweep.csv", "summary.csv"]
