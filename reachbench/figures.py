"""Figures (matplotlib, headless): value slices with the BRT boundary."""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np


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


def save_figure(fig, path: str | os.PathLike) -> None:
    from .io import atomic_open

    with atomic_open(path) as fh:
        fig.savefig(fh, format="png", dpi=110, metadata={"Software": None}, bbox_inches="tight")


def plot_value_slice(vf, system, path, tau: float | None = None, title: str = "") -> None:
    """V at ``tau`` (default: the horizon) on the system's plot slice, BRT boundary in black."""
    plt = _pyplot()
    tau = vf.horizon if tau is None else tau
    grid = vf.grid
    fixed = {d: v for d, v in system.plot_slice.items() if d < grid.ndim}
    free, axes, states = slice_states(grid, fixed)
    values = vf.value(states, tau, outside="clamp")
    names = system.axis_names
    fig, ax = plt.subplots(figsize=(4.6, 3.8))
    if len(free) == 1:
        ax.plot(axes[0], values, color="tab:blue")
        ax.axhline(0.0, color="k", lw=0.8)
        ax.fill_between(axes[0], values.min(), values.max(), where=values <= 0, color="tab:red",
                        alpha=0.15, label="BRT")
        ax.set_xlabel(names[free[0]])
        ax.set_ylabel("V")
    else:
        a0, a1 = axes[0], axes[1]
        mesh = ax.pcolormesh(a0, a1, values.T, shading="auto", cmap="RdBu")
        fig.colorbar(mesh, ax=ax, label="V")
        if values.min() < 0 < values.max():
            ax.contour(a0, a1, values.T, levels=[0.0], colors="k", linewidths=1.2)
        ax.set_xlabel(names[free[0]])
        ax.set_ylabel(names[free[1]])
        ax.set_aspect("equal" if not any(grid.periodic[d] for d in free) else "auto")
    where = ", ".join(f"{names[d]}={v:.3g}" for d, v in fixed.items())
    ax.set_title(f"{title} {system.name} tau={tau:g}" + (f" ({where})" if where else ""), fontsize=9)
    save_figure(fig, path)
    plt.close(fig)
