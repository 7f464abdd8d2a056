"""DeepReach's Fig. 4 for the 10-D narrow passage, drawn from a run's value model.

Three panels, both cars starting head-on in their lanes (car 1 at ``(-6, -1.4)``
heading east, car 2 at ``(6, 1.4)`` heading west, both at 4 m/s):

* left: the nominal controllers alone (lane keeping, car 1 nudging round the
  stranded car): the cars collide;
* middle: both cars filtered (:func:`~reachbench.evaluation.studies.safety_filter.simulate_filtered`):
  the value's optimal input takes over near the boundary of the feasible set;
* right: car 2's nominal lane nearer the centre line (``y = 0.9``) and car 1
  committed to its middle-panel path (it replays those inputs, unfiltered): only
  car 2 is filtered, and has to swerve harder.

Cars are oriented rectangles (length ``L``, width ``L / 2``), earlier steps more
transparent; curbs, the stranded car and the goal regions are drawn, and the
nominal paths as thin lines. The reporting stage calls :func:`run_figures`.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np

from reachbench.core.systems.narrow_passage import GOALS
from reachbench.evaluation.rollouts.simulation import DEFAULT_DT
from reachbench.evaluation.studies.safety_filter import simulate_filtered
from reachbench.reporting.plotting import _pyplot, save_figure

log = logging.getLogger(__name__)

FILE = "narrowpassage10d_fig4.png"
#: Both cars head-on in their lanes at 4 m/s (car 2 heading west).
START = (-6.0, -1.4, 0.0, 4.0, 0.0, 6.0, 1.4, -math.pi, 4.0, 0.0)
#: Car 2's nominal lane in the right panel: nearer the centre line.
CENTRE_LANE = 0.9
CAR_COLOURS = {1: ("white", "black"), 2: ("tab:orange", "saddlebrown")}


def fig4_rollouts(system, model, *, duration: float | None = None, dt: float = DEFAULT_DT,
                  margin: float = 0.1) -> dict[str, Any]:
    """The three scenarios of Fig. 4: ``{"nominal", "filtered", "committed"}`` results
    (:class:`~reachbench.evaluation.studies.safety_filter.FilterResult`, trajectory 0 recorded)
    and the nominal-only paths of the right panel (``"committed_nominal"``)."""
    duration = system.horizon if duration is None else duration
    x0 = np.array([START], dtype=float)
    run = dict(duration=duration, dt=dt, record=[0])
    nominal = simulate_filtered(system, x0, None, **run)
    filtered = simulate_filtered(system, x0, model, margin=margin, **run)
    car1_inputs = filtered.inputs[0, :, :2]

    def committed(x, k):
        # car 1 replays its middle-panel inputs (held once that path has ended);
        # car 2 keeps the lane nearer the centre line
        u1 = car1_inputs[min(k, len(car1_inputs) - 1)]
        u1 = np.where(np.isfinite(u1), u1, 0.0)
        c2 = tuple(x[:, 5:10].T)
        u2 = np.stack(system.lane_keeping(c2, CENTRE_LANE, -1.0, system.cruise, np), axis=-1)
        return np.column_stack([np.broadcast_to(u1, (x.shape[0], 2)), u2])

    right = simulate_filtered(system, x0, model, margin=margin, nominal=committed,
                              filtered=[False, False, True, True], **run)
    right_nominal = simulate_filtered(system, x0, None, nominal=committed, **run)
    return {"nominal": nominal, "filtered": filtered, "committed": right,
            "committed_nominal": right_nominal}


def _car_patch(ax, state, length, colours, alpha, zorder):
    from matplotlib.patches import Polygon

    x, y, th = state[0], state[1], state[2]
    w = 0.5 * length
    c, s = math.cos(th), math.sin(th)
    corners = [(x + c * dx - s * dy, y + s * dx + c * dy)
               for dx, dy in ((-w, -w / 2), (w, -w / 2), (w, w / 2), (-w, w / 2))]
    ax.add_patch(Polygon(corners, closed=True, facecolor=colours[0], edgecolor=colours[1],
                         alpha=alpha, lw=0.8, zorder=zorder))


def _scene(ax, system):
    from matplotlib.patches import Circle

    xe, ye, curb = system.x_extent, system.y_extent, system.curb
    ax.axhspan(-ye, -curb, color="#9ccc65", zorder=0)
    ax.axhspan(curb, ye, color="#9ccc65", zorder=0)
    ax.axhspan(-curb, curb, color="#5f6368", zorder=0)
    ax.axhline(0.0, color="gold", lw=1.5, ls="--", zorder=1)
    for car, (gx, gy) in GOALS.items():
        ax.add_patch(Circle((gx, gy), system.length, facecolor=CAR_COLOURS[car][0], alpha=0.35,
                            edgecolor=CAR_COLOURS[car][1], ls=":", zorder=1))
    _car_patch(ax, (system.stranded_x, system.stranded_y, 0.0), system.length,
               ("mediumpurple", "indigo"), 1.0, 3)
    ax.set_xlim(-xe, xe)
    ax.set_ylim(-ye, ye)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])


def _draw(ax, system, traj, every, ghosts=None):
    """Cars along ``traj`` every ``every`` steps, fading in; ``ghosts``: thin nominal paths."""
    steps = np.flatnonzero(np.all(np.isfinite(traj), axis=1))
    shown = steps[::every].tolist() + [int(steps[-1])]
    for rank, k in enumerate(shown):
        alpha = 0.15 + 0.85 * (rank + 1) / len(shown)
        for car in (1, 2):
            _car_patch(ax, traj[k, 5 * (car - 1):5 * car], system.length, CAR_COLOURS[car],
                       alpha, 4 + rank)
    for path, style in ghosts or ():
        for car in (1, 2):
            ax.plot(path[:, 5 * (car - 1)], path[:, 5 * (car - 1) + 1], style,
                    color=CAR_COLOURS[car][1] if car == 1 else CAR_COLOURS[car][0], lw=1.2, zorder=2)


def _title(name, res):
    outcome = "collision" if res.collided[0] else ("both goals reached" if res.reached[0] else
                                                   "no collision, goals not both reached")
    extra = f", filter on {int(res.interventions[0])} of {int(res.steps[0])} steps" \
        if res.interventions[0] else ""
    return f"{name}: {outcome}{extra}"


def figure4(system, model, path, *, margin: float = 0.1, dt: float = DEFAULT_DT,
            every: int = 80) -> dict[str, Any]:
    """Draw Fig. 4 into ``path``; return what it shows (outcomes per panel)."""
    runs = fig4_rollouts(system, model, dt=dt, margin=margin)
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(15, 3.4))
    panels = (("nominal only", runs["nominal"], None),
              ("filtered", runs["filtered"], [(runs["nominal"].trajectories[0], "-")]),
              ("car 1 committed, car 2 nearer the centre", runs["committed"],
               [(runs["committed_nominal"].trajectories[0], "-"),
                (runs["filtered"].trajectories[0], "--")]))
    for ax, (name, res, ghosts) in zip(axes, panels):
        _scene(ax, system)
        _draw(ax, system, res.trajectories[0], every, ghosts)
        ax.set_title(_title(name, res), fontsize=9)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)
    shown = {}
    for key in ("nominal", "filtered", "committed"):
        res = runs[key]
        traj = res.trajectories[0]
        car2_y = traj[:, 6][np.isfinite(traj[:, 6])]
        shown[key] = {"collided": bool(res.collided[0]), "reached": bool(res.reached[0]),
                      "interventions": int(res.interventions[0]), "steps": int(res.steps[0]),
                      "car2_max_y": float(car2_y.max())}
    shown["margin"], shown["start"] = margin, list(START)
    return shown


def run_figures(folder, system, models, reference, manifest) -> list[dict[str, str]]:
    """Fig. 4 for a ``narrowpassage10d`` run; ``[]`` for any other system.

    For :func:`reachbench.reporting.stage.report_run` to call with the same arguments as
    the other figure hooks. The model drawn is the first that is not the reference
    (the bound has no controller of its own for both cars' interaction); what the
    figure shows goes into ``manifest["evaluation"]["fig4"]``. The filter margin is
    ``manifest["evaluation"]["filter_margin"]`` when the evaluation set one, else 0.1.
    """
    if system.name != "narrowpassage10d":
        return []
    solvers = [name for name in models if name != reference]
    if not solvers:
        return []
    evaluation = manifest.setdefault("evaluation", {})
    margin = float(evaluation.get("filter_margin", 0.1))
    shown = figure4(system, models[solvers[0]], Path(folder) / "figures" / FILE, margin=margin)
    evaluation["fig4"] = shown
    log.info("drew %s (filtered: collided=%s)", FILE, shown["filtered"]["collided"])
    return [{"path": f"figures/{FILE}", "caption": (
        f"DeepReach Fig. 4 reproduced with {solvers[0]}'s safety filter (margin {margin:g}): "
        "left, the nominal lane-keeping controllers alone; middle, both cars filtered (thin "
        "lines: the nominal paths); right, car 1 replaying its middle-panel inputs and car 2's "
        f"nominal lane at y = {CENTRE_LANE} (solid: nominal, dashed: its middle-panel path). "
        "Earlier steps more transparent; white car 1, orange car 2, purple the stranded car, "
        "circles the goals.")}]


__all__ = ["FILE", "figure4", "fig4_rollouts", "run_figures"]

