"""The size of a training, checked before it starts (as the grid checks its time steps).

A training's work is its steps times the points of each step. Above a limit
(``--max-point-steps``, default :data:`DEFAULT_MAX_POINT_STEPS`) the run is refused
in one line, with the count and an estimate of the time; a typo such as
``--neural-set prior_steps=1000000000`` would otherwise start a training of months.
The estimate comes from a measured cell of the ``sweep`` profile (see
:data:`CPU_SECONDS_PER_POINT_STEP`) and scales with the network's size; a GPU is
much faster, which the message says.
"""

from __future__ import annotations

from reachbench.core.errors import ResourceError, UsageError

#: About 10 times the largest published schedule (the paper profile of the 9-D game:
#: 160,000 steps of 65,000 points, 1.0e10).
DEFAULT_MAX_POINT_STEPS = 10**11
#: One CPU thread, a 3 x 128 network: the sweep profile's training of 4,000 steps of
#: 2,000 points took 337 s (neural/training/profiles.py, reports/BENCHMARKS.md "Sweeps").
CPU_SECONDS_PER_POINT_STEP = 337.0 / (4000 * 2000)
_REFERENCE_NET = 128 * 128 * 3


def point_steps(config) -> int:
    """Steps (warm-start, pretraining and curriculum) times points per step."""
    return int(config.total_steps) * int(config.points)


def cpu_seconds(config) -> float:
    """Estimated seconds of ``config``'s training on one CPU thread."""
    scale = config.width * config.width * config.depth / _REFERENCE_NET
    return point_steps(config) * CPU_SECONDS_PER_POINT_STEP * max(scale, 0.05)


def duration(seconds: float) -> str:
    """``seconds`` in the largest fitting unit (``"3.2 h"``, ``"41 days"``)."""
    for unit, size in (("years", 365 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= 2 * size:
            return f"{seconds / size:,.3g} {unit}"
    return f"{seconds:.0f} s"


def check_training_size(config, options) -> int:
    """Refuse a training whose steps x points exceed the limit; the work otherwise.

    Raises
    ------
    UsageError
        A limit that is not a positive integer.
    ResourceError
        Over the limit: one line with the count, the estimate and the fixes.
    """
    limit = options.get("max_point_steps")
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, int) or limit < 1):
        raise UsageError(f"--max-point-steps {limit!r}: must be a positive integer")
    limit = limit or DEFAULT_MAX_POINT_STEPS
    work = point_steps(config)
    if work > limit:
        raise ResourceError(
            f"neural: the training needs {config.total_steps:,} steps of {config.points:,} points "
            f"({work:.3g} point-steps), over the limit of {limit:.3g}; about "
            f"{duration(cpu_seconds(config))} on one CPU thread (a GPU is faster); check "
            "--neural-set (steps, pretrain_steps, prior_steps, points) or raise the limit "
            "with --max-point-steps")
    return work
