"""Figures (matplotlib, headless): value slices, the paper's Fig. 1, errors, rollouts, 3-D BRTs.

Every figure is a small PNG written atomically without volatile metadata, so a
rerun with the same numbers gives the same bytes. Colours of the BRT overlay
follow the DeepReach paper (Fig. 1): overlap in green, disagreement in pink
(dark pink: false-safe, the reference BRT the solver misses; light pink:
false-unsafe).
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

log = logging.getLogger(__name__)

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


def plot_value_slice(vf, system, path, tau: float | None = None, title: str = "") -> None:
    """V at ``tau`` (default: the horizon) on the system's plot slice, BRT boundary in black."""
    plt = _pyplot()
    tau = vf.horizon if tau is None else tau
    grid = vf.grid
    fixed = plot_plane(system, grid)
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
        _value_image(fig, ax, axes, values, names, free, grid)
    where = _where(system, fixed)
    ax.set_title(f"{title} {system.name} tau={tau:g}" + (f" ({where})" if where else ""), fontsize=9)
    save_figure(fig, path)
    plt.close(fig)


def _value_image(fig, ax, axes, values, names, free, grid, vmax=None, label="V"):
    a0, a1 = axes[0], axes[1]
    vmax = vmax if vmax is not None else float(np.nanmax(np.abs(values))) or 1.0
    mesh = ax.pcolormesh(a0, a1, values.T, shading="auto", cmap="RdBu", vmin=-vmax, vmax=vmax)
    fig.colorbar(mesh, ax=ax, label=label, shrink=0.9)
    if np.nanmin(values) < 0 < np.nanmax(values):
        ax.contour(a0, a1, values.T, levels=[0.0], colors="k", linewidths=1.0)
    ax.set_xlabel(names[free[0]])
    ax.set_ylabel(names[free[1]])
    ax.set_aspect("equal" if not any(grid.periodic[d] for d in free) else "auto")


def _slices(vfs, system, tau):
    grid = next(iter(vfs.values())).grid
    fixed = plot_plane(system, grid)
    free, axes, states = slice_states(grid, fixed)
    return fixed, free, axes, {k: v.value(states, tau, outside="clamp") for k, v in vfs.items()}


def _overlay(ax, axes, ref, app, free, grid, names):
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    cat = np.zeros(ref.shape)
    cat[(ref <= 0) & (app <= 0)] = 1
    cat[(ref <= 0) & (app > 0)] = 2
    cat[(ref > 0) & (app <= 0)] = 3
    cmap = ListedColormap(["white", OVERLAP, FALSE_SAFE, FALSE_UNSAFE])
    ax.pcolormesh(axes[0], axes[1], cat.T, shading="auto", cmap=cmap, vmin=-0.5, vmax=3.5)
    ax.set_xlabel(names[free[0]])
    ax.set_ylabel(names[free[1]])
    ax.set_aspect("equal" if not any(grid.periodic[d] for d in free) else "auto")
    ax.legend(handles=[Patch(color=OVERLAP, label="both BRTs"),
                       Patch(color=FALSE_SAFE, label="false-safe"),
                       Patch(color=FALSE_UNSAFE, label="false-unsafe")],
              loc="upper right", fontsize=6, framealpha=0.8)


def plot_value_comparison(ref, vf, system, path, *, tau: float | None = None,
                          names: tuple[str, str] = ("grid", "neural")) -> None:
    """The paper's Fig. 1: reference and solver value slices and their BRTs overlaid."""
    plt = _pyplot()
    tau = ref.horizon if tau is None else tau
    fixed, free, axes, vals = _slices({"ref": ref, "app": vf}, system, tau)
    labels = system.axis_names
    where = _where(system, fixed)
    if len(free) == 1:
        fig, ax = plt.subplots(figsize=(5.0, 3.4))
        ax.plot(axes[0], vals["ref"], "k-", label=names[0])
        ax.plot(axes[0], vals["app"], "--", color="tab:orange", label=names[1])
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_xlabel(labels[free[0]])
        ax.set_ylabel("V")
        ax.legend(fontsize=7)
    else:
        fig, axs = plt.subplots(1, 3, figsize=(12.0, 3.7), layout="constrained")
        vmax = float(np.nanmax(np.abs(vals["ref"]))) or 1.0
        for ax, key, name in ((axs[0], "ref", names[0]), (axs[1], "app", names[1])):
            _value_image(fig, ax, axes, vals[key], labels, free, ref.grid, vmax=vmax)
            ax.set_title(f"{name} V", fontsize=9)
        _overlay(axs[2], axes, vals["ref"], vals["app"], free, ref.grid, labels)
        axs[2].set_title("BRTs: overlap green, disagreement pink", fontsize=9)
    fig.suptitle(f"{system.name}, tau={tau:g}" + (f", {where}" if where else ""), fontsize=10)
    save_figure(fig, path)
    plt.close(fig)


