"""``reachbench sweep SPEC.toml``: the command line of a sweep.

Order of work: dask present, the spec and every cell checked (one line, exit 2,
nothing written), the sweep folder claimed (``sweep.json``), the shared solves, the
cells, then the tables, figures and report. Exit 0 when every cell finished, 1 when
some failed (each is recorded with its error; a rerun retries them).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
from pathlib import Path

from reachbench.core.errors import UsageError

SWEEP_KIND = "reachbench-sweep"
#: ``--max-cells``: a typo in a spec (8 axes of 20 values is 2.6e10 cells) must not hang.
DEFAULT_MAX_CELLS = 5000
#: Held (flock) by the sweep writing into a folder: a second one is refused.
LOCK = ".sweep.lock"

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
    p.add_argument("--max-cells", type=int, default=DEFAULT_MAX_CELLS, metavar="N",
                   help="refuse a spec with more cells than this (counted from the lengths of "
                        "its [parameters], with an estimated time). Default: %(default)r")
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
    if out.is_dir() and [p.name for p in out.iterdir()] == [LOCK]:
        return False  # a sweep killed before it wrote sweep.json: new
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
    from reachbench.harness.runfolder import check_results
    from reachbench.harness.store import default_results_dir
    from reachbench.sweeps import cells, engine
    from reachbench.sweeps.spec import load

    if not (args.dry_run or args.report_only):
        engine.require_dask()
    workers = engine.check_workers(args.workers, args.scheduler)
    spec = load(args.spec)
    check_size(spec, args.max_cells, workers)
    results = check_results(default_results_dir() if args.results is None else args.results)
    out = args.out if args.out is not None else results / "sweeps" / spec.name
    resumed = check_sweep_out(out, results)
    if args.report_only and not resumed:
        raise UsageError(f"--out {out}: holds no sweep yet; run the sweep first")
    planned = cells.plan(spec, out, results, command)
    if args.dry_run:
        for p in planned:
            print(f"{'finished' if p.finished else 'to run':9s} {p.cell.name}")
        print(f"{len(planned)} cells, {sum(p.finished for p in planned)} finished; "
              f"sweep folder {out}")
        return 0
    if args.report_only:  # no lock: it reports on a sweep that may still be running
        return _report_only(spec, planned, out)
    if args.scheduler is not None:  # a user's class: its file must be on every worker
        engine.check_cluster_files(args.scheduler, planned)
    # before any cell: a folder the sweep cannot write is one line, not every cell failed
    writable(results / "cache", "--results")
    writable(out, "--out")
    with sweep_lock(out):
        return _run(args, spec, planned, out, resumed, workers)


def _system(planned):
    """The cells' system as their runs built it (a user's class of --dynamics included)."""
    return planned[0].request.system if planned else None


def _report_only(spec, planned, out: Path) -> int:
    from reachbench.sweeps import engine
    from reachbench.sweeps.cells import recorded_seconds
    from reachbench.sweeps.report import write_outputs

    done = [engine.CellResult(p.cell.name, "skipped" if p.finished else "pending",
                              recorded_seconds(p.request.out) if p.finished else 0.0,
                              out=str(p.request.out)) for p in planned]
    written = write_outputs(out, spec, done, system=_system(planned))
    print(written["summary"])
    print(f"\n{written['finished']} of {len(done)} cells finished; report: "
          f"{out / 'report.html'}")
    return 0


def _run(args, spec, planned, out: Path, resumed: bool, workers) -> int:
    """The sweep, once the folder is this process's (see :func:`sweep_lock`)."""
    import sys

    from reachbench.core.io import write_json
    from reachbench.sweeps import engine
    from reachbench.sweeps.report import write_outputs

    out.mkdir(parents=True, exist_ok=True)
    now = _dt.datetime.now().isoformat(timespec="seconds")
    write_json(out / "sweep.json", {"kind": SWEEP_KIND, "name": spec.name,
                                    "spec_file": str(args.spec), "spec": spec.path.read_text(),
                                    "cells": [p.cell.name for p in planned], "updated": now})
    if resumed:
        print(f"resuming the sweep in {out}", file=sys.stderr)
    done = engine.run(planned, out, scheduler=args.scheduler, workers=workers,
                      bar=sys.stderr.isatty() and not getattr(args, "quiet", False))
    written = write_outputs(out, spec, done, system=_system(planned))
    print(written["summary"])
    failed = [r for r in done if r.status == "failed"]
    for r in failed:
        print(f"FAILED {r.name}: {r.error}")
    print(f"\n{written['finished']} of {len(done)} cells finished"
          + (f", {len(failed)} failed (rerun the sweep to retry them)" if failed else ""))
    print(f"report: {out / 'report.html'} (and report.md, sweep.csv, summary.csv)")
    print(f"sweep folder: {out}")
    return 1 if failed else 0


