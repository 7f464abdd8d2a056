"""What a dask worker runs: :func:`rollout_block` rebuilds the shipped objects once per
payload (kept for the next blocks) and rolls out its block of states, with the numba and
torch threads its share of the worker's cores.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from typing import Any

from reachbench.evaluation.distributed.shipping import kinds, unpack
from reachbench.harness.cluster import cores

__all__ = ["rollout_block"]

_REBUILT: OrderedDict[str, list[Any]] = OrderedDict()
_LOCK = threading.Lock()
#: Payloads a worker keeps rebuilt (one verification's fields at a time, and the next).
KEEP = 2


def _rebuilt(token: str, payload: dict[str, Any]) -> list[Any]:
    with _LOCK:
        if token not in _REBUILT:
            _REBUILT[token] = unpack(payload)
            while len(_REBUILT) > KEEP:
                _REBUILT.popitem(last=False)
        _REBUILT.move_to_end(token)
        return _REBUILT[token]


def _limit_threads(payload: dict[str, Any], threads: int | None) -> None:
    """The numba and torch threads of a block: ``threads``, else the cores over the
    worker's threads (blocks run side by side in a worker with several)."""
    if threads is None:
        try:
            from dask.distributed import get_worker

            worker = get_worker()
            threads = max(1, cores() // max(1, int(getattr(worker, "state", worker).nthreads)))
        except (ImportError, ValueError, AttributeError):
            threads = 1
    found = kinds(payload)
    if found & {"grid"}:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
    if found & {"neural", "adapted"}:  # a user's DeepReach class computes in torch too
        import torch

        if torch.get_num_threads() != threads:
            torch.set_num_threads(threads)


def rollout_block(payload, token, x0, horizon, dt, problem, early_stop, threads):
    """Roll out one block on a worker: the result's fields as a dict of arrays and numbers,
    the worker's process id (``pid``) and the block's CPU seconds (``cpu_s``)."""
    import time
    from dataclasses import fields

    from reachbench.evaluation.rollouts.simulation import simulate

    started = time.thread_time()
    system, controller, disturbance = _rebuilt(token, payload)
    _limit_threads(payload, threads)
    result = simulate(system, x0, controller, disturbance, horizon=horizon, dt=dt,
                      problem=problem, early_stop=early_stop)
    return {**{f.name: getattr(result, f.name) for f in fields(result)}, "pid": os.getpid(),
            "cpu_s": time.thread_time() - started}
