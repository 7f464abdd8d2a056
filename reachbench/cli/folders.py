"""Commands that work on finished run folders: ``report``, ``compare`` and ``check``.

Each command adds its parser in :func:`add_parsers` and its handler to ``HANDLERS``
(which :func:`reachbench.cli.main` dispatches to).
Exit codes: 0 ok, 1 a regression check failed, 2 bad input (one line on stderr,
nothing written). The baseline format of ``check`` is described in
:mod:`reachbench.reporting.baseline`.
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any

from reachbench.reporting.baseline import check_run, read_baseline, updated_baseline
from reachbench.core.errors import UsageError

EPILOG_CHECK = """examples:
  reachbench check results/runs/ci --baseline results/baselines/air3d-ci.csv
  reachbench check results/runs/ci --baseline results/baselines/air3d-ci.csv --update

exit status: 0 every metric within its tolerance, 1 a metric is worse than allowed,
2 bad input (missing folder, unreadable baseline, a metric the run does not have).
"""


# -- writing and reading -----------------------------------------------------------------------
def check_destination(path: Path, flag: str) -> None:
    """Refuse, before any work is done, a file path that cannot be written.

    Raises
    ------
    UsageError
        When ``path`` is a directory or lies under something that is not one; the
        message names ``flag``.
    """
    if path.is_dir():
        raise UsageError(f"{flag} {path}: is a directory; give the path of a file in it")
    parent = path.parent
    while not parent.exists():  # missing folders are created when writing
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{flag} {path}: {parent} is a file, not a folder; choose another path")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{flag} {path}: folder {parent} is not writable; choose another path")


#: The header of a table ``compare --csv`` writes: how ``--overwrite`` knows the file is its own.
COMPARE_COLUMNS = ["solver", "metric", "A", "B", "B - A", "change %", "verdict"]


def check_compare_csv(path: Path, overwrite: bool) -> None:
    """``compare --csv``: the rules of ``run --out`` for one file, checked before any work.

    A new path is written; an existing file only with ``overwrite`` and only if an
    earlier ``compare`` wrote it (its first line is :data:`COMPARE_COLUMNS`); never a
    file inside a run folder or a cache, whatever the flags.

    Raises
    ------
    UsageError
        One line naming the path and the fix.
    """
    from reachbench.harness.runfolder import read_manifest
    from reachbench.harness.store import default_results_dir

    check_destination(path, "--csv")
    where = path.absolute()
    cache = (default_results_dir() / "cache").absolute()
    for folder in where.parents:
        if read_manifest(folder) is not None:
            raise UsageError(f"--csv {path}: lies inside the run folder {folder}, whose files "
                             "only `reachbench run` writes; write the table elsewhere")
        if folder == cache or (folder.name == "cache" and any(
                (folder / kind).is_dir() for kind in ("grid", "hj", "neural"))):
            raise UsageError(f"--csv {path}: lies inside the cache {folder}; write the table "
                             "elsewhere")
    if not (path.exists() or path.is_symlink()):
        return
    if path.is_symlink() or not path.is_file():
        raise UsageError(f"--csv {path}: is a link or not a plain file; choose a new file")
    try:
        with open(path, encoding="utf-8") as fh:
            ours = fh.readline().rstrip("\r\n") == ",".join(COMPARE_COLUMNS)
    except (OSError, UnicodeDecodeError):
        ours = False
    if not ours:
        raise UsageError(f"--csv {path}: exists and was not written by `reachbench compare`; "
                         "nothing was changed; choose a new file")
    if not overwrite:
        raise UsageError(f"--csv {path}: holds an earlier comparison; pass --overwrite to "
                         "replace it, or choose a new file")


def _write_csv(frame, path: Path, flag: str) -> None:
    from reachbench.core.io import atomic_open

    try:
        with atomic_open(path, "w") as fh:
            frame.to_csv(fh, index=False)  # shortest round-trip floats
    except OSError as exc:  # what check_destination cannot foresee: a full disk, a race
        raise UsageError(f"{flag} {path}: cannot write ({exc.strerror or exc}); "
                         "choose another path") from None


def _run_metrics(folder: str | os.PathLike, with_manifest: bool = False):
    """A run's metric table (and, on request, its manifest), with one-line errors."""
    from reachbench.reporting.report import load_run
    from reachbench.reporting.split import current_names, frame_sense
    from reachbench.reporting.tables import read_metrics

    _, manifest = load_run(folder)  # validates the folder (one-line errors)
    frame = read_metrics(Path(folder) / "metrics.csv")  # strictly: a run's columns
    frame = current_names(frame, frame_sense(frame, manifest))
    return (frame, manifest) if with_manifest else frame


