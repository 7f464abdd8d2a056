"""``reachbench sweep SPEC.toml``: the command line of a sweep.

Order of work: dask present, the spec and every cell checked (one line, exit 2,
nothing written), the sweep folder claimed (``sweep.json``), the shared solves, the
cells, then the tables, figures and report. Exit 0 when every cell finished, 1 when
some failed (each is recorded with its error; a rerun retries them).
"""

from __future__ import annotations

import argparse
import datetime as _dt
from pathlib import Path

from reachbench.core.errors import UsageError

SWEEP_KIND = "reachbench-sweep"

EPILOG = """examples:
  reachbench sweep reports/examples/activation-sweep/activation-sweep.toml
  reachbench sweep spec.toml --workers 2 --out results/sweeps/mine
  reachbench sweep spec.toml --scheduler tcp://10.0.0.5:8786   # an existing dask cluster

Rerunning a sweep into the same folder skips the cells that finished (resume after a
kill) and runs the rest. Needs dask: pip install 'reachbench[sweeps]'.
--report-only rebuilds the report from the cells finished so far (of a sweep still
running, or stopped). exit status: 0 every cell finished, 1 some cell failed (see
cells.csv), 2 bad input.
"""


def add_parser(sub) -> None:
    """Register ``sweep`` on the ``reachbench`` sub-parser (imports nothing heavy)."""
    p = sub.add_parser(
        "sweep", help="run a grid of runs (a sweep spec) on dask and summarise it",
        description="Run every combination of a sweep specification's parameters as a "
                    "`reachbench run` on dask.distributed worker processes, then write "
                    "sweep.csv, a summary table, figures and report.md/html.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("spec", type=Path, metavar="SPEC.toml", help="the sweep specification")
    p.add_argument("--out", type=Path, default=None,
                   help="sweep folder (default: RESULTS/sweeps/NAME, NAME from the spec); "
                        "an earlier sweep's folder is resumed")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on an existing dask cluster, e.g. tcp://HOST:8786 (its workers "
                        "must see this folder and the results folder). Default: a local "
                        "cluster")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="local worker processes, one thread each. Default: one per core")
    p.add_argument("--results", default=None,
                   help="results folder holding the cache (default: $REACHBENCH_RESULTS or "
                        "./results)")
    p.add_argument("--dry-run", action="store_true",
                   help="check the spec and list the cells and their state; run nothing")
    p.add_argument("--report-only", action="store_true",
                   help="rebuild the tables, figures and report from the cells finished so "
                        "far (the others are listed as pending); run nothing")


def check_sweep_out(out: Path, results: Path) -> bool:
    """Validate the sweep folder; ``True`` when it holds an earlier sweep (to resume).

    Raises
    ------
    UsageError
        For a file, a run folder, or a folder with content no sweep wrote.
    """
    import json

    from reachbench.harness.runfolder import check_out, read_manifest

    marker = out / "sweep.json"
    if marker.is_file():
        try:
            if json.loads(marker.read_text(encoding="utf-8")).get("kind") == SWEEP_KIND:
                return True
        except (OSError, ValueError, AttributeError):
            pass
        raise UsageError(f"--out {out}: {marker} is not a sweep's; choose another folder")
    if out.is_dir() and read_manifest(out) is not None:
        raise UsageError(f"--out {out}: holds a `reachbench run` folder, not a sweep; choose "
                         "another folder")
    check_out(out, results, overwrite=False)  # new or empty, and not a dangerous place
    return False


def cmd_sweep(args, command) -> int:
    """Run ``reachbench sweep`` with ``args``; ``command`` is how cells become runs.

    ``command`` is a :class:`reachbench.sweeps.cells.RunCommand` (the command line's
    ``reachbench run`` parser and builder).
    """
    import sys

    from reachbench.core.io import write_json
    from reachbench.harness.runfolder import check_results
    from reachbench.harness.store import default_results_dir
    from reachbench.sweeps import cells, engine
    from reachbench.sweeps.spec import load

    if not (args.dry_run or args.report_only):
        engine.require_dask()
    workers = engine.check_workers(args.workers, args.scheduler)
    spec = load(args.spec)
    results = check_results(default_results_dir() if args.results is None else args.results)
    out = args.out if args.out is not None else results / "sweeps" / spec.name
    resumed = check_sweep_out(out, results)
    planned = cells.plan(spec, out, results, command)
    if args.dry_run:
        for p in planned:
            print(f"{'finished' if p.finished else 'to run':9s} {p.cell.name}")
        print(f"{len(planned)} cells, {sum(p.finished for p in planned)} finished; "
              f"sweep folder {out}")
        return 0
    from reachbench.sweeps.report import write_outputs

    if args.report_only:
        if not resumed:
            raise UsageError(f"--out {out}: holds no sweep yet; run the sweep first")
        from reachbench.sweeps.cells import recorded_seconds

        done = [engine.CellResult(p.cell.name, "skipped" if p.finished else "pending",
                                  recorded_seconds(p.request.out) if p.finished else 0.0,
                                  out=str(p.request.out)) for p in planned]
        written = write_outputs(out, spec, done)
        print(written["summary"])
        print(f"\n{written['finished']} of {len(done)} cells finished; report: "
              f"{out / 'report.html'}")
        return 0
    out.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now().isoformat(timespec="seconds")
    write_json(out / "sweep.json", {"kind": SWEEP_KIND, "name": spec.name,
                                    "spec_file": str(args.spec), "spec": spec.path.read_text(),
                                    "cells": [p.cell.name for p in planned], "updated": now})
    if resumed:
        print(f"resuming the sweep in {out}", file=sys.stderr)
    done = engine.run(planned, out, scheduler=args.scheduler, workers=workers,
                      bar=sys.stderr.isatty() and not getattr(args, "quiet", False))
    written = write_outputs(out, spec, done)
    print(written["summary"])
    failed = [r for r in done if r.status == "failed"]
    for r in failed:
        print(f"FAILED {r.name}: {r.error}")
    print(f"\n{written['finished']} of {len(done)} cells finished"
          + (f", {len(failed)} failed (rerun the sweep to retry them)" if failed else ""))
    print(f"report: {out / 'report.html'} (and report.md, sweep.csv, summary.csv)")
    print(f"sweep folder: {out}")
    return 1 if failed else 0
