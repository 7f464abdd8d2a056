"""From a sweep specification to checked run specifications, and what a worker does with one.

Each cell is one ``reachbench run``: its flags (:func:`reachbench.sweeps.spec.flags`)
go through the command line's own parser and :class:`~reachbench.harness.spec.RunSpec`
builder (handed in as a :class:`RunCommand`, because the command line sits above this
package), then through every solver's and stage's checks -- all before any cell runs.

A cell's run folder is ``OUT/cells/NAME``. Run folders are published atomically
(:mod:`reachbench.harness.runfolder`), so one that exists is complete; it counts as
finished if its manifest lists files that are all present and it was run with the
options this spec gives the cell. A folder run with other options is refused, never
silently reused or replaced.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.hashing import digest
from reachbench.harness.runfolder import read_manifest
from reachbench.harness.spec import RunSpec
from reachbench.sweeps.spec import Cell, SweepSpec, flags, run_flags

log = logging.getLogger(__name__)

#: Solvers whose results are cached value functions shared by every cell of a problem:
#: solved once, before the cells start (the trained ones differ per cell).
SHARED_SOLVERS = ("grid", "hj")
#: Run options that decide only the network or its scoring, never a shared solve: cells
#: differing in them share one reference.
CELL_ONLY = ("profile", "device", "seed", "resume", "checkpoint", "checkpoint_format",
             "projection", "neural_overrides", "rollout_seed", "rollout_record",
             "rollout_epsilon", "rollout_beta", "rollout_rounds", "delta_method", "band_width",
             "eval_times", "eval_samples", "threads", "score_finite_part", "max_point_steps",
             "rollout_scheduler", "rollout_workers")


@dataclass(frozen=True)
class RunCommand:
    """How ``reachbench run`` turns flags into a run: its parser and its RunSpec builder.

    ``parser`` raises :class:`UsageError` instead of exiting; ``build(args)`` returns
    the :class:`RunSpec` of parsed arguments (see :func:`reachbench.cli.run.run_command`).
    """

    parser: Any
    build: Callable[[Any], RunSpec]


@dataclass(frozen=True)
class PlannedCell:
    """A cell, its checked run specification, and whether an earlier sweep finished it."""

    cell: Cell
    request: RunSpec
    finished: bool


def plan(spec: SweepSpec, out: Path, results: Path, command: RunCommand) -> list[PlannedCell]:
    """Every cell's :class:`RunSpec`, each checked as ``reachbench run`` checks its flags.

    Raises
    ------
    UsageError
        The first bad value, as ``SPEC: cell NAME: <the run's own message>``; or a cell
        folder that holds another run.
    """
    from reachbench import pipeline
    from reachbench.harness.run import validate
    from reachbench.harness.runners.neural import training_config

    options = run_flags(command.parser)
    training = set(training_config({"profile": "ci"}).to_dict())
    stages = pipeline.stages()
    out_cells = []
    for cell in spec.cells():
        folder = out / "cells" / cell.name
        argv = [spec.system, *flags(spec, cell, options, training)]
        if "threads" not in {**spec.options, **cell.values}:
            argv += ["--threads", "1"]  # one thread per worker process (the engine's rule)
        # a finished folder is compared, not written: build against a path never created
        probe = folder.parent / f".probe-{cell.name}" if folder.exists() else folder
        argv += ["--out", str(probe), "--results", str(results)]
        try:
            request = command.build(command.parser.parse_args(argv))
            request = dataclasses.replace(request, out=folder, progress=False)
            validate(request, stages)
        except UsageError as exc:
            raise UsageError(f"{spec.path}: cell {cell.name}: {exc}") from None
        out_cells.append(PlannedCell(cell, request, finished(folder, request)))
    return out_cells


def identity(request: RunSpec) -> dict[str, Any]:
    """What makes two requests the same run: system, grid, times, solvers and options."""
    return _plain({"system": request.system.name, "parameters": request.system.parameters(),
                   "grid": request.grid.to_dict(), "times": list(request.times),
                   "solvers": list(request.solvers), "options": dict(request.options)})


def _plain(obj: Any) -> Any:
    """``obj`` as JSON would give it back (tuples become lists, numpy numbers floats)."""
    import numpy as np

    def default(o):
        if isinstance(o, (np.generic, np.ndarray)):
            return o.tolist()
        return str(o)

    return json.loads(json.dumps(obj, default=default, sort_keys=True))


def finished(folder: Path, request: RunSpec) -> bool:
    """Whether ``folder`` holds this cell's finished run (``False``: not there yet).

    Raises
    ------
    UsageError
        When the folder holds something else: another run's options, a damaged run,
        or files no run wrote.
    """
    if not folder.exists():
        return False
    manifest = read_manifest(folder)
    if manifest is None or not isinstance(manifest.get("files"), list):
        raise UsageError(f"{folder}: not a finished run folder of this sweep; move it away "
                         "to run the cell again")
    missing = [f for f in manifest["files"] if not (folder / f).is_file()]
    if missing:
        raise UsageError(f"{folder}: damaged run, {missing[0]!r} is missing; remove the "
                         "folder to run the cell again")
    mine = identity(request)
    theirs = _plain({"system": manifest.get("system", {}).get("name"),
                     "parameters": manifest.get("system", {}).get("parameters"),
                     "grid": manifest.get("grid"), "times": manifest.get("times"),
                     "solvers": manifest.get("solvers"), "options": manifest.get("options")})
    if mine != theirs:
        diff = sorted(k for k in mine if mine[k] != theirs.get(k))
        if diff == ["options"]:
            diff = sorted(k for k, v in mine["options"].items()
                          if theirs["options"].get(k) != v)
        raise UsageError(f"{folder}: was run with other settings ({', '.join(diff[:4])}); "
                         "use another --out, or remove the folder to run it again")
    return True


def reference_request(request: RunSpec, out: Path, threads: int | None) -> RunSpec | None:
    """The run that solves what every cell of ``request``'s problem shares (or ``None``).

    It runs the shared solvers alone, without evaluation or reports, with the cell's
    options (so that it solves exactly what the cells would) into ``out``/references.
    """
    shared = tuple(s for s in request.solvers if s in SHARED_SOLVERS)
    ref = request.reference_plan
    # a projection's or bound's low solves, or a shared solver's own solution
    keep = ref if ref is not None and (ref.kind in ("projection", "bounds")
                                       or ref.solver in shared) else None
    if not shared and keep is None:
        return None
    options = {**request.options, "threads": threads or request.options.get("threads")}
    key = reference_key(request)
    return dataclasses.replace(request, solvers=shared, reference_plan=keep, options=options,
                               out=out / "references" / key[:12], overwrite=True,
                               progress=False)


def reference_key(request: RunSpec) -> str:
    """The digest shared by every cell of one problem (its options minus :data:`CELL_ONLY`)."""
    ident = identity(request)
    ident["options"] = {k: v for k, v in ident["options"].items() if k not in CELL_ONLY}
    ident["solvers"] = [s for s in ident["solvers"] if s in SHARED_SOLVERS]
    return digest(ident)


# -- what a worker runs --------------------------------------------------------------------------
def prepare_reference(request: RunSpec) -> dict[str, Any]:
    """Solve (or find cached) what a problem's cells share; once across processes.

    Holds the problem's claim in the cache while it runs, so a second worker asking
    for the same problem waits and then finds every entry cached.
    """
    from reachbench.harness.run import execute
    from reachbench.harness.store import ResultStore

    started = time.perf_counter()
    store = ResultStore(request.results_dir / "cache")
    with store.claim("reference", {"reference": reference_key(request)}):
        ctx = execute(request, ())
    solved = sorted(k for k, v in ctx.manifest.items()
                    if isinstance(v, dict) and v.get("cache_hit") is False)
    solved += [s["key"] for s in ctx.manifest.get("reference", {}).get("low_solves", [])
               if s.get("cache_hit") is False]  # a projection's or bound's low solves
    return {"out": str(ctx.out), "solved": solved, "seconds": time.perf_counter() - started,
            "pid": os.getpid()}


def recorded_seconds(folder) -> float:
    """The stage times a finished cell's manifest records (0 when unreadable): what a
    skipped cell took when it ran, so that a resumed sweep's table keeps it."""
    try:
        timings = json.loads((Path(folder) / "manifest.json").read_text()).get("timings", {})
        return float(sum(float(v) for v in timings.values()))
    except (OSError, ValueError, TypeError, AttributeError):
        return 0.0


def run_cell(request: RunSpec) -> dict[str, Any]:
    """Run one cell (a whole ``reachbench run``); where it went and how long it took."""
    from reachbench import pipeline

    started = time.perf_counter()
    ctx = pipeline.run(request)
    return {"out": str(ctx.out), "seconds": time.perf_counter() - started, "pid": os.getpid()}
