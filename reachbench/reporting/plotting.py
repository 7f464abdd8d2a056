"""What every figure shares: headless pyplot, atomic PNGs, the plot plane and its slice.

Every figure is a small PNG written atomically without volatile metadata, so a
rerun with the same numbers gives the same bytes. Colours of the BRT overlay
follow the DeepReach paper (Fig. 1): overlap in green, disagreement in pink
(dark pink: the reference's set the solver misses, false-safe in an avoid problem and
false-unreach in a reach problem; light pink: the reverse).
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np

OVERLAP, FALSE_SAFE, FALSE_UNSAFE = "#4caf50", "#d6246e", "#f6a5c8"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def slice_states(grid, fixed: Mapping[int, float], resolution: int | None = None):
    """States on the plane through ``fixed`` (axis -> value) spanned by the free axes."""
    free = [d for d in range(grid.ndim) if d not in fixed]
    axes = [grid.axes[d] if resolution is None else
            np.linspace(grid.lo[d], grid.hi[d], resolution, endpoint=not grid.periodic[d])
            for d in free]
    mesh = np.meshgrid(*axes, indexing="ij")
    states = np.empty(mesh[0].shape + (grid.ndim,))
    for d, m in zip(free, mesh):
        states[..., d] = m
    for d, v in fixed.items():
        states[..., d] = v
    return free, axes, states


def plot_plane(system, grid) -> dict[int, float]:
    """Fixed axes of the default figure: the system's plot slice, then domain centres
    for any axis beyond the first two free ones."""
    fixed = {d: v for d, v in system.plot_slice.items() if d < grid.ndim}
    free = [d for d in range(grid.ndim) if d not in fixed]
    for d in free[2:]:
        fixed[d] = 0.5 * (grid.lo[d] + grid.hi[d])
    return dict(sorted(fixed.items()))


def save_figure(fig, path: str | os.PathLike, dpi: int = 110) -> None:
    from reachbench.core.io import atomic_open

    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=dpi, metadata={"Software": None}, bbox_inches="tight")


def _where(system, fixed: Mapping[int, float]) -> str:
    return ", ".join(f"{system.axis_names[d]}={v:.3g}" for d, v in fixed.items())