def plot_error_map(ref, vf, system, path, *, tau: float | None = None, name: str = "neural") -> None:
    """Signed error ``V - V_ref`` on the plot slice and the largest error over the other axes."""
    plt = _pyplot()
    tau = ref.horizon if tau is None else tau
    fixed, free, axes, vals = _slices({"ref": ref, "app": vf}, system, tau)
    labels = system.axis_names
    err = vals["app"] - vals["ref"]
    if len(free) == 1:
        fig, ax = plt.subplots(figsize=(5.0, 3.2))
        ax.plot(axes[0], err, color="tab:purple")
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_xlabel(labels[free[0]])
        ax.set_ylabel(f"V_{name} - V_ref")
    else:
        full = np.abs(vf.at(tau) - ref.at(tau))
        other = tuple(d for d in range(full.ndim) if d not in free[:2])
        fig, axs = plt.subplots(1, 2 if other else 1, figsize=(9.0 if other else 4.8, 3.7),
                                layout="constrained", squeeze=False)
        axs = axs[0]
        vmax = float(np.nanmax(np.abs(err))) or 1.0
        mesh = axs[0].pcolormesh(axes[0], axes[1], err.T, shading="auto", cmap="PuOr",
                                 vmin=-vmax, vmax=vmax)
        fig.colorbar(mesh, ax=axs[0], label=f"V_{name} - V_ref", shrink=0.9)
        for v, style in ((vals["ref"], "-"), (vals["app"], "--")):
            if np.nanmin(v) < 0 < np.nanmax(v):
                axs[0].contour(axes[0], axes[1], v.T, levels=[0.0], colors="k",
                               linewidths=0.8, linestyles=style)
        axs[0].set_title("signed error (BRT boundary: ref solid, solver dashed)", fontsize=8)
        if other:
            worst = full.max(axis=other)
            a0, a1 = ref.grid.axes[free[0]], ref.grid.axes[free[1]]
            mesh = axs[1].pcolormesh(a0, a1, worst.T, shading="auto", cmap="magma_r", vmin=0)
            fig.colorbar(mesh, ax=axs[1], label="|error|", shrink=0.9)
            axs[1].set_title("largest |error| over " + ", ".join(labels[d] for d in other),
                             fontsize=8)
        for ax in axs:
            ax.set_aspect("equal" if not any(ref.grid.periodic[d] for d in free) else "auto")
            ax.set_xlabel(labels[free[0]])
            ax.set_ylabel(labels[free[1]])
    where = _where(system, fixed)
    fig.suptitle(f"{name} vs reference, tau={tau:g}" + (f", {where}" if where else ""), fontsize=10)
    save_figure(fig, path)
    plt.close(fig)


def plot_training_loss(log_csv, path, title: str = "neural training") -> bool:
    """Loss (log scale) against step from a training log CSV; False when it has no loss."""
    import pandas as pd

    frame = pd.read_csv(log_csv)
    if "step" not in frame.columns or "loss" not in frame.columns or frame.empty:
        return False
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.4, 3.4))
    loss = frame["loss"].to_numpy(dtype=float)
    ax.semilogy(frame["step"], np.where(loss > 0, loss, np.nan), color="tab:blue", label="loss")
    for col, color in (("pde", "tab:green"), ("boundary", "tab:red")):
        if col in frame.columns:
            v = pd.to_numeric(frame[col], errors="coerce").to_numpy(dtype=float)
            if np.any(v > 0) and not np.allclose(v, loss, equal_nan=True):
                ax.semilogy(frame["step"], np.where(v > 0, v, np.nan), lw=0.8, color=color,
                            alpha=0.7, label=col)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    if "tau_max" in frame.columns:
        tw = ax.twinx()
        tw.plot(frame["step"], frame["tau_max"], color="0.6", lw=0.8, ls=":")
        tw.set_ylabel("curriculum tau_max", color="0.4")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=9)
    save_figure(fig, path)
    plt.close(fig)
    return True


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


def _surface(vf, tau):
    """Marching-cubes mesh of ``{V = 0}`` in state coordinates (periodic axes closed)."""
    from skimage.measure import marching_cubes

    vol = np.asarray(vf.at(tau), dtype=float)
    grid = vf.grid
    for d, per in enumerate(grid.periodic):
        if per:  # repeat the first slice at the end so the surface closes across the seam
            vol = np.concatenate([vol, np.take(vol, [0], axis=d)], axis=d)
    if not vol.min() < 0 < vol.max():
        return None
    step = max(1, max(grid.shape) // 60)
    verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=grid.spacings, step_size=step)
    return verts + np.asarray(grid.lo), faces


