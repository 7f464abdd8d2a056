"""The one dask.distributed set-up of reachbench: a scheduler by address, or local workers.

Both users -- a sweep's cells (:mod:`reachbench.sweeps.engine`) and a verification's
rollouts (:mod:`reachbench.evaluation.distributed.pool`) -- connect through
:func:`connect` or start :func:`local_cluster`, count cores with :func:`cores` and give
their workers :func:`worker_environ`. Local workers are processes of one thread each:
numba's and torch's thread pools and the allocator setting of a network
(:func:`neural.device.keep_freed_memory`) belong to a process.

dask is imported only inside the functions: ``import reachbench`` and ``--help`` work
without it.
"""

from __future__ import annotations

import importlib.util
import logging
import os
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.hashing import file_sha256

INSTALL = "pip install 'reachbench[sweeps]'"
#: More local workers than this is a typo, not a machine.
MAX_WORKERS = 1024
#: How long to wait for a scheduler given by address.
CONNECT_TIMEOUT = "20s"


def require_dask(what: str) -> None:
    """Raise a one-line :class:`UsageError` naming the install command if dask is missing.

    Parameters
    ----------
    what : str
        What needs dask, the start of the message (``"`reachbench sweep`"``).
    """
    for module in ("dask", "distributed"):
        if importlib.util.find_spec(module) is None:
            raise UsageError(f"{what} runs on dask.distributed, which is not installed; "
                             f"{INSTALL}")


def cores() -> int:
    """The cores this process may use (its CPU affinity where the system has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def worker_environ() -> dict[str, Any]:
    """dask's environment of a new worker process less ``MALLOC_TRIM_THRESHOLD_``: with it
    set, :func:`neural.device.keep_freed_memory` leaves the allocator alone, and every
    freed activation of a network query is unmapped and zeroed again (2x the time of a
    rollout's queries, and of a training in a sweep's cell)."""
    import dask

    env = dict(dask.config.get("distributed.nanny.pre-spawn-environ", default={}) or {})
    env.pop("MALLOC_TRIM_THRESHOLD_", None)
    return env


def connect(address: str):
    """A client of the scheduler at ``address``.

    Raises
    ------
    UsageError
        One line naming ``--scheduler`` and how to start one, when none answers.
    """
    from dask.distributed import Client

    try:
        return Client(address, timeout=CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError, TypeError) as exc:
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"--scheduler {address}: cannot connect ({text}); start one with "
                         "`dask scheduler` and `dask worker ADDRESS`") from None


def local_cluster(workers: int, *, processes: bool = True, quiet: int = logging.ERROR):
    """A LocalCluster of ``workers`` workers of one thread each, in :func:`worker_environ`.

    Parameters
    ----------
    workers : int
        Worker count.
    processes : bool
        Workers as processes (runs) or as threads of this process (tests).
    quiet : int
        The workers' log level: only records at it or above are shown.
    """
    import dask
    from dask.distributed import LocalCluster

    # ":0": a free port for the scheduler's HTTP routes (None still binds 8787, which a
    # second cluster on the machine would already hold)
    with dask.config.set({"distributed.nanny.pre-spawn-environ": worker_environ()}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                            dashboard_address=":0", silence_logs=quiet)


def file_digest(path: str) -> str | None:
    """The sha256 of the file at ``path`` in this process (``None``: no such file); what
    each worker of a cluster answers for :func:`check_file_on_workers`."""
    try:
        return file_sha256(path)
    except OSError:
        return None


def check_file_on_workers(client, flag: str, path: str, digest: str, what: str) -> None:
    """Every worker of ``client``'s cluster must find ``path`` with the sha256 ``digest``.

    Parameters
    ----------
    client : dask.distributed.Client
        Connected to the cluster.
    flag : str
        The option the message starts with (``"--scheduler ADDRESS"``).
    path, digest : str
        The file and its sha256 in this process.
    what : str
        What the file is, for the message.

    Raises
    ------
    UsageError
        One line naming the first worker that has no such file or another one, and the fix.
    """
    seen = client.run(file_digest, path)
    wrong = sorted(w for w, d in seen.items() if d != digest)
    if wrong:
        has = "has no" if seen[wrong[0]] is None else "has another"
        raise UsageError(f"{flag}: worker {wrong[0]} {has} {path} ({what}); give every worker "
                         "the same checkout at that path, or drop --scheduler")
