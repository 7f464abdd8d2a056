"""A run: validate the request, run each solver, write the run folder atomically.

The folder is assembled in a hidden staging sibling and renamed into place at the
end (:mod:`reachbench.harness.runfolder`), so a killed or failed run never leaves a folder a
later command would trust, and no existing file is touched unless the user asked.
Every option is validated -- by the solvers, the evaluation and the folder rules --
before the first file is written.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass

from reachbench.core.io import write_json
from reachbench.core.systems import spec_entry
from reachbench.core.threads import choose as choose_threads
from reachbench.harness import references
from reachbench.harness.context import RunContext
from reachbench.harness.manifest import base_manifest
from reachbench.harness.runfolder import (RUN_KIND, STAGING_MARKER, create_staging,
                                          discard_staging, list_files, publish)
from reachbench.harness.solvers import SOLVERS
from reachbench.harness.spec import RunSpec

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Stage:
    """A step of a run after its solvers, handed to :func:`execute` by the layer that owns it.

    The harness knows no evaluation or report: :mod:`reachbench.pipeline` passes them in.
    ``validate`` runs with the solvers' checks, before anything is written; a stage
    with ``after_tables`` runs once ``metrics.csv`` and ``manifest.json`` are complete
    (a report built then reads exactly what ``reachbench report`` would).
    """

    name: str
    run: Callable[["RunContext"], None]
    validate: Callable[[RunSpec], None] = lambda spec: None
    after_tables: bool = False


def validate(request: RunSpec, stages: tuple[Stage, ...] = ()) -> None:
    """Every solver's options (and memory needs) and every stage's, before any file."""
    for name in request.solvers:
        SOLVERS[name].load().validate_options(request)
    references.validate(request)
    for stage in stages:
        stage.validate(request)


def execute(request: RunSpec, stages: tuple[Stage, ...] = ()) -> RunContext:
    """Validate, run every solver and then ``stages``; publish the folder at ``request.out``.

    The folder actually written is ``ctx.out`` (``request.out`` unless another process
    created that path while the run was working; see
    :func:`reachbench.harness.runfolder.publish`).
    """
    validate(request, stages)
    staging = create_staging(request.out)
    ctx = RunContext(request, staging)
    threads = choose_threads(request.options.get("threads"))  # once per run, for every solver
    try:
        ctx.note(threads.reason())
        ctx.manifest.update(
            system={"name": request.system.name, "parameters": request.system.parameters(),
                    **spec_entry(request.system)},  # an outside system: how to re-create it
            grid=request.grid.to_dict(),
            times=request.times.tolist(),
            solvers=list(request.solvers),
            options=dict(request.options),
            threads=threads.to_dict(),
            timings={},
        )
        if request.reference_plan is not None:
            # Before the solvers: a projection or bound is solved on its own, and a solver
            # may start from it (the neural warm start, ``prior_steps``).
            ctx.manifest["reference"] = request.reference_plan.to_dict()
            started = time.perf_counter()
            references.build(ctx)
            ctx.manifest["timings"]["reference"] = time.perf_counter() - started
        for name in _ordered(request.solvers, request.reference):
            started = time.perf_counter()
            SOLVERS[name].load().run(ctx)
            ctx.manifest["timings"][name] = time.perf_counter() - started
        for stage in (s for s in stages if not s.after_tables):
            started = time.perf_counter()
            stage.run(ctx)
            ctx.manifest["timings"][stage.name] = time.perf_counter() - started
        _write_tables(ctx)
        for stage in (s for s in stages if s.after_tables):
            stage.run(ctx)
        write_manifest(ctx, final=True)
        ctx.out = publish(staging, request.out, request.overwrite)
    except BaseException:
        discard_staging(staging)
        raise
    return ctx


def _ordered(names, reference: str | None) -> list[str]:
    """The reference solver runs first so that the others can be scored against it."""
    return sorted(names, key=lambda n: (n != reference, list(names).index(n)))


def _write_tables(ctx: RunContext) -> None:
    import pandas as pd

    from reachbench.core.io import atomic_open

    frame = pd.DataFrame(ctx.rows, columns=["run", "system", "solver", "metric", "value", "unit"]
                         + sorted({k for r in ctx.rows for k in r} - {"run", "system", "solver",
                                                                       "metric", "value", "unit"}))
    with atomic_open(ctx.staging / "metrics.csv", "w") as fh:
        frame.to_csv(fh, index=False)
    ctx.manifest["finished"] = base_manifest()["created"]
    write_manifest(ctx)


def write_manifest(ctx: RunContext, final: bool = False) -> None:
    """Write ``manifest.json``; the final write lists every file of the run.

    That list is what --overwrite may later replace (anything else in the folder is
    the user's).
    """
    ctx.manifest["kind"] = RUN_KIND
    if final:
        ctx.manifest["files"] = [f for f in list_files(ctx.staging) if f != STAGING_MARKER]
    write_json(ctx.staging / "manifest.json", ctx.manifest)