def plot_brt_surfaces(vfs: Mapping[str, Any], system, path, *, tau: float | None = None) -> bool:
    """The BRT ``{V <= 0}`` as a 3-D surface, one panel per solver (3-D systems only)."""
    if system.state_dim != 3 or not vfs:
        return False
    plt = _pyplot()
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(4.4 * len(vfs), 4.2))
    names = system.axis_names
    dom = system.domain
    for i, (name, vf) in enumerate(vfs.items()):
        ax = fig.add_subplot(1, len(vfs), i + 1, projection="3d")
        t = vf.horizon if tau is None else tau
        mesh = _surface(vf, t)
        if mesh is not None:
            verts, faces = mesh
            poly = Poly3DCollection(verts[faces], linewidths=0.0, alpha=0.9)
            normals = np.cross(verts[faces][:, 1] - verts[faces][:, 0],
                               verts[faces][:, 2] - verts[faces][:, 0])
            norm = np.linalg.norm(normals, axis=1, keepdims=True)
            shade = 0.35 + 0.65 * np.abs((normals / np.where(norm > 0, norm, 1.0)) @
                                         np.array([0.3, -0.4, 0.85]))
            base = np.array([0.84, 0.15, 0.43] if i else [0.2, 0.5, 0.8])
            colors = np.clip(shade[:, None] * base, 0, 1)
            poly.set_facecolor(colors)
            poly.set_edgecolor(colors)  # hides the hairline gaps between faces
            poly.set_linewidth(0.2)
            ax.add_collection3d(poly)
        ax.set_xlim(dom.lo[0], dom.hi[0])
        ax.set_ylim(dom.lo[1], dom.hi[1])
        ax.set_zlim(dom.lo[2], dom.hi[2])
        ax.set_xlabel(names[0], fontsize=8)
        ax.set_ylabel(names[1], fontsize=8)
        ax.set_zlabel(names[2], fontsize=8)
        ax.tick_params(labelsize=6)
        ax.view_init(elev=22, azim=-60)
        ax.set_title(f"{name} BRT, tau={t:g}", fontsize=9)
    save_figure(fig, path, dpi=90)
    plt.close(fig)
    return True


# -- all figures of a run -------------------------------------------------------------------------
def run_figures(folder: Path, system, values: Mapping[str, Any], models: Mapping[str, Any],
                reference: str, manifest: Mapping[str, Any]) -> list[dict[str, str]]:
    """Draw every figure of a run into ``folder/figures``; returns ``[{path, caption}]``."""
    folder = Path(folder)
    out = folder / "figures"
    made: list[dict[str, str]] = []

    def add(name: str, caption: str) -> None:
        made.append({"path": f"figures/{name}", "caption": caption})

    ref = values.get(reference)
    where = _where(system, plot_plane(system, ref.grid)) if ref is not None else ""
    if ref is not None:
        for name, vf in values.items():
            if name == reference or vf.grid.shape != ref.grid.shape:
                continue
            plot_value_comparison(ref, vf, system, out / f"value_comparison_{name}.png",
                                  names=(reference, name))
            add(f"value_comparison_{name}.png",
                f"Value slices at tau = T ({where}) of {reference} (left) and {name} (middle); "
                "their BRTs overlaid (right): overlap green, disagreement pink "
                "(dark: false-safe, light: false-unsafe).")
            plot_error_map(ref, vf, system, out / f"error_map_{name}.png", name=name)
            add(f"error_map_{name}.png", f"Error of {name} against {reference} at tau = T: "
                "signed on the slice, largest absolute over the remaining axes.")
    for log_csv in sorted(folder.glob("*/**/training_log.csv")):
        solver = log_csv.relative_to(folder).parts[0]
        fname = f"training_loss_{solver}.png"
        if plot_training_loss(log_csv, out / fname, title=f"{solver} training loss"):
            add(fname, f"Training loss of {solver} against the step (dotted: curriculum tau_max).")
    for npz in sorted((folder / "rollouts").glob("*-examples.npz")):
        key = npz.name[: -len("-examples.npz")]
        solver, _, dist = key.rpartition("-")
        with np.load(npz) as data:
            ex = {k: data[k] for k in data.files}
        plot_rollouts(system, ex, out / f"rollouts_{key}.png",
                      title=f"{solver} controller vs {dist} disturbance: example rollouts "
                            "(red: violation)")
        add(f"rollouts_{key}.png", f"Example closed-loop rollouts of the {solver} controller "
            f"against the worst-case disturbance from the {dist} value function; the target set "
            "is shaded (o start, x end, red: entered the target).")
    for npz in sorted((folder / "rollouts").glob("*.npz")):
        if npz.name.endswith("-examples.npz"):
            continue
        key = npz.stem
        solver, _, dist = key.rpartition("-")
        with np.load(npz) as data:
            ro = {"x0": data["x0"], "violated": data["violated"]}
        plot_violations(system, ro, out / f"violations_{key}.png", ref=ref,
                        title=f"{solver} ({dist} disturbance): {int(ro['violated'].sum())} of "
                              f"{ro['violated'].size} marked-safe initial states violate")
        add(f"violations_{key}.png", f"Initial states whose {solver} rollout entered the target "
            f"({dist} disturbance), over the projection of the reference BRT (grey).")
    if system.state_dim == 3 and values:
        order = {reference: values[reference]} if ref is not None else {}
        order.update({k: v for k, v in values.items() if k != reference})
        if plot_brt_surfaces(order, system, out / "brt_3d.png"):
            add("brt_3d.png", "The BRTs {V <= 0} at tau = T as 3-D surfaces (marching cubes): "
                + ", ".join(order) + ".")
    log.info("wrote %d figures to %s", len(made), out)
    return made
