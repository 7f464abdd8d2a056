"""Commands that work on finished run folders: ``report``, ``compare`` and ``check``.

Each command adds its parser in :func:`add_parsers` and its handler to ``HANDLERS``.
Exit codes: 0 ok, 1 a regression check failed, 2 bad input (one line on stderr).

Baseline files (``check``) are CSV with one row per metric key and the columns
``solver, metric, tau, disturbance, value, unit, better, abs_tol, rel_tol``:
``better`` is ``lower``, ``higher``, ``equal`` (two-sided) or ``info`` (never
fails); a metric is *worse than allowed* when it moved in the bad direction by
more than ``max(abs_tol, rel_tol * |baseline value|)``.
"""

from __future__ import annotations

import argparse
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import UsageError

BASELINE_COLUMNS = ("solver", "metric", "tau", "disturbance", "value", "unit", "better",
                    "abs_tol", "rel_tol")
DIRECTIONS = ("lower", "higher", "equal", "info")

EPILOG_CHECK = """examples:
  reachbench check results/runs/ci --baseline results/baselines/air3d-ci.csv
  reachbench check results/runs/ci --baseline results/baselines/air3d-ci.csv --update

exit status: 0 every metric within its tolerance, 1 a metric is worse than allowed,
2 bad input (missing folder, unreadable baseline, a metric the run does not have).
"""


# -- regression checks -------------------------------------------------------------------------
def default_tolerance(solver: str, metric: str, value: float) -> tuple[str, float, float]:
    """``(better, abs_tol, rel_tol)`` for a metric entering a baseline with ``--update``.

    The grid solver is deterministic: its accuracy metrics get tight tolerances. A
    trained network is not reproducible across thread counts, CPUs and library
    versions (one vs two torch threads moved the ``ci`` model's band MSE by 20 %
    and its rollout violation rate by 5 points), so its metrics may double before a
    check fails: the check catches broken training or metrics, not noise. Rollout
    counts get slack for the few states whose bang-bang inputs flip on rounding.
    """
    from .metrics import metric_info

    info = metric_info(metric)
    better = info.better if info else "equal"
    trained = solver != "grid"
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
    """Read and validate a baseline CSV (see the module docstring)."""
    import pandas as pd

    from .tables import read_metrics

    frame = read_metrics(path)
    for col in ("better", "abs_tol", "rel_tol"):
        if col not in frame.columns:
            raise UsageError(f"{path}: baseline lacks column {col!r}; write one with --update")
    frame["better"] = [str(b).strip() for b in frame["better"]]
    bad = sorted(set(frame["better"]) - set(DIRECTIONS))
    if bad:
        raise UsageError(f"{path}: better={bad[0]!r} is not one of {', '.join(DIRECTIONS)}")
    for col in ("abs_tol", "rel_tol"):
        frame[col] = pd.to_numeric(frame[col], errors="coerce")
        if frame[col].isna().any() or (frame[col] < 0).any():
            raise UsageError(f"{path}: {col} must be a non-negative number in every row")
    return frame


def check_run(run_frame, baseline) -> list[CheckRow]:
    """Compare every baseline metric with the run.

    Raises
    ------
    UsageError
        When the baseline names a metric key the run does not have.
    """
    from .tables import key_label, row_key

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


def updated_baseline(run_frame, old=None):
    """The baseline for ``run_frame``: old directions and tolerances kept, defaults for new keys.

    ``info`` metrics (timings, counts) enter only if the old baseline had them.
    """
    import pandas as pd

    from .metrics import metric_info
    from .tables import row_key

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
            better, abs_tol, rel_tol = default_tolerance(key[0], key[1], value)
        rows.append({"solver": key[0], "metric": key[1], "tau": key[2], "disturbance": key[3],
                     "value": value, "unit": r.get("unit") if isinstance(r.get("unit"), str) else "",
                     "better": better, "abs_tol": abs_tol, "rel_tol": rel_tol})
    return pd.DataFrame(rows, columns=list(BASELINE_COLUMNS))


def _write_csv(frame, path: str | os.PathLike) -> None:
    from .io import atomic_open

    with atomic_open(path, "w") as fh:
        frame.to_csv(fh, index=False)  # shortest round-trip floats


def _run_metrics(folder: str | os.PathLike):
    from .report import load_run
    from .tables import read_metrics

    load_run(folder)  # validates the folder (one-line errors)
    return read_metrics(Path(folder) / "metrics.csv")


def cmd_check(args) -> int:
    from .tables import key_label, markdown_table

    run = _run_metrics(args.run)
    path = Path(args.baseline)
    if args.update:
        old = read_baseline(path) if path.exists() else None
        new = updated_baseline(run, old)
        _write_csv(new, path)
        print(f"baseline {path}: {len(new)} metrics written from {args.run}")
        return 0
    if not path.is_file():
        raise UsageError(f"--baseline {path}: no such file; create it with --update")
    rows = check_run(run, read_baseline(path))
    moved = [r for r in rows if r.current != r.baseline
             and not (math.isnan(r.current) and math.isnan(r.baseline))]
    shown = moved if not args.all else rows
    if shown:
        lines = [{"metric": f"{r.key[0]}/{key_label(r.key)}", "baseline": r.baseline,
                  "current": r.current, "change": r.current - r.baseline,
                  "allowed": r.allowed, "better": r.better, "status": r.status.upper()
                  if r.status == "worse" else r.status} for r in shown]
        print(markdown_table(lines, ["metric", "baseline", "current", "change", "allowed",
                                     "better", "status"]))
    worse = [r for r in rows if r.status == "worse"]
    improved = [r for r in rows if r.status == "improved"]
    print(f"{len(rows)} metrics checked against {path}: {len(worse)} worse than allowed, "
          f"{len(improved)} improved beyond tolerance, {len(moved)} moved at all")
    if improved and not worse:
        print("(improvements: consider `--update` to tighten the baseline)")
    return 1 if worse else 0


