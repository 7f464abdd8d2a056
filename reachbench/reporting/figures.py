"""Figures of a run (matplotlib, headless): value slices, the paper's Fig. 1, errors, 3-D BRTs.

Every figure is a small PNG written atomically without volatile metadata, so a
rerun with the same numbers gives the same bytes. Colours of the BRT overlay
follow the DeepReach paper (Fig. 1): overlap in green, disagreement in pink
(dark pink: the reference's set the solver misses, false-safe in an avoid problem and
false-unreach in a reach problem; light pink: the reverse, false-unsafe or false-reach).
Shared helpers live in :mod:`reachbench.reporting.plotting`, rollout
figures in :mod:`reachbench.reporting.rollout_figures`.

One module over 300 lines: every figure here slices the same value functions the same
way (``_slices``, ``_overlay``), and ``run_figures`` is the one list of what a run draws.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

# plotting's names stay importable from here (other figure modules use them)
from reachbench.reporting.plotting import (FALSE_SAFE, FALSE_UNSAFE, OVERLAP, _pyplot,  # noqa: F401
                                           _where, plot_plane, save_figure, slice_states)
from reachbench.reporting.rollout_figures import plot_rollouts, plot_violations

log = logging.getLogger(__name__)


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


def _overlay(ax, axes, ref, app, free, grid, names,
             labels=("both BRTs", "false-safe", "false-unsafe")):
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
    ax.legend(handles=[Patch(color=c, label=t)
                       for c, t in zip((OVERLAP, FALSE_SAFE, FALSE_UNSAFE), labels)],
              loc="upper right", fontsize=6, framealpha=0.8)


def plot_value_comparison(ref, vf, system, path, *, tau: float | None = None,
                          names: tuple[str, str] = ("grid", "neural"),
                          labels=("both BRTs", "false-safe", "false-unsafe")) -> None:
    """The paper's Fig. 1: reference and solver value slices and their BRTs overlaid."""
    plt = _pyplot()
    tau = ref.horizon if tau is None else tau
    fixed, free, axes, vals = _slices({"ref": ref, "app": vf}, system, tau)
    axis_names = system.axis_names
    where = _where(system, fixed)
    if len(free) == 1:
        fig, ax = plt.subplots(figsize=(5.0, 3.4))
        ax.plot(axes[0], vals["ref"], "k-", label=names[0])
        ax.plot(axes[0], vals["app"], "--", color="tab:orange", label=names[1])
        ax.axhline(0.0, color="0.5", lw=0.6)
        ax.set_xlabel(axis_names[free[0]])
        ax.set_ylabel("V")
        ax.legend(fontsize=7)
    else:
        fig, axs = plt.subplots(1, 3, figsize=(12.0, 3.7), layout="constrained")
        vmax = float(np.nanmax(np.abs(vals["ref"]))) or 1.0
        for ax, key, name in ((axs[0], "ref", names[0]), (axs[1], "app", names[1])):
            _value_image(fig, ax, axes, vals[key], axis_names, free, ref.grid, vmax=vmax)
            ax.set_title(f"{name} V", fontsize=9)
        _overlay(axs[2], axes, vals["ref"], vals["app"], free, ref.grid, axis_names, labels)
        axs[2].set_title("sets: overlap green, disagreement pink", fontsize=9)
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
class _OnSlice:
    """A model with no values on the run's grid, seen through the grid's slice (figures)."""

    def __init__(self, model, grid, horizon: float) -> None:
        self.model, self.grid, self.horizon = model, grid, horizon

    def value(self, states, tau, outside="clamp"):
        flat = np.asarray(states, dtype=float).reshape(-1, states.shape[-1])
        return np.asarray(self.model.value(flat, tau), dtype=float).reshape(states.shape[:-1])


def _split_sides(system) -> tuple[str, str]:
    """The labels of the reference's set only and the solver's set only, by the sense."""
    from reachbench.evaluation.scoring.metrics import split_label, split_names

    danger, conservative, _ = split_names(system.mode)
    sides = (danger, conservative) if system.mode == "avoid" else (conservative, danger)
    return split_label(sides[0]), split_label(sides[1])


def _sampled_comparisons(out, system, models, reference, manifest, add) -> None:
    """Slices of each solver against a reference that lives on samples (a projection or a
    bound): the value function on the plot plane, evaluated there and nowhere else."""
    from reachbench.core.grid import Grid

    g = manifest["grid"]
    grid = Grid(tuple(g["lo"]), tuple(g["hi"]), tuple(g["shape"]), tuple(g["periodic"]))
    horizon = float((manifest.get("times") or [system.horizon])[-1])
    kind = (manifest.get("reference") or {}).get("kind")
    ref = _OnSlice(models[reference], grid, horizon)
    where = _where(system, plot_plane(system, grid))
    for name, model in models.items():
        if name == reference:
            continue
        labels = (("both sets", "the bound's set only", f"{name}'s set only")
                  if kind == "bounds" else ("both BRTs", *_split_sides(system)))
        plot_value_comparison(ref, _OnSlice(model, grid, horizon), system,
                              out / f"value_comparison_{name}.png", names=(reference, name),
                              labels=labels)
        colours = ("overlap green, pink where they differ (dark: the bound's set only, light: "
                   f"{name}'s only)" if kind == "bounds" else
                   "overlap green, disagreement pink (dark: {}, light: {})".format(
                       *_split_sides(system)))
        add(f"value_comparison_{name}.png",
            f"Value slices at tau = T ({where}) of the {reference} reference (left) and {name} "
            f"(middle), evaluated on the slice; their sets overlaid (right): {colours}.")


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
            missed, added = _split_sides(system)
            plot_value_comparison(ref, vf, system, out / f"value_comparison_{name}.png",
                                  names=(reference, name), labels=("both BRTs", missed, added))
            add(f"value_comparison_{name}.png",
                f"Value slices at tau = T ({where}) of {reference} (left) and {name} (middle); "
                "their BRTs overlaid (right): overlap green, disagreement pink "
                f"(dark: {missed}, light: {added}).")
            plot_error_map(ref, vf, system, out / f"error_map_{name}.png", name=name)
            add(f"error_map_{name}.png", f"Error of {name} against {reference} at tau = T: "
                "signed on the slice, largest absolute over the remaining axes.")
    if ref is None and models.get(reference) is not None and manifest.get("grid"):
        _sampled_comparisons(out, system, models, reference, manifest, add)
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
