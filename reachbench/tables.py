"""Tidy metric tables: reading ``metrics.csv``, keys, solver-by-solver views, Markdown.

A metric row is identified by its *key*: ``(solver, metric, tau, disturbance)``,
where ``tau`` (the time-to-go of value and BRT metrics) and ``disturbance`` (the
disturbance source of rollout metrics) are empty when they do not apply.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from .errors import UsageError

REQUIRED = ("run", "system", "solver", "metric", "value", "unit")
#: Columns that, with solver and metric, tell rows of one run apart.
SCOPE = ("tau", "disturbance")
KEY = ("solver", "metric") + SCOPE


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        if v != v:
            return "nan"
        if v == int(v) and abs(v) < 1e9:
            return str(int(v))
        return f"{v:.4g}"
    return str(v)


def markdown_table(rows: Sequence[Mapping], columns: Sequence[str],
                   headers: Sequence[str] | None = None) -> str:
    """A GitHub-flavoured Markdown table of ``rows`` restricted to ``columns``."""
    cells = [[_fmt(r.get(c, "")) for c in columns] for r in rows]
    heads = list(headers or columns)
    widths = [max([len(h)] + [len(row[i]) for row in cells]) for i, h in enumerate(heads)]
    line = lambda vals: "| " + " | ".join(v.ljust(w) for v, w in zip(vals, widths)) + " |"  # noqa: E731
    out = [line(heads), "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += [line(row) for row in cells]
    return "\n".join(out)


def metrics_frame(rows: Iterable[Mapping]):
    """A DataFrame of metric rows, columns ordered as ``metrics.csv`` writes them."""
    import pandas as pd

    rows = list(rows)
    extra = sorted({k for r in rows for k in r} - set(REQUIRED))
    return pd.DataFrame(rows, columns=list(REQUIRED) + extra)


def read_metrics(path: str | os.PathLike):
    """Read a ``metrics.csv`` (or a baseline) with the key columns normalised.

    Raises
    ------
    UsageError
        When the file is missing, unreadable or lacks a required column.
    """
    import pandas as pd

    if not os.path.isfile(path):
        raise UsageError(f"{path}: no such file")
    try:
        frame = pd.read_csv(path, dtype={"disturbance": str, "unit": str, "solver": str,
                                         "metric": str})
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: not a readable CSV ({str(exc).splitlines()[0]})") from None
    missing = [c for c in ("solver", "metric", "value") if c not in frame.columns]
    if missing:
        raise UsageError(f"{path}: missing column(s) {', '.join(missing)}")
    for col in SCOPE:
        if col not in frame.columns:
            frame[col] = ""
    frame["tau"] = [tau_text(t) for t in frame["tau"]]
    frame["disturbance"] = [_text(d) for d in frame["disturbance"]]
    frame["unit"] = [_text(u) for u in frame["unit"]] if "unit" in frame.columns else ""
    frame["value"] = pd.to_numeric(frame["value"], errors="coerce")
    return frame


def _text(v: Any) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return str(v)


def tau_text(t: Any) -> str:
    """A time-to-go as it appears in keys: ``"1"``, ``"0.5"``; empty for none."""
    if t is None or (isinstance(t, str) and not t.strip()):
        return ""
    try:
        f = float(t)
    except (TypeError, ValueError):
        return str(t)
    return "" if math.isnan(f) else f"{f:.6g}"


def row_key(row: Mapping) -> tuple[str, ...]:
    """The key of one row (see the module docstring)."""
    return (str(row["solver"]), str(row["metric"]), tau_text(row.get("tau")),
            _text(row.get("disturbance")))


def key_label(key: Sequence[str]) -> str:
    """``mse @ tau=1`` / ``rollout_violations [reference]`` for tables."""
    _, metric, tau, dist = key
    return metric + (f" @ tau={tau}" if tau else "") + (f" [{dist}]" if dist else "")


def by_solver(rows: Iterable[Mapping]) -> tuple[list[str], list[dict[str, Any]]]:
    """One line per (metric, tau, disturbance) with a column per solver (first-seen order)."""
    solvers: list[str] = []
    lines: dict[tuple, dict[str, Any]] = {}
    for r in rows:
        solver, metric, tau, dist = row_key(r)
        if solver not in solvers:
            solvers.append(solver)
        line = lines.setdefault((metric, tau, dist), {
            "metric": key_label(("", metric, tau, dist)), "unit": _text(r.get("unit"))})
        line[solver] = r["value"]
    return solvers, list(lines.values())


def summary(ctx) -> str:
    """What a run prints at the end: notes, the metric table and where it went."""
    parts = list(ctx.notes)
    if ctx.rows:
        solvers, lines = by_solver(ctx.rows)
        parts += ["", markdown_table(lines, ["metric", "unit", *solvers])]
    parts.append("")
    if ctx.manifest.get("evaluation"):
        parts.append(f"report: {ctx.request.out / 'report.html'} (and report.md)")
    parts.append(f"run folder: {ctx.request.out}")
    return "\n".join(parts)
