"""Estimate a solve's memory before allocating it, and refuse clearly if it will not fit."""

from __future__ import annotations

import numpy as np

from reachbench.core import resources
from reachbench.core.errors import ResourceError


def estimate_bytes(grid, settings, n_saved: int, generic: bool = False) -> int:
    """Peak bytes of a solve: saved slices, padded RK buffers and set-up temporaries."""
    item = np.dtype(settings.dtype).itemsize
    nodes = grid.size
    padded = int(np.prod([n + 2 * settings.ghost_width for n in grid.shape]))
    buffers = 2 if settings.rk_order == 1 else 3
    total = n_saved * nodes * item + buffers * padded * item
    total += 3 * nodes * 8  # float64 target, initial value and CFL rate during set-up
    if generic:
        # costates, non-constant bounds, dissipation sum, target, obstacle, and about
        # ndim + 2 temporaries of the system's own Hamiltonian formula
        total += (3 * grid.ndim + 5) * nodes * item
    return int(total)


def _fmt(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB"):
        if n < 1024 or unit == "PiB":
            return f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError


def check_memory(grid, settings, n_saved: int, *, generic: bool, limit: float | None) -> int:
    """Return the estimate; raise :class:`ResourceError` if it exceeds the limit."""
    need = estimate_bytes(grid, settings, n_saved, generic)
    if limit is None:
        avail, source = resources.available_memory()
        limit, where = 0.8 * avail, f"80% of {source}"
    else:
        where = "the given memory limit"
    if need > limit:
        shape = "x".join(map(str, grid.shape))
        raise ResourceError(
            f"grid {shape} with {n_saved} saved time(s) needs an estimated {_fmt(need)}, "
            f"over {_fmt(limit)} ({where}); use a smaller --grid, fewer --times, or --dtype float32"
        )
    return need
