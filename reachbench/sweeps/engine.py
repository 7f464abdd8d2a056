"""Running the cells on dask.distributed: an embedded LocalCluster, or an existing scheduler.

Workers are processes with one thread each: numba's and torch's thread pools and the
allocator setting of training (``neural.device.keep_freed_memory``) belong to a
process, so two cells must never share one. Before any cell starts, the solves every
cell of a problem shares (the grid reference, its coarse check, ...) are run once per
problem, one problem after another, with all the local workers' threads; the cells
then find them in the cache. A worker that dies mid-cell is replaced by dask and its
cell is run again (up to ``distributed.scheduler.allowed-failures`` times, then it is
recorded as failed); the dead run's half-built staging folder is never published and
is removed by the next run beside it. A cell that raises is recorded with its error
and the others go on.

The connection, the local workers and their environment are
:mod:`reachbench.harness.cluster`'s, shared with the rollouts over dask. dask is imported
only inside the functions, so the rest of the sweep (and ``reachbench --help``) works
without it.
"""

from __future__ import annotations

import logging
import secrets
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from reachbench.core.errors import UsageError
from reachbench.core.progress import progress
from reachbench.harness import cluster
from reachbench.sweeps.cells import PlannedCell, reference_key, reference_request

log = logging.getLogger("reachbench.progress")  # shown unless --quiet, like progress lines

@dataclass
class CellResult:
    """What became of one cell: ``finished``, ``skipped`` (finished earlier), ``failed``, or
    ``pending`` (not run yet: ``reachbench sweep --report-only``)."""

    name: str
    status: str
    seconds: float = 0.0
    error: str = ""
    out: str = ""


def require_dask() -> None:
    """Raise a one-line :class:`UsageError` naming the install command if dask is missing."""
    cluster.require_dask("`reachbench sweep`")


def check_workers(workers: int | None, scheduler: str | None) -> int | None:
    """Validate ``--workers`` against ``--scheduler`` (an existing cluster has its own)."""
    if workers is not None and scheduler is not None:
        raise UsageError("--workers starts local workers; an existing cluster (--scheduler) "
                         "has its own: drop one of them")
    if workers is not None and not 1 <= workers <= cluster.MAX_WORKERS:
        raise UsageError(f"--workers {workers}: use 1 to {cluster.MAX_WORKERS}")
    return workers


def check_cluster_files(scheduler: str, planned: Sequence[PlannedCell]) -> None:
    """Every worker of ``scheduler`` must find the ``dynamics.py`` of each unfinished cell's
    user class (``--dynamics``) with the same source: a cell re-creates the class there.
    Asked once per file, before anything is written; nothing to ask for other systems.

    Raises
    ------
    UsageError
        One line naming the worker, the file and the fix.
    """
    from reachbench.evaluation.distributed.pool import check_workers_see
    from reachbench.harness.runners.neural import plain_system

    adapted = {}
    for p in planned:
        spec = None if p.finished else plain_system(p.request.system)
        if spec is not None:
            adapted.setdefault((spec["dynamics_file"], spec["source"]), p.request.system)
    if not adapted:
        return
    client = cluster.connect(scheduler)
    try:
        for system in adapted.values():
            check_workers_see(client, scheduler, system)
    finally:
        client.close()


def _connect(scheduler: str | None, workers: int | None):
    """``(client, cluster or None, local worker count or None)``."""
    from dask.distributed import Client

    if scheduler is not None:
        return cluster.connect(scheduler), None, None
    n = workers or cluster.cores()
    local = cluster.local_cluster(n)
    return Client(local), local, n


