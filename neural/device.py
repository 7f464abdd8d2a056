"""Where a model runs: the torch device, the number of CPU threads, the allocator."""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import sys
from collections.abc import Iterator

import torch

from reachbench.core import threads as thread_policy
from reachbench.core.errors import UsageError

log = logging.getLogger(__name__)

_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
_allocator_tuned = False


def resolve_device(device: str) -> torch.device:
    """``cpu`` or ``cuda[:i]`` as a torch device, or a :class:`UsageError` saying why not."""
    text = str(device)
    if text != "cpu" and not text.startswith("cuda"):
        raise UsageError(f"--device {text!r}: choose cpu or cuda")
    if text.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {text}: CUDA is not available to torch {torch.__version__} "
                         "on this machine; use --device cpu")
    try:
        return torch.device(text)
    except RuntimeError:
        raise UsageError(f"--device {text!r}: not a valid torch device; use cpu or cuda") from None


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Use ``threads`` intra-op threads inside the block, restored afterwards.

    ``None`` is the run's automatic count, the free cores
    (:func:`reachbench.core.threads.threads`): torch's own default is every core, which
    on a busy machine leaves its threads waiting at each op's barrier for a descheduled
    one (reports/BENCHMARKS.md, "Threads on a busy machine (issue 27)").
    """
    want = thread_policy.threads(threads)
    before = torch.get_num_threads()
    if want == before:  # the common case inside a run: no call into the thread pool
        yield
        return
    torch.set_num_threads(want)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def keep_freed_memory(mmap_threshold: int = 64 << 20, trim_threshold: int = 256 << 20) -> bool:
    """Let glibc's malloc reuse freed CPU tensor memory instead of unmapping it.

    A training step allocates and frees dozens of tensors of a few megabytes (5,000
    points x 128 features). glibc serves blocks above its mmap threshold with fresh
    pages and unmaps them on free, so the kernel maps and zeroes them again every step:
    in a short Air3D ``quick`` training the kernel took 28 s of CPU time in a 40 s
    run. With blocks up to ``mmap_threshold`` kept in the heap (and ``trim_threshold``
    bytes of free heap kept mapped) a step takes 22.0 instead of 31.9 ms on two
    threads, with identical losses (``benchmarks/bench_neural_step.py``,
    reports/BENCHMARKS.md).

    Applied once per process, on Linux with glibc only, and not when the user set
    ``MALLOC_MMAP_THRESHOLD_`` or ``MALLOC_TRIM_THRESHOLD_`` (their choice wins) or
    ``REACHBENCH_KEEP_FREED_MEMORY=0``. Returns whether the thresholds are set.
    """
    global _allocator_tuned
    if _allocator_tuned:
        return True
    if (not sys.platform.startswith("linux") or os.environ.get("REACHBENCH_KEEP_FREED_MEMORY") == "0"
            or any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_"))):
        return False
    try:
        mallopt = ctypes.CDLL("libc.so.6").mallopt
    except (OSError, AttributeError):  # not glibc (musl, ...): leave the allocator alone
        return False
    ok = (mallopt(_M_MMAP_THRESHOLD, int(mmap_threshold)) == 1
          and mallopt(_M_TRIM_THRESHOLD, int(trim_threshold)) == 1)
    _allocator_tuned = ok
    log.debug("glibc malloc: mmap threshold %d, trim threshold %d (%s)", mmap_threshold,
              trim_threshold, "set" if ok else "refused")
    return ok