# -- compare -------------------------------------------------------------------------------------
def compare_runs(a, b) -> list[dict[str, Any]]:
    """Side-by-side rows of two metric frames (outer join on the metric key)."""
    from .metrics import metric_info
    from .tables import key_label, row_key

    va = {row_key(r): (float(r["value"]), r.get("unit")) for r in a.to_dict("records")}
    vb = {row_key(r): (float(r["value"]), r.get("unit")) for r in b.to_dict("records")}
    keys = list(dict.fromkeys([*va, *vb]))
    out = []
    for k in keys:
        x = va.get(k, (math.nan, ""))[0]
        y = vb.get(k, (math.nan, ""))[0]
        info = metric_info(k[1])
        verdict = ""
        if k not in va or k not in vb:
            verdict = "only in " + ("B" if k not in va else "A")
        elif info and info.better in ("lower", "higher") and x != y and not (
                math.isnan(x) or math.isnan(y)):
            verdict = "B better" if (y < x) == (info.better == "lower") else "B worse"
        rel = (y - x) / abs(x) * 100 if x and math.isfinite(x) and math.isfinite(y) else math.nan
        out.append({"solver": k[0], "metric": key_label(k), "A": x, "B": y, "B - A": y - x,
                    "change %": rel, "verdict": verdict,
                    "informational": bool(info and info.better == "info")})
    return out


def cmd_compare(args) -> int:
    import pandas as pd

    from .tables import markdown_table

    a, b = _run_metrics(args.run_a), _run_metrics(args.run_b)
    rows = compare_runs(a, b)
    if not args.all:
        rows = [r for r in rows if not r["informational"]]
    print(f"A = {args.run_a}\nB = {args.run_b}\n")
    print(markdown_table(rows, ["solver", "metric", "A", "B", "B - A", "change %", "verdict"]))
    if args.csv:
        _write_csv(pd.DataFrame(rows).drop(columns="informational"), args.csv)
        print(f"\nwritten to {args.csv}")
    return 0


# -- report --------------------------------------------------------------------------------------
def cmd_report(args) -> int:
    import logging

    from .report import load_run, missing_figures, rebuild

    _, manifest = load_run(args.run)
    gone = missing_figures(args.run, manifest)
    if gone:
        logging.getLogger(__name__).warning("figures missing from %s (left out of the report): %s",
                                            args.run, ", ".join(gone))
    md, page = rebuild(args.run)
    print(f"report: {page}\n        {md}")
    return 0


# -- parsers -----------------------------------------------------------------------------------------
def add_parsers(sub) -> None:
    """Register the run-folder commands on the ``reachbench`` sub-parser."""
    p = sub.add_parser(
        "report", help="rebuild report.md and report.html of a run folder",
        description="Rebuild report.md and the self-contained report.html of a finished run "
                    "folder from its metrics.csv, manifest.json and figures (nothing is recomputed).",
        epilog="example:\n  reachbench report results/runs/air3d-20261214-120000",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, help="run folder written by `reachbench run`")

    p = sub.add_parser(
        "compare", help="tabulate the metrics of two run folders side by side",
        description="Print the metrics of two runs side by side (A, B, B - A, relative change, "
                    "and whether B is better for metrics with a direction).",
        epilog="example:\n  reachbench compare results/runs/air3d-a results/runs/air3d-b",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_a", type=Path, metavar="DIR_A", help="first run folder (A)")
    p.add_argument("run_b", type=Path, metavar="DIR_B", help="second run folder (B)")
    p.add_argument("--all", action="store_true",
                   help="include timings and counts (informational metrics). Default: off")
    p.add_argument("--csv", type=Path, default=None, help="also write the table to this CSV file")

    p = sub.add_parser(
        "check", help="regression-check a run folder against a baseline CSV",
        description="Compare each metric of a run with the value and tolerance stored in a "
                    "baseline file; exit 1 when a metric is worse than allowed.",
        epilog=EPILOG_CHECK, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run", type=Path, metavar="DIR", help="run folder written by `reachbench run`")
    p.add_argument("--baseline", type=Path, required=True, metavar="CSV",
                   help="baseline file, e.g. results/baselines/air3d-ci.csv")
    p.add_argument("--update", action="store_true",
                   help="rewrite the baseline from this run (keeps existing tolerances)")
    p.add_argument("--all", action="store_true",
                   help="list every checked metric, not only those that moved. Default: off")


HANDLERS: dict = {"report": cmd_report, "compare": cmd_compare, "check": cmd_check}
