"""DeepReach's Fig. 3 for the 9-D three-vehicle game, drawn from a run's models.

Left: the slice over the pursuer's position with the evaders at the configuration of
DeepReach's validation script (:data:`~reachbench.core.systems.collision9d.VALIDATION_SLICE`,
``tau = T``): the union of the pairwise BRTs ``{B <= 0}`` green, the three-way region
``{V <= 0} & {B > e}`` pink, the solver's BRT outlined. Middle and right: closed-loop
trajectories from a pursuer start inside the pink region and one just outside it, the
evaders steering with the solver's 9-D controller (solid) and with the pairwise
controller (dashed, the bound's gradient), the pursuer with the solver's own worst case
in both; an inset shows the minimum pairwise distance over time against ``beta``. The
solver is asked about the states as the run's rollouts ask it (``--query``: a model
reachbench did not train ``raw``, the project's own ``recentred``); the caption says which.

The reporting stage calls :func:`run_figures` (see its docstring).
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from reachbench.core.systems.collision9d import EVADER_1, EVADER_2, PURSUER, VALIDATION_SLICE
from reachbench.evaluation.rollouts.simulation import DEFAULT_DT, simulate
from reachbench.evaluation.rollouts.query import OWN_DEFAULT, query_mode, queried
from reachbench.evaluation.studies.three_way import QUERY_WORDS, region_mask
from reachbench.reporting.plotting import _pyplot, save_figure

log = logging.getLogger(__name__)

UNION, THREE_WAY = "#7cc47f", "#f08cc0"
VEHICLES = ((EVADER_1, "evader 1", "tab:blue"), (EVADER_2, "evader 2", "k"),
            (PURSUER, "pursuer", "tab:orange"))
FILE = "collision9d_fig3.png"


def slice_states(system, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The pursuer's positions on an ``n x n`` lattice of the domain, the rest fixed at
    :data:`VALIDATION_SLICE`: ``(axis values (n,), states (n, n, 9))``, ``[i, j]`` at
    ``(x7, x8) = (axis[i], axis[j])``."""
    lo, hi = system.domain.lo[PURSUER], system.domain.hi[PURSUER]
    axis = np.linspace(lo, hi, int(n))
    states = np.zeros((axis.size, axis.size, system.state_dim))
    for d, v in VALIDATION_SLICE.items():
        states[..., d] = v
    states[..., PURSUER], states[..., PURSUER + 1] = np.meshgrid(axis, axis, indexing="ij")
    return axis, states


def min_pair_distance(system, trajectory: np.ndarray) -> np.ndarray:
    """The smallest of the three pairwise distances at every step: ``(K + 1,)``."""
    return np.minimum.reduce(system.pair_distances(tuple(trajectory.T), np))


def _roll(system, x0, controller, solver, horizon, dt):
    res = simulate(system, x0, controller, solver, horizon=horizon, dt=dt,
                   record=range(x0.shape[0]), problem="brt", early_stop=False)
    return res.failed, res.trajectories


def choose_starts(system, solver, bound, states, inside, outside, *, horizon: float,
                  dt: float, candidates: int, seed: int = 0,
                  query: str = OWN_DEFAULT) -> dict[str, dict[str, Any]]:
    """Pick the two pursuer starts and roll them out with both evader controllers.

    ``inside``: the region state whose 9-D rollout collides (preferring one that the
    pairwise controller also fails from, then the deepest in the solver's BRT);
    ``outside``: a state next to the region (or, without one, next to the solver's BRT),
    marked safe by both, whose 9-D rollout escapes by the smallest margin. Up to
    ``candidates`` states of each kind are tried. ``query`` (``raw`` or ``recentred``) is
    how the rollouts ask the solver about the states, as in the three-way test.
    """
    rng = np.random.default_rng(seed)
    v = np.asarray(solver.value(states, horizon), dtype=float)
    field = queried(system, solver, query)  # as the three-way test and the rollouts ask it
    out: dict[str, dict[str, Any]] = {}
    for kind, mask in (("inside", inside), ("outside", outside)):
        idx = np.flatnonzero(mask)
        if not idx.size:
            continue
        idx = rng.permutation(idx)[:candidates]
        x0 = states[idx]
        f9, t9 = _roll(system, x0, field, field, horizon, dt)
        fp, tp = _roll(system, x0, bound, field, horizon, dt)
        margin = np.array([np.nanmin(min_pair_distance(system, t)) for t in t9]) - system.beta
        if kind == "inside":
            score = np.where(f9, 0.0, np.inf) - 0.5 * fp + 1e-3 * v[idx]
        else:
            score = np.where(~f9, margin, np.inf)
        best = int(np.argmin(score))
        if not np.isfinite(score[best]):
            continue
        out[kind] = {"x0": x0[best], "value": float(v[idx][best]),
                     "collides_9d": bool(f9[best]), "collides_pairwise": bool(fp[best]),
                     "trajectory_9d": t9[best], "trajectory_pairwise": tp[best]}
    return out


