"""The rollouts of one verification split over dask.distributed workers.

The rollouts of a verification are independent: :class:`RolloutPool` cuts the initial
states into contiguous blocks, rolls each out on a worker and joins the results in the
original order, so a run's outcomes, its seeds (every state is still drawn in this
process) and its verdict are those of one process. The fields travel once per worker
as plain data (:mod:`reachbench.evaluation.distributed.shipping`: what dask serialises is dicts of
numbers, strings and arrays, never an object of the run). The few trajectories recorded
in full for the figures are rolled out here.

``--rollout-workers N`` starts a LocalCluster of ``N`` worker processes (one thread
each, like ``reachbench sweep --workers``) for the verification; ``--scheduler ADDRESS``
uses an existing cluster's workers (``dask scheduler``, ``dask worker ADDRESS``), which
must run the same reachbench version and find an outside system's file (a user's
DeepReach ``dynamics.py`` of ``--dynamics``: asked before any solve) at the same path. Neither: the rollouts run in this process, as before.

The connection and the local workers are :mod:`reachbench.harness.cluster`'s, shared
with ``reachbench sweep``. dask is imported only inside the functions: ``import
reachbench`` and ``--help`` work without it.
"""

from __future__ import annotations

import logging
import math
import multiprocessing
import secrets
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from reachbench.core.errors import UsageError
from reachbench.harness import cluster

log = logging.getLogger(__name__)

__all__ = ["RolloutPool", "check_options", "check_workers_see", "merge", "pool_from_options"]

#: Fewer states than this per block cost more in per-step overhead than they gain.
MIN_BLOCK = 2048
#: Blocks per worker: early stop makes blocks uneven, a few each keep the workers busy.
BLOCKS_PER_WORKER = 2
#: Seconds between looks at running blocks (dask's own wait ignores Ctrl-C).
POLL = 0.05


def _requested(options: Mapping[str, Any]) -> tuple[str | None, int | None]:
    return options.get("rollout_scheduler"), options.get("rollout_workers")


def check_options(options: Mapping[str, Any], system=None) -> None:
    """Refuse bad ``--scheduler`` / ``--rollout-workers`` values in one line, before any solve.

    dask must be installed, the two options exclude each other, the worker count lies
    in 1..:data:`~reachbench.harness.cluster.MAX_WORKERS`, a scheduler must answer, local workers cannot be started
    from inside a sweep's worker process, and what the workers rebuild must come by a
    name: not a model handed over in Python, not a ``system`` instance of no spec. A
    user's DeepReach class (``--dynamics``) is re-created on the workers from its file;
    a scheduler's workers must each find that file, with the same source.

    Raises
    ------
    UsageError
        Naming the option and the fix.
    """
    scheduler, workers = _requested(options)
    if scheduler is None and workers is None:
        return
    flag = "--scheduler" if scheduler is not None else "--rollout-workers"
    cluster.require_dask(f"{flag}: splitting the rollouts")
    if scheduler is not None and workers is not None:
        raise UsageError("--rollout-workers starts local workers; an existing cluster "
                         "(--scheduler) has its own: drop one of them")
    _check_shippable(flag, options, system)
    if workers is not None:
        if isinstance(workers, bool) or not isinstance(workers, int) or \
                not 1 <= workers <= cluster.MAX_WORKERS:
            raise UsageError(f"--rollout-workers {workers!r}: use 1 to {cluster.MAX_WORKERS}")
        if multiprocessing.current_process().daemon:
            raise UsageError("--rollout-workers: this run is itself a worker process (a sweep "
                             "cell), which cannot start workers; use --scheduler ADDRESS")
        return
    if not isinstance(scheduler, str) or not scheduler.strip():
        raise UsageError(f"--scheduler {scheduler!r}: give a scheduler's address, "
                         "e.g. tcp://10.0.0.5:8786")
    client = cluster.connect(scheduler)
    try:
        if not client.scheduler_info().get("workers"):
            raise UsageError(f"--scheduler {scheduler}: the cluster has no workers; start "
                             f"some with `dask worker {scheduler}`")
        check_workers_see(client, scheduler, system)
    finally:
        client.close()


