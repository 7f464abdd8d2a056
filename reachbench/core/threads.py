"""How many CPU threads a run uses, and how its idle OpenMP threads wait.

On a loaded machine two torch threads ran a rollout step 4-5x slower than one: an
OpenMP barrier at the end of every matmul waits for the thread the kernel has
descheduled, while the waiting thread spins on the core that thread needs
(reports/BENCHMARKS.md, "Threads on a busy machine (issue 27)"). Two levers, both here:

* :func:`apply_wait_policy` -- on a busy machine, idle OpenMP threads sleep instead of
  spinning (on an idle one spinning is faster: the 2-thread grid solve took 1.32x as long
  with PASSIVE there, BENCHMARKS.md). torch's CPU
  wheel (its bundled ``libgomp``) and numba's ``omp`` threading layer (the system
  ``libgomp``) are GNU OpenMP, which reads ``OMP_WAIT_POLICY`` (and ``GOMP_SPINCOUNT``)
  once, when it loads: so this runs before torch or numba is imported, in the command
  line's :func:`~reachbench.cli.main` and in :mod:`reachbench.api`. ``KMP_BLOCKTIME`` is
  the Intel/LLVM ``libomp``'s counterpart, for a torch built against it.
* :func:`choose` -- without ``--threads``, a run uses the free cores: the CPUs this
  process may run on (its affinity) minus those other work keeps busy now
  (:func:`busy_cores`: ``/proc/stat`` sampled over a quarter second; not the 1-minute load
  average, which lags a minute and counts this process's own earlier commands: on an idle
  2-core machine it read 1.1-1.2 right after a command and halved the threads), at least one,
  decided once at the start of a run and recorded in its manifest. An explicit count
  (``--threads N``, else ``OMP_NUM_THREADS``, which torch's own default honours too) is
  used as given, with a warning when it exceeds the free cores.

Pure Python: importing this module imports neither torch nor numba.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from collections.abc import MutableMapping
from dataclasses import asdict, dataclass

log = logging.getLogger(__name__)

#: Set (each only when the user set none of them: their choice wins) before OpenMP loads.
WAIT_POLICY = {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}
#: Any of these in the environment is the user's own wait policy.
WAIT_VARIABLES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "KMP_BLOCKTIME")
#: What ``--help`` says the default of ``--threads`` is.
AUTO_TEXT = ("auto: $OMP_NUM_THREADS, else the free cores (CPU affinity minus the cores other "
             "work keeps busy now, at least 1)")

_current: ThreadChoice | None = None
_auto: int | None = None  # the free cores as the run's start found them
_late = False  # the policy was set after torch or numba had loaded: not in force there
#: ``(monotonic time, busy cores)`` :func:`apply_wait_policy` measured as the process
#: started, taken by the next :func:`choose` within :data:`START_REUSE_S` (a command line
#: run starts a moment later: no second quarter-second wait; an API call minutes after the
#: import measures afresh).
_at_start: tuple[float, float] | None = None
START_REUSE_S = 5.0


def apply_wait_policy(environ: MutableMapping[str, str] | None = None) -> dict[str, str]:
    """On a busy machine, let idle OpenMP threads sleep (``OMP_WAIT_POLICY=PASSIVE``),
    unless the user chose.

    Parameters
    ----------
    environ : mapping, optional
        The environment to change (``os.environ``).

    Returns
    -------
    dict
        The variables this call set: empty when the user set any of :data:`WAIT_VARIABLES`,
        when ``REACHBENCH_WAIT_POLICY=0``, or when every core of the affinity is free now
        (:func:`busy_cores`; ``REACHBENCH_WAIT_POLICY=passive`` sets it regardless).
    """
    global _late, _at_start
    env = os.environ if environ is None else environ
    mode = env.get("REACHBENCH_WAIT_POLICY", "auto")
    if mode == "0" or any(k in env for k in WAIT_VARIABLES):
        return {}
    if mode != "passive":  # auto: sleep only where another job holds a core now
        cores, busy = affinity(), busy_cores()
        if environ is None:
            _at_start = (time.monotonic(), busy)
        if free_cores(cores, busy) >= cores:
            return {}
    for key, value in WAIT_POLICY.items():
        env.setdefault(key, value)
    if environ is None and ("torch" in sys.modules or "numba" in sys.modules):
        _late = True  # libgomp read the environment when it loaded
        log.debug("OMP_WAIT_POLICY set after torch/numba loaded: not in force in this process")
    return dict(WAIT_POLICY)


def affinity() -> int:
    """The CPUs this process may run on (``os.sched_getaffinity``, else ``os.cpu_count``)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # macOS, Windows
        return max(1, os.cpu_count() or 1)


def load_average() -> float:
    """The 1-minute load average (0 where the platform has none)."""
    try:
        return float(os.getloadavg()[0])
    except (AttributeError, OSError):
        return 0.0


def _cpu_jiffies(cpus) -> dict[int, tuple[int, int]]:
    """``{cpu: (idle, total)}`` jiffies of the CPUs in ``cpus``, from ``/proc/stat``."""
    out = {}
    with open("/proc/stat") as fh:
        for line in fh:
            if line.startswith("cpu") and line[3:4].isdigit():
                name, *fields = line.split()
                cpu = int(name[3:])
                if cpu in cpus:
                    # user nice system idle iowait irq softirq steal: a VM's steal is busy
                    vals = [int(v) for v in fields[:8]]
                    out[cpu] = (vals[3] + vals[4], sum(vals))
    return out