def _draw_slice(ax, system, axis, union, pink, v, starts):
    ext = [axis[0], axis[-1], axis[0], axis[-1]]
    img = np.ones(union.shape + (3,))
    for mask, color in ((union, UNION), (pink, THREE_WAY)):
        rgb = np.array([int(color[i:i + 2], 16) / 255 for i in (1, 3, 5)])
        img[mask] = rgb
    ax.imshow(np.transpose(img, (1, 0, 2)), origin="lower", extent=ext, interpolation="nearest")
    if np.nanmin(v) < 0 < np.nanmax(v):
        ax.contour(axis, axis, v.T, levels=[0.0], colors="0.2", linewidths=0.8)
    for base, label, color in VEHICLES[:2]:
        _vehicle(ax, VALIDATION_SLICE[base], VALIDATION_SLICE[base + 1],
                 VALIDATION_SLICE[base + 2], color, label)
    for kind, color in (("inside", "tab:purple"), ("outside", "0.45")):
        if kind in starts:
            x0 = starts[kind]["x0"]
            ax.plot(x0[PURSUER], x0[PURSUER + 1], "o", color=color, ms=6, mec="w",
                    label=f"pursuer start ({kind})")
    heading = VALIDATION_SLICE[PURSUER + 2]
    ax.set_title(f"pursuer heading {heading:.2f}\nunion of pairwise BRTs (green), "
                 "three-way region (pink)", fontsize=7)
    ax.set_xlabel("pursuer x7")
    ax.set_ylabel("pursuer x8")
    ax.set_aspect("equal")
    ax.legend(fontsize=6, loc="lower left")


def _vehicle(ax, x, y, heading, color, label=None, size=0.08):
    ax.annotate("", xy=(x + size * np.cos(heading), y + size * np.sin(heading)), xytext=(x, y),
                arrowprops={"arrowstyle": "-|>", "color": color, "lw": 1.2})
    ax.plot(x, y, "o", color=color, ms=4, label=label)


def _draw_trajectories(ax, system, start, kind, horizon, dt):
    for key, style in (("trajectory_9d", "-"), ("trajectory_pairwise", "--")):
        tr = start[key]
        for base, _, color in VEHICLES:
            ax.plot(tr[:, base], tr[:, base + 1], style, color=color, lw=1.0, alpha=0.9)
    for base, label, color in VEHICLES:
        _vehicle(ax, *start["x0"][base:base + 3], color, label)
    dom = system.domain
    ax.add_patch(_pyplot().Rectangle((dom.lo[0], dom.lo[1]), dom.hi[0] - dom.lo[0],
                                     dom.hi[1] - dom.lo[1], fill=False, ls=":", ec="0.5", lw=0.8))
    verdict = {True: "collision", False: "no collision"}
    ax.set_title(f"pursuer starts {kind} the pink region\n9-D controller: "
                 f"{verdict[start['collides_9d']]} (solid); pairwise: "
                 f"{verdict[start['collides_pairwise']]} (dashed)", fontsize=7)
    ax.set_aspect("equal")
    ax.legend(fontsize=6, loc="upper left")
    inset = ax.inset_axes([0.6, 0.05, 0.38, 0.3])
    for key, style in (("trajectory_9d", "-"), ("trajectory_pairwise", "--")):
        d = min_pair_distance(system, start[key])
        inset.plot(dt * np.arange(d.size), d, style, color="0.4", lw=1.0)
    inset.axhline(system.beta, color="tab:red", ls="--", lw=0.9)
    inset.set_xlim(0, horizon)
    inset.set_ylim(0, None)
    inset.tick_params(labelsize=5)
    inset.set_title("min pairwise distance vs t (red: beta)", fontsize=5)