def check_size(spec, max_cells: int, workers: int | None) -> int:
    """Refuse more than ``max_cells`` cells, counted from the axis lengths, with an estimate.

    Raises
    ------
    UsageError
        Over the limit: the count, its factors and, for neural cells, an estimated time
        (the first value of each axis, :mod:`reachbench.harness.runners.training_size`).
    """
    if max_cells < 1:
        raise UsageError(f"--max-cells {max_cells}: must be a positive integer")
    n = spec.n_cells
    if n <= max_cells:
        return n
    factors = " x ".join(str(len(v)) for v in spec.parameters.values())
    raise UsageError(f"{spec.path}: {n:,} cells ({factors}), over --max-cells {max_cells:,}"
                     f"{_estimate(spec, n, workers)}; sweep fewer values, or raise --max-cells")


#: A cell's seconds besides training (the sweep profile's measured 372 s a cell, 337 s of
#: them training: reachbench.harness.runners.training_size).
CELL_OVERHEAD_S = 35.0


def _estimate(spec, n: int, workers: int | None) -> str:
    """``"; about ... a cell, ... in all"`` for cells that train; ``""`` otherwise."""
    from reachbench.harness.runners.neural import training_config
    from reachbench.harness.runners.training_size import cpu_seconds, duration

    if "neural" not in spec.solvers:
        return ""
    given = {**spec.options, **{k: v[0] for k, v in spec.parameters.items()}}
    names = set(training_config({"profile": "ci"}).to_dict())
    try:
        config = training_config({"profile": given.get("profile", "quick"),
                                  "neural_overrides": {k: str(v) for k, v in given.items()
                                                       if k in names}}, None)
    except UsageError:  # a bad value: refused with its own message once the count fits
        return ""
    per_cell = cpu_seconds(config) + CELL_OVERHEAD_S
    share = workers or 1
    return (f"; about {duration(per_cell)} a cell on one CPU thread, "
            f"{duration(n * per_cell / share)} in all on {share} worker(s)")


def writable(folder: Path, flag: str) -> None:
    """Create ``folder`` and a file in it, or refuse in one line (read-only, full, a file)."""
    import os
    import tempfile

    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise UsageError(f"{flag} {folder}: cannot be written ({exc.strerror or exc}); a sweep "
                         "writes its shared solves to the cache and its cells to its folder: "
                         f"choose a writable {flag}") from None


@contextlib.contextmanager
def sweep_lock(out: Path):
    """Hold ``out/.sweep.lock`` (an flock, dropped by the kernel if this process dies).

    Raises
    ------
    UsageError
        When another sweep holds it: two sweeps into one folder would run every cell twice.
    """
    import fcntl
    import json
    import os
    import platform

    out.mkdir(parents=True, exist_ok=True)
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                owner = json.loads(os.pread(fd, 4096, 0).decode("utf-8") or "{}")
            except ValueError:
                owner = {}
            raise UsageError(f"--out {out}: another sweep (pid {owner.get('pid', '?')} on "
                             f"{owner.get('host', '?')}) is writing into this folder; wait for "
                             "it to finish (rerunning then resumes), or choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps({"host": platform.node(), "pid": os.getpid()}).encode(), 0)
        yield
    finally:
        os.close(fd)  # drops the flock; the file stays (removing it would race a waiter)