# -- check ---------------------------------------------------------------------------------------
def _update_baseline(folder: Path, path: Path) -> int:
    from reachbench.reporting.split import current_names, frame_sense

    check_destination(path, "--baseline")
    old = read_baseline(path) if path.exists() else None
    frame, manifest = _run_metrics(folder, with_manifest=True)
    if old is not None:  # tolerances of a baseline written before issue 26 carry over
        old = current_names(old, frame_sense(frame))
    records = manifest.get("solver_records") or {}
    new = updated_baseline(frame, old,
                           {name: bool(r.get("trained", True)) for name, r in records.items()})
    if new.empty:  # it would fail every later check (see cmd_check)
        raise UsageError(f"{folder}: no metrics to put in a baseline (timings and counts enter "
                         f"only if it had them); --baseline {path} left as it was")
    _write_csv(new, path, "--baseline")
    print(f"baseline {path}: {len(new)} metrics written from {folder}")
    return 0


def cmd_check(args) -> int:
    from reachbench.reporting.split import current_names, frame_sense, split_legend
    from reachbench.reporting.tables import key_label, markdown_table

    path = Path(args.baseline)
    if args.update:
        return _update_baseline(args.run, path)
    run = _run_metrics(args.run)
    if not path.exists():
        raise UsageError(f"--baseline {path}: no such file; create it with --update")
    baseline = read_baseline(path)
    if baseline.empty:  # a gate that checks nothing must not pass
        raise UsageError(f"--baseline {path} holds no metrics; write one with --update")
    baseline = current_names(baseline, frame_sense(run))  # one written before issue 26
    rows = check_run(run, baseline)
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
        legend = split_legend(r.key[1] for r in shown)
        if legend:
            print(legend)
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
    from reachbench.evaluation.scoring.metrics import metric_info
    from reachbench.reporting.tables import key_label, row_key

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

    from reachbench.reporting.split import split_legend
    from reachbench.reporting.tables import markdown_table

    if args.csv:
        check_compare_csv(args.csv, args.overwrite)
    a, b = _run_metrics(args.run_a), _run_metrics(args.run_b)
    rows = compare_runs(a, b)
    if not args.all:
        rows = [r for r in rows if not r["informational"]]
    columns = COMPARE_COLUMNS
    if args.csv:  # before printing: a failed write prints nothing but the error
        _write_csv(pd.DataFrame(rows, columns=columns), args.csv, "--csv")
    print(f"A = {args.run_a}\nB = {args.run_b}\n")
    print(markdown_table(rows, columns))
    legend = split_legend(r["metric"].split(" ", 1)[0] for r in rows)
    if legend:
        print(legend)
    if args.csv:
        print(f"\nwritten to {args.csv}")
    return 0


# -- report --------------------------------------------------------------------------------------
def cmd_report(args) -> int:
    import logging

    from reachbench.reporting.report import load_run, missing_figures, rebuild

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
    p.add_argument("--csv", type=Path, default=None,
                   help="also write the table to this CSV file: a new path (never one inside a "
                        "run folder or the cache)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace --csv if an earlier `reachbench compare` wrote it (nothing "
                        "else is ever replaced)")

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
