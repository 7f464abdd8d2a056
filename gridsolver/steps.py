"""How many time steps a solve takes, and about how long, known before it starts.

The CFL rule (:mod:`reachbench.core.cfl`) fixes the step before the first step, so the
step count (and, at a measured rate, the time) of a solve is known up front. A system
whose speeds are absurd (``--set v_e=1e9``) would otherwise run for hours before anything
said so.
"""

from __future__ import annotations

import math

from reachbench.core.cfl import count_steps
from reachbench.core.errors import ResourceError

from .generic import numpy_bounds

#: Default limit on the steps of one solve (Air3D on 101^3 takes 650).
DEFAULT_MAX_STEPS = 100_000

#: Nanoseconds per node and Runge-Kutta stage of the fused kernel on a 3-D problem,
#: float64, 2 cores (Air3D 101^3, reports/BENCHMARKS.md: e.g. very_high 20.1 s for
#: 650 steps x 3 stages x 1.03 M nodes). The cost grows about linearly with the
#: dimension (one stencil per axis); float32 is about twice as fast.
NS_PER_NODE_STAGE_3D = {"first": 3.0, "eno2": 4.3, "weno3": 6.9, "weno5": 10.0}


def estimated_seconds(grid, settings, steps: int) -> float:
    """Wall time of ``steps`` steps at the rate measured on 2 cores."""
    ns = NS_PER_NODE_STAGE_3D[settings.scheme] * grid.ndim / 3
    if settings.dtype == "float32":
        ns /= 2
    return steps * settings.rk_order * grid.size * ns * 1e-9


def check_steps(system, grid, times, settings, max_steps: int | None = None) -> int:
    """The step count; raise :class:`ResourceError` if it exceeds ``max_steps``."""
    limit = DEFAULT_MAX_STEPS if max_steps is None else int(max_steps)
    steps = count_steps(numpy_bounds(system), grid, times, settings.cfl)
    if steps > limit:
        what = "an unbounded number of" if not math.isfinite(steps) else f"{steps:,}"
        secs = "" if not math.isfinite(steps) else (
            f", about {_duration(estimated_seconds(grid, settings, steps))} on 2 cores")
        raise ResourceError(
            f"the CFL rule needs {what} time steps on this grid{secs}, over the limit of "
            f"{limit:,}; check --cfl, --horizon and the system's parameters (--set), use a coarser "
            f"--grid, or raise the limit with --max-steps")
    return steps


def _duration(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.0f} s"
    if seconds < 7200:
        return f"{seconds / 60:.0f} minutes"
    return f"{seconds / 3600:,.0f} hours"