def busy_cores(window: float = 0.25) -> float:
    """How many of this process's CPUs other work keeps busy now.

    Parameters
    ----------
    window : float
        Seconds between the two reads of ``/proc/stat``; this process sleeps in between, so
        what is busy is somebody else (a 100 Hz tick: 25 ticks a CPU).

    Returns
    -------
    float
        The busy share summed over the affinity's CPUs; the 1-minute load average where
        ``/proc/stat`` cannot be read (macOS, Windows).
    """
    try:
        cpus = os.sched_getaffinity(0)
        before = _cpu_jiffies(cpus)
        time.sleep(window)
        after = _cpu_jiffies(cpus)
    except (AttributeError, OSError, ValueError):
        return load_average()
    busy = 0.0
    for cpu, (idle, total) in after.items():
        idle0, total0 = before.get(cpu, (idle, total))
        if total > total0:
            busy += 1.0 - (idle - idle0) / (total - total0)
    return busy if after else load_average()


def free_cores(cores: int, load: float) -> int:
    """``cores - load`` rounded to the nearest integer, between 1 and ``cores``."""
    return max(1, min(int(cores), int(cores - load + 0.5)))


@dataclass(frozen=True)
class ThreadChoice:
    """The CPU threads of a run and why (recorded as the manifest's ``threads``)."""

    threads: int
    requested: int | None
    source: str
    affinity: int
    load: float
    free: int
    wait_policy: str

    @property
    def oversubscribed(self) -> bool:
        return self.threads > self.free

    def reason(self) -> str:
        """One line: the count, where it came from, the cores and the load."""
        where = {"--threads": f"--threads {self.requested}", "auto": "auto, the free cores",
                 "OMP_NUM_THREADS": f"OMP_NUM_THREADS={self.requested}"}[self.source]
        return (f"threads: {self.threads} ({where}: {self.free} of {self.affinity} cores free "
                f"at load {self.load:.2f}; OpenMP wait policy {self.wait_policy})")

    def to_dict(self) -> dict:
        return {**asdict(self), "reason": self.reason()}


def wait_policy_in_force() -> str:
    """The wait policy OpenMP loaded (or will load) with, in words."""
    policy = os.environ.get("OMP_WAIT_POLICY", "default (spin, then sleep)")
    if "GOMP_SPINCOUNT" in os.environ:
        policy += f", GOMP_SPINCOUNT={os.environ['GOMP_SPINCOUNT']}"
    if _late:
        policy += " (set after torch/numba loaded: not in force)"
    return policy


def env_threads(environ=None) -> int | None:
    """``OMP_NUM_THREADS`` as a count (its first entry), ``None`` when unset or not one."""
    text = (os.environ if environ is None else environ).get("OMP_NUM_THREADS", "")
    try:
        value = int(text.split(",")[0])
    except ValueError:
        return None
    return value if value >= 1 else None


def choose(requested: int | None = None, *, cores: int | None = None,
           load: float | None = None) -> ThreadChoice:
    """Decide the run's threads (once per run: later :func:`threads` calls reuse it).

    Parameters
    ----------
    requested : int, optional
        ``--threads``; ``None``: ``OMP_NUM_THREADS`` when set, else the free cores.
    cores, load : optional
        The affinity count and the busy cores (:func:`busy_cores`; measured when not given).

    Returns
    -------
    ThreadChoice
        Logged at DEBUG (a run notes it); a WARNING when more threads are asked than
        cores are free.
    """
    global _current, _auto, _at_start
    cores = affinity() if cores is None else int(cores)
    fresh = _at_start is not None and time.monotonic() - _at_start[0] <= START_REUSE_S
    if load is None:
        load = _at_start[1] if fresh else busy_cores()
    _at_start = None
    load = float(load)
    free = free_cores(cores, load)
    source = "--threads"
    if requested is None:
        requested = env_threads()
        source = "auto" if requested is None else "OMP_NUM_THREADS"
    count = free if requested is None else int(requested)
    choice = ThreadChoice(count, requested, source, cores, round(load, 2), free,
                          wait_policy_in_force())
    _current, _auto = choice, (count if source != "--threads" else
                                (env_threads() or free))
    log.debug("%s", choice.reason())  # a run notes it (harness.run.execute)
    if choice.oversubscribed:
        asked = (f"--threads {count}" if source == "--threads"
                 else f"OMP_NUM_THREADS={count}")
        log.warning("%s on a busy machine: %d of %d cores are free (load %.2f); OpenMP "
                    "threads then wait for descheduled ones (2 threads ran 4-5x slower per "
                    "step than 1); use --threads %d", asked, free, cores, load, free)
    return choice


def current() -> ThreadChoice | None:
    """The last :func:`choose` of this process (``None`` before any)."""
    return _current


def threads(requested: int | None = None) -> int:
    """``requested``, else the run's own count without ``--threads`` (``OMP_NUM_THREADS``
    or the free cores, chosen now if no run chose yet)."""
    if requested is not None:
        return int(requested)
    return choose(None).threads if _auto is None else _auto
