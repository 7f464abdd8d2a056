"""Rollout figures: example trajectories (per vehicle for multi-vehicle systems) and the
initial states of violations over the reference BRT's shadow."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from reachbench.reporting.plotting import _pyplot, save_figure


def _position_axes(system) -> list[int]:
    return [d for d in range(system.state_dim) if d not in system.periodic_axes][:2]


def _target_contour(ax, system, pos, lims, fixed_values=None) -> None:
    """The target boundary ``l = 0`` on the plane of the position axes."""
    xs = [np.linspace(lo, hi, 241) for lo, hi in lims]
    mesh = np.meshgrid(*xs, indexing="ij")
    comps = [np.zeros_like(mesh[0]) + (fixed_values or {}).get(d, 0.0)
             for d in range(system.state_dim)]
    for d, m in zip(pos, mesh):
        comps[d] = m
    lval = np.asarray(system.target(tuple(comps), np), dtype=float)
    if np.nanmin(lval) < 0 < np.nanmax(lval):
        ax.contourf(xs[0], xs[1], lval.T, levels=[np.nanmin(lval) - 1, 0.0], colors=["0.25"],
                    alpha=0.35)
        ax.contour(xs[0], xs[1], lval.T, levels=[0.0], colors="k", linewidths=1.0)


def _vehicle_paths(ax, system, traj, violated) -> None:
    """Each vehicle's path in the shared plane: one line style per vehicle, one colour per
    rollout outcome (the target of a multi-vehicle game lives in the joint space)."""
    styles = ["-", "--", ":", "-."]
    dom = system.domain
    (a, b) = next(iter(system.vehicles.values()))
    ax.add_patch(_pyplot().Rectangle((dom.lo[a], dom.lo[b]), dom.hi[a] - dom.lo[a],
                                     dom.hi[b] - dom.lo[b], fill=False, ls=":", ec="0.5", lw=0.8))
    for k, (name, (i, j)) in enumerate(system.vehicles.items()):
        style = styles[k % len(styles)]
        for n, (tr, bad) in enumerate(zip(traj, violated)):
            color = "tab:red" if bad else "tab:blue"
            ax.plot(tr[:, i], tr[:, j], style, color=color, lw=0.9, alpha=0.8,
                    label=name if n == 0 else None)
            ax.plot(tr[0, i], tr[0, j], "o", color=color, ms=3)
            ax.plot(tr[-1, i], tr[-1, j], "x", color=color, ms=4)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_aspect("equal")


def plot_rollouts(system, examples: Mapping[str, np.ndarray], path, *, title: str = "") -> None:
    """Example closed-loop trajectories with the target set (violators in red)."""
    plt = _pyplot()
    traj, violated = examples["trajectories"], np.asarray(examples["violated"], dtype=bool)
    dt = float(examples.get("dt", 1.0))
    pos = _position_axes(system)
    dom = system.domain
    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    if getattr(system, "vehicles", None):
        _vehicle_paths(ax, system, traj, violated)
    elif len(pos) >= 2:
        lims = [(min(dom.lo[d], np.nanmin(traj[..., d])), max(dom.hi[d], np.nanmax(traj[..., d])))
                for d in pos]
        _target_contour(ax, system, pos, lims)
        ax.add_patch(_pyplot().Rectangle((dom.lo[pos[0]], dom.lo[pos[1]]),
                                         dom.hi[pos[0]] - dom.lo[pos[0]],
                                         dom.hi[pos[1]] - dom.lo[pos[1]], fill=False, ls=":",
                                         ec="0.5", lw=0.8))
        for tr, bad in zip(traj, violated):
            color = "tab:red" if bad else "tab:blue"
            ax.plot(tr[:, pos[0]], tr[:, pos[1]], color=color, lw=0.9, alpha=0.85)
            ax.plot(tr[0, pos[0]], tr[0, pos[1]], "o", color=color, ms=3)
            ax.plot(tr[-1, pos[0]], tr[-1, pos[1]], "x", color=color, ms=4)
        ax.set_xlabel(system.axis_names[pos[0]])
        ax.set_ylabel(system.axis_names[pos[1]])
        ax.set_aspect("equal")
    else:
        t = dt * np.arange(traj.shape[1])
        d = pos[0] if pos else 0
        for tr, bad in zip(traj, violated):
            ax.plot(t, tr[:, d], color="tab:red" if bad else "tab:blue", lw=0.9)
        ax.set_xlabel("t")
        ax.set_ylabel(system.axis_names[d])
    ax.set_title(title or f"{system.name}: example rollouts (o start, x end; red: violation)",
                 fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def plot_violations(system, rollouts: Mapping[str, np.ndarray], path, *, ref=None,
                    title: str = "") -> None:
    """Initial states of the violating rollouts, over the projection of the reference BRT."""
    plt = _pyplot()
    x0, bad = rollouts["x0"], np.asarray(rollouts["violated"], dtype=bool)
    pos = _position_axes(system)
    dom = system.domain
    fig, ax = plt.subplots(figsize=(5.0, 4.2))
    if len(pos) >= 2:
        if ref is not None:
            final = ref.at(ref.horizon)
            other = tuple(d for d in range(final.ndim) if d not in pos)
            shadow = (final.min(axis=other) if other else final) <= 0
            ax.contourf(ref.grid.axes[pos[0]], ref.grid.axes[pos[1]], shadow.T.astype(float),
                        levels=[0.5, 1.5], colors=["0.85"])
            ax.contour(ref.grid.axes[pos[0]], ref.grid.axes[pos[1]], shadow.T.astype(float),
                       levels=[0.5], colors="0.5", linewidths=0.7)
        _target_contour(ax, system, pos, [(dom.lo[d], dom.hi[d]) for d in pos])
        if bad.any():
            rest = [d for d in range(system.state_dim) if d not in pos]
            style = dict(s=14, edgecolors="k", linewidths=0.3, zorder=3)
            if rest:  # colour by the first remaining axis (a heading: a cyclic map)
                sc = ax.scatter(x0[bad, pos[0]], x0[bad, pos[1]], c=x0[bad, rest[0]],
                                cmap="twilight", **style)
                fig.colorbar(sc, ax=ax, label=system.axis_names[rest[0]], shrink=0.85)
            else:
                ax.scatter(x0[bad, pos[0]], x0[bad, pos[1]], color="tab:red", **style)
        ax.set_xlim(dom.lo[pos[0]], dom.hi[pos[0]])
        ax.set_ylim(dom.lo[pos[1]], dom.hi[pos[1]])
        ax.set_xlabel(system.axis_names[pos[0]])
        ax.set_ylabel(system.axis_names[pos[1]])
        ax.set_aspect("equal")
    else:
        d = pos[0] if pos else 0
        ax.hist(x0[:, d], bins=60, color="0.8", label="marked safe")
        if bad.any():
            ax.hist(x0[bad, d], bins=60, color="tab:red", label="violating")
        ax.set_xlabel(system.axis_names[d])
        ax.legend(fontsize=7)
    ax.set_title(title or f"{int(bad.sum())} of {bad.size} marked-safe initial states violate "
                 "(grey: reference BRT projection)", fontsize=8)
    save_figure(fig, path)
    plt.close(fig)