def _error(future) -> str:
    exc = future.exception()
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def run(planned: Sequence[PlannedCell], out: Path, *, scheduler: str | None = None,
        workers: int | None = None, bar: bool | None = None,
        on_done: Callable[[CellResult], None] | None = None) -> list[CellResult]:
    """Run every unfinished cell of ``planned``; one :class:`CellResult` per cell, in order.

    Parameters
    ----------
    planned
        From :func:`reachbench.sweeps.cells.plan`.
    out
        The sweep folder (the shared solves' run folders go to ``out/references``).
    scheduler, workers
        An existing scheduler's address, or the number of local worker processes
        (default: one per core).
    bar
        tqdm bar over the cells (``None``: on a terminal; else a log line every 30 s).
    on_done
        Called in this process as each cell ends, in the order they end.
    """
    require_dask()
    from reachbench.sweeps.cells import recorded_seconds, run_cell

    results = {p.cell.name: CellResult(p.cell.name, "skipped",
                                       recorded_seconds(p.request.out), out=str(p.request.out))
               for p in planned if p.finished}
    todo = [p for p in planned if not p.finished]
    if results:
        log.info("sweep: %d of %d cells finished earlier; skipped", len(results), len(planned))
    if todo:
        client, started, local = _connect(scheduler, workers)
        token = secrets.token_hex(4)  # a rerun's tasks never collide with a killed one's
        try:
            failed_refs = _references(client, todo, out, local, token)
            pending = {}
            for p in todo:
                if reference_key(p.request) in failed_refs:
                    results[p.cell.name] = CellResult(
                        p.cell.name, "failed", error=f"reference: {failed_refs[reference_key(p.request)]}")
                    continue
                future = client.submit(run_cell, p.request, pure=False,
                                       key=f"cell-{p.cell.name}-{token}")
                pending[future] = (p, time.monotonic())
            _collect(pending, results, len(todo), bar, on_done)
        finally:
            client.close()
            if started is not None:
                started.close()
    return [results[p.cell.name] for p in planned]


def _references(client, todo, out: Path, threads: int | None, token: str) -> dict[str, str]:
    """Run each problem's shared solves, one problem after another; errors by problem key."""
    from reachbench.sweeps.cells import prepare_reference

    failed, seen = {}, set()
    for p in todo:
        key = reference_key(p.request)
        request = reference_request(p.request, out, threads)
        if key in seen or request is None:
            continue
        seen.add(key)
        started = time.monotonic()
        future = client.submit(prepare_reference, request, pure=False,
                               key=f"reference-{key[:12]}-{token}")
        if _wait(future) != "finished":
            failed[key] = _error(future)
            log.error("sweep: the shared solves for %s failed: %s", p.cell.name, failed[key])
            continue
        done = future.result()
        what = ", ".join(done["solved"]) or "nothing (all cached)"
        log.info("sweep: shared solves ready in %.0f s (solved: %s): %s",
                 time.monotonic() - started, what, done["out"])
    return failed


#: Seconds between looks at running tasks. The client polls rather than blocking in
#: dask's wait, which Ctrl-C (SIGINT to this process alone) does not interrupt.
POLL = 0.2


def _wait(future) -> str:
    while not future.done():
        time.sleep(POLL)
    return future.status


def _finished(pending):
    """Each task of ``pending`` as it ends (polling; see :data:`POLL`)."""
    while pending:
        ready = [f for f in list(pending) if f.done()]
        if not ready:
            time.sleep(POLL)
        yield from ready


def _collect(pending, results, total, bar, on_done) -> None:
    meter = progress(total, "sweep", "cell", bar=bar)
    done = 0
    try:
        for future in _finished(pending):
            p, started = pending.pop(future)
            done += 1
            seconds = time.monotonic() - started  # queueing included: what the user waits
            if future.status == "finished":
                info = future.result()
                res = CellResult(p.cell.name, "finished", info["seconds"], out=info["out"])
                log.info("sweep: cell %d/%d %s finished in %.0f s", done, total, p.cell.name,
                         info["seconds"])
            else:
                res = CellResult(p.cell.name, "failed", seconds, error=_error(future),
                                 out=str(p.request.out))
                log.warning("sweep: cell %d/%d %s FAILED: %s", done, total, p.cell.name,
                            res.error)
            results[p.cell.name] = res
            meter.update(1)
            if on_done is not None:
                on_done(res)
    except BaseException:
        for future in pending:
            future.cancel()
        raise
    finally:
        meter.close()
