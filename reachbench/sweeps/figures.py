"""A sweep's figures: each metric per group (box and strip), and value slices side by side.

``metrics.png`` has one panel per metric of the spec: a box per group (solver and the
swept parameters other than seeds) with every cell drawn on top as a point, so five
seeds are seen as five numbers and not only as a box. ``slices.png`` puts the scored
solver's value at tau = T on the system's plot plane (Air3D: x3 = pi/2) next to each
other, one panel per group (its first cell), with the solver's BRT boundary (solid)
and the reference's (dashed): the DeepReach paper's Fig. 2, left panel, for the
activation study.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from reachbench.sweeps.spec import SweepSpec

log = logging.getLogger(__name__)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def group_label(values, groups) -> str:
    return ", ".join(f"{g}={v}" for g, v in zip(groups, values)) or "all cells"


def plot_metrics(rows, spec: SweepSpec, path: Path) -> bool:
    """Box and strip plot per metric of :func:`reachbench.sweeps.aggregate.selected` rows."""
    from reachbench.reporting.figures import save_figure

    metrics = [m for m in spec.metrics if (rows["metric"] == m).any()]
    if not metrics:
        return False
    plt = _pyplot()
    keys = ["solver", *spec.groups]
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.2 * len(metrics) + 0.6, 3.6),
                             squeeze=False)
    rng = np.random.default_rng(0)  # jitter only: the same picture on every rebuild
    for ax, metric in zip(axes[0], metrics):
        part = rows[rows["metric"] == metric]
        labels, data = [], []
        for key, g in part.groupby(keys, sort=False):
            key = key if isinstance(key, tuple) else (key,)
            vals = np.array([float(v) for v in g["value"]], dtype=float)
            labels.append(group_label(key[1:], spec.groups) if len(part["solver"].unique()) == 1
                          else f"{key[0]}: {group_label(key[1:], spec.groups)}")
            data.append(vals[np.isfinite(vals)])
        ax.boxplot(data, widths=0.55, showfliers=False)
        for i, vals in enumerate(data, start=1):
            ax.scatter(i + rng.uniform(-0.12, 0.12, len(vals)), vals, s=14, zorder=3,
                       color="tab:blue", alpha=0.8)
        finite = np.concatenate([d for d in data if len(d)]) if any(len(d) for d in data) else []
        if len(finite) and np.all(finite > 0) and finite.max() > 10 * finite.min():
            ax.set_yscale("log")  # errors spanning decades (the activation study's MSE)
        ax.set_xticks(range(1, len(labels) + 1), labels, rotation=30, ha="right", fontsize=7)
        unit = part["unit"].iloc[0] if len(part) else ""
        tau = part["tau"].iloc[0] if len(part) else ""
        ax.set_title(metric + (f" @ tau={tau}" if tau else ""), fontsize=9)
        ax.set_ylabel(unit or "value", fontsize=8)
        ax.tick_params(axis="y", labelsize=7)
    fig.suptitle(f"{spec.name}: one point per cell", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    return True


def plot_slices(spec: SweepSpec, firsts: dict[str, Path], solver: str, reference: str | None,
                path: Path, system=None) -> bool:
    """The scored solver's V at tau = T on the plot plane, one panel per group.

    ``system`` is the cells' (default: built from ``spec.system``; a user's DeepReach class
    of ``--dynamics`` comes only from the cells' runs).

    ``firsts`` maps a group label to a finished cell folder of that group. Panels share
    one colour scale. Returns ``False`` (nothing written) when the cells hold no grid
    values for ``solver`` (above 4-D a network is not sampled on a grid).
    """
    from reachbench.core.systems import make_system
    from reachbench.core.value import ValueFunction
    from reachbench.reporting.figures import plot_plane, save_figure, slice_states

    panels = {}
    for label, folder in firsts.items():
        file = Path(folder) / solver / "value.npz"
        if not file.is_file():
            continue
        ref_file = Path(folder) / (reference or "") / "value.npz"
        panels[label] = (ValueFunction.load(file),
                         ValueFunction.load(ref_file) if reference and ref_file.is_file() else None)
    if not panels:
        return False
    first = next(iter(panels.values()))[0]
    if first.grid.ndim < 2:
        return False
    system = make_system(spec.system) if system is None else system
    fixed = plot_plane(system, first.grid)
    free, axes, states = slice_states(first.grid, fixed)
    tau = first.horizon
    images = {k: (vf.value(states, tau, outside="clamp"),
                  ref.value(states, tau, outside="clamp") if ref is not None else None)
              for k, (vf, ref) in panels.items()}
    vmax = max(float(np.nanmax(np.abs(v))) for v, _ in images.values()) or 1.0
    plt = _pyplot()
    fig, axs = plt.subplots(1, len(images), figsize=(3.6 * len(images) + 0.8, 3.4),
                            squeeze=False)
    names = system.axis_names
    for ax, (label, (values, ref)) in zip(axs[0], images.items()):
        mesh = ax.pcolormesh(axes[0], axes[1], values.T, shading="auto", cmap="RdBu",
                             vmin=-vmax, vmax=vmax)
        if np.nanmin(values) < 0 < np.nanmax(values):
            ax.contour(axes[0], axes[1], values.T, levels=[0.0], colors="k", linewidths=1.2)
        if ref is not None and np.nanmin(ref) < 0 < np.nanmax(ref):
            ax.contour(axes[0], axes[1], ref.T, levels=[0.0], colors="k", linewidths=1.0,
                       linestyles="dashed")
        ax.set_title(f"{solver}: {label}", fontsize=9)
        ax.set_xlabel(names[free[0]])
        ax.set_ylabel(names[free[1]])
        ax.set_aspect("equal" if not any(first.grid.periodic[d] for d in free) else "auto")
    fig.colorbar(mesh, ax=list(axs[0]), label="V", shrink=0.9)
    where = ", ".join(f"{names[d]}={v:.3g}" for d, v in fixed.items())
    fig.suptitle(f"V at tau={tau:g}" + (f" ({where})" if where else "")
                 + (f"; dashed: {reference}'s BRT boundary" if reference else ""), fontsize=9)
    save_figure(fig, path)
    plt.close(fig)
    return True