def figure3(system, solver, bound, path, *, horizon: float, error_bar: float = 0.0,
            n: int = 101, candidates: int = 48, dt: float = DEFAULT_DT,
            query: str = OWN_DEFAULT) -> dict[str, Any]:
    """Draw Fig. 3 into ``path``; returns what it shows (shares of the slice, the starts).

    Parameters
    ----------
    system : Collision9D
        The game.
    solver : value function
        ``value`` and ``gradient``: its BRT, its 9-D controller and its pursuer.
    bound : BoundValue
        The pairwise inner bound (``value``, ``gradient``).
    path : path-like
        The PNG written.
    horizon : float
        ``T``, the slice's time-to-go and the rollouts' length.
    error_bar : float
        The bound's error bar ``e``: pink is ``{V <= 0} & {B > e}``.
    n : int
        Lattice points per axis of the slice.
    candidates : int
        Starts tried per trajectory panel.
    dt : float
        Euler step of the rollouts.
    query : str
        ``raw`` or ``recentred``: how the rollouts ask the solver (:func:`choose_starts`).
    """
    axis, states = slice_states(system, n)
    flat = states.reshape(-1, system.state_dim)
    v = np.asarray(solver.value(flat, horizon), dtype=float).reshape(axis.size, axis.size)
    b = np.asarray(bound.value(flat, horizon), dtype=float).reshape(axis.size, axis.size)
    union = b <= 0
    pink = region_mask(v, b, error_bar)
    # just outside the pink region; on a slice without one, just outside the solver's BRT
    # (the evaders barely escape either way)
    near = _dilate(pink if pink.any() else v <= 0, 2) & ~pink & (v > 0) & (b > 0)
    starts = choose_starts(system, solver, bound, flat, pink.ravel(), near.ravel(),
                           horizon=horizon, dt=dt, candidates=candidates, query=query)
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(13.5, 4.6))
    _draw_slice(axes[0], system, axis, union, pink, v, starts)
    for ax, kind in zip(axes[1:], ("inside", "outside")):
        if kind in starts:
            _draw_trajectories(ax, system, starts[kind], kind, horizon, dt)
        else:
            ax.text(0.5, 0.5, f"no start {kind} the pink region on this slice",
                    ha="center", va="center", fontsize=8, transform=ax.transAxes)
            ax.set_axis_off()
    save_figure(fig, path)
    plt.close(fig)
    return {"union_pct": 100.0 * float(union.mean()), "three_way_pct": 100.0 * float(pink.mean()),
            "error_bar": float(error_bar), "query": query,
            "starts": {k: {kk: vv for kk, vv in s.items() if not kk.startswith("trajectory")}
                       for k, s in starts.items()}}


def _dilate(mask: np.ndarray, cells: int) -> np.ndarray:
    """``mask`` grown by ``cells`` lattice cells (8-neighbourhood, edges not wrapped)."""
    out = mask.copy()
    for _ in range(cells):
        grown = out.copy()
        grown[1:] |= out[:-1]
        grown[:-1] |= out[1:]
        grown[:, 1:] |= out[:, :-1]
        grown[:, :-1] |= out[:, 1:]
        out = grown
    return out


def run_figures(folder, system, models, reference, manifest) -> list[dict[str, str]]:
    """Fig. 3 for a ``collision9d`` run against an inner bound; ``[]`` for any other run.

    For :func:`reachbench.reporting.stage.report_run` to call beside
    :func:`reachbench.reporting.figures.run_figures` with the same arguments
    (``ctx.staging, ctx.system, ctx.models, ctx.request.reference, ctx.manifest``) and
    to append the returned ``[{path, caption}]`` to the figure list. The solver drawn
    is the first model that is not the reference; the error bar is the one the
    three-way evaluation used (``manifest["evaluation"]["three_way"]["error_bar"]``),
    else 0; the solver is queried as the run's rollouts query it (``manifest["options"]``'s
    ``--query``, else ``raw`` for a foreign model). What the figure shows goes into
    ``manifest["evaluation"]["fig3"]``.
    """
    bound = models.get(reference) if reference else None
    if system.name != "collision9d" or getattr(bound, "side", None) != "inner":
        return []
    solvers = [name for name in models if name != reference]
    if not solvers:
        return []
    evaluation = manifest.setdefault("evaluation", {})
    e = float((evaluation.get("three_way") or {}).get("error_bar", 0.0))
    horizon = float((manifest.get("times") or [system.horizon])[-1])  # the run's T
    query = query_mode(manifest.get("options") or {}, solvers[0])
    shown = figure3(system, models[solvers[0]], bound, Path(folder) / "figures" / FILE,
                    horizon=horizon, error_bar=e, query=query)
    evaluation["fig3"] = shown
    log.info("drew %s (three-way region %.3g %% of the slice)", FILE, shown["three_way_pct"])
    return [{"path": f"figures/{FILE}", "caption": (
        f"DeepReach Fig. 3 reproduced for {solvers[0]}: the slice over the pursuer's position "
        "(evader 1 at (-0.4, 0) heading 0, evader 2 at (0.43, 0.33) heading -2.44, pursuer "
        f"heading -2.54, tau = T); union of the pairwise BRTs green, {solvers[0]} marks "
        f"unsafe beyond the union by more than its error bar ({e:.3g}) pink, {solvers[0]}'s "
        "BRT outlined. Middle/right: a pursuer start inside / just outside the pink region, "
        f"the evaders steering with {solvers[0]}'s 9-D controller (solid) and the pairwise "
        f"controller (dashed) against {solvers[0]}'s pursuer, {solvers[0]} queried "
        f"{QUERY_WORDS.get(query, query)}; insets: the minimum pairwise "
        "distance against beta. A rollout pits two given strategies; it proves nothing "
        "about all strategies.")}]