def check_workers_see(client, scheduler: str, system) -> None:
    """An adapted DeepReach class: every worker of the cluster must find its ``dynamics.py``
    at the same path with the same source (they import it), asked before any rollout
    (and before a sweep's cells); :func:`reachbench.harness.cluster.check_file_on_workers`."""
    from reachbench.harness.runners.neural import plain_system

    spec = plain_system(system) if system is not None else None
    if spec is not None:
        cluster.check_file_on_workers(client, f"--scheduler {scheduler}",
                                      spec["dynamics_file"], spec["source"],
                                      "the --dynamics class's file, which workers import")


def _check_shippable(flag: str, options: Mapping[str, Any], system) -> None:
    from reachbench.evaluation.distributed.shipping import rebuildable
    from reachbench.harness.runners.foreign_model import is_memory

    if is_memory(options.get("checkpoint")):
        raise UsageError(f"{flag}: a model handed over in Python lives in this process only, "
                         "so workers cannot roll it out; drop the option (or save the model "
                         "and give its checkpoint)")
    if system is not None and not rebuildable(system):
        raise UsageError(f"{flag}: system {system.name!r} came by no name or spec (an "
                         "instance handed over in Python), so workers cannot re-create it; "
                         "give it as FILE.py:CLASS or MODULE:CLASS, or drop the option")


def pool_from_options(options: Mapping[str, Any]) -> "RolloutPool | None":
    """A :class:`RolloutPool` for the run options (checked by :func:`check_options`), or
    ``None``: the rollouts run in this process."""
    scheduler, workers = _requested(options)
    if scheduler is None and workers is None:
        return None
    return RolloutPool(scheduler=scheduler, workers=workers)


class RolloutPool:
    """Workers that roll out blocks of states; started on first use, ended by :meth:`close`.

    Parameters
    ----------
    scheduler : str, optional
        An existing scheduler's address.
    workers : int, optional
        Local worker processes to start instead (default: one per core).
    processes : bool
        Local workers as processes (``True``, what runs use) or threads of this
        process (tests).
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None,
                 processes: bool = True) -> None:
        self.scheduler, self.workers, self.processes = scheduler, workers, processes
        self._client = self._cluster = None
        self._threads: int | None = None  # per block on local workers; None: the worker's own
        self._shipped: tuple[int, str, Any, list[Any]] | None = None
        #: Process ids of the workers that rolled out blocks, and the blocks sent.
        self.worker_pids: set[int] = set()
        self.blocks = 0
        #: CPU seconds of the blocks' threads on the workers (the rebuild of the fields included).
        self.worker_cpu_s = 0.0

    # -- the cluster ------------------------------------------------------------------------
    def _start(self):
        if self._client is not None:
            return self._client
        if self.scheduler is not None:
            self._client = cluster.connect(self.scheduler)
        else:
            from dask.distributed import Client

            n = self.workers or cluster.cores()
            # workers log only what is fatal: a heartbeat that meets the closing scheduler
            # is no news, and a block's error reaches this process as its exception
            self._cluster = cluster.local_cluster(n, processes=self.processes,
                                                  quiet=logging.CRITICAL)
            self._client = Client(self._cluster)
            self._threads = max(1, cluster.cores() // n) if self.processes else 1
        return self._client

    def size(self) -> int:
        """The number of workers (threads) the blocks are spread over."""
        info = self._start().scheduler_info()["workers"]
        return max(1, sum(int(w.get("nthreads", 1)) for w in info.values()))

    def close(self) -> None:
        """Release the shipped fields and end the client (and a local cluster)."""
        self._shipped = None
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None

    def __enter__(self) -> "RolloutPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the rollouts -----------------------------------------------------------------------
    def _ship(self, system, controller, disturbance):
        """The scattered payload of these objects (sent once while they stay the same)."""
        from reachbench.evaluation.distributed.shipping import pack

        key = (id(system), id(controller), id(disturbance))
        if self._shipped is not None and self._shipped[0] == key:
            return self._shipped[1], self._shipped[2]
        payload = pack(system, controller, disturbance)
        token = secrets.token_hex(8)
        future = self._start().scatter(payload, broadcast=True, hash=False)
        # the objects stay referenced, so that their ids are not reused meanwhile
        self._shipped = (key, token, future, [system, controller, disturbance])
        return token, future

    def simulate(self, system, x0: np.ndarray, controller, disturbance, *, horizon: float,
                 dt: float, problem: str | None = None, early_stop: bool = False,
                 progress: bool = False):
        """:func:`~reachbench.evaluation.rollouts.simulation.simulate` of ``x0`` on the workers.

        The same arguments and result (no recorded trajectories: record in this
        process); the blocks are contiguous rows of ``x0``, joined by :func:`merge`.
        """
        from reachbench.core.progress import progress as make_progress
        from reachbench.evaluation.rollouts.simulation import step_count
        from reachbench.evaluation.distributed.worker import rollout_block

        x0 = np.ascontiguousarray(x0, dtype=float)
        if x0.ndim != 2 or x0.shape[1] != system.state_dim:
            raise ValueError(f"x0 must have shape (N, {system.state_dim}), got {x0.shape}")
        step_count(horizon, dt)  # a bad step fails here, not on every worker
        n = x0.shape[0]
        blocks = max(1, min(math.ceil(n / MIN_BLOCK), BLOCKS_PER_WORKER * self.size()))
        edges = np.linspace(0, n, blocks + 1).round().astype(int)
        token, shipped = self._ship(system, controller, disturbance)
        client = self._start()
        futures = [client.submit(rollout_block, shipped, token, x0[a:b], horizon, dt, problem,
                                 early_stop, self._threads, pure=False)
                   for a, b in zip(edges[:-1], edges[1:])]
        sizes = {f.key: int(b - a) for f, a, b in zip(futures, edges[:-1], edges[1:])}
        bar = make_progress(n, "rollouts", "state", bar=bool(progress))
        started = time.perf_counter()
        try:
            for future in _finished(futures):
                bar.update(sizes[future.key])
            parts = [f.result() for f in futures]
        except BaseException:
            for future in futures:
                future.cancel()
            raise
        finally:
            bar.close()
        self.worker_pids.update(p.pop("pid") for p in parts)
        self.worker_cpu_s += sum(p.pop("cpu_s") for p in parts)
        self.blocks += blocks
        log.info("rollouts: %d states in %d blocks on %d workers, %.1f s (%.1f CPU s there "
                 "so far)", n, blocks, self.size(), time.perf_counter() - started,
                 self.worker_cpu_s)
        return merge(parts)


def _finished(futures):
    pending = list(futures)
    while pending:
        ready = [f for f in pending if f.done()]
        if not ready:
            time.sleep(POLL)
            continue
        for f in ready:
            pending.remove(f)
            if f.status == "error":
                f.result()  # raises the worker's error here
            yield f


def merge(parts) -> Any:
    """One :class:`~reachbench.evaluation.rollouts.outcomes.RolloutResult` of consecutive blocks' results.

    ``parts`` are results or their field dicts, in row order; the per-state arrays are
    joined, recorded indices moved by each block's offset.
    """
    from dataclasses import fields

    from reachbench.evaluation.rollouts.outcomes import RolloutResult

    parts = [p if isinstance(p, dict) else {f.name: getattr(p, f.name) for f in fields(p)}
             for p in parts]
    first = parts[0]
    out = {}
    for f in fields(RolloutResult):
        values = [p[f.name] for p in parts]
        if f.name == "recorded":
            offsets = np.cumsum([0] + [p["x0"].shape[0] for p in parts[:-1]])
            out[f.name] = np.concatenate([np.asarray(v) + o for v, o in zip(values, offsets)])
        elif isinstance(first[f.name], np.ndarray):
            out[f.name] = np.concatenate(values)
        else:
            if any(v != first[f.name] for v in values):
                raise ValueError(f"rollout blocks disagree on {f.name}: {values}")
            out[f.name] = first[f.name]
    return RolloutResult(**out)
