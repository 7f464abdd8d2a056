"""The eps-against-volume figure of a one-pass run (Lin & Bansal, L4DC 2024, Fig. 2), and the
report's section on verification in the papers' own terms.

For every solver rolled out under ``--verification l4dc2024`` the evaluation saved the
curve ``k = 0 .. K`` (``outlier_curves/<solver>-<disturbance>.npz``, see
:mod:`reachbench.evaluation.certify.conformal`): the certified ``eps`` and the volume claimed at
the level that keeps at most ``k`` of the sample's violators. The figure draws volume
against ``eps`` with ``k`` marked, as their Fig. 2 does.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from reachbench.reporting.blocks import Heading, Paragraph, Table, fmt

log = logging.getLogger(__name__)

#: Metrics of the papers' protocols, in the order the report lists them.
PROTOCOL_METRICS = {
    "icra2023": ("delta_level", "delta_verified", "delta_rounds", "delta_samples",
                 "delta_epsilon", "delta_beta", "icra2023_learned_{w}_volume_pct",
                 "icra2023_recovered_{w}_volume_pct", "icra2023_recovered_{b}_rate_pct",
                 "icra2023_recovered_{b}_ucb_pct", "icra2023_mass_samples"),
    "l4dc2024": ("delta_samples", "delta_beta", "delta_outliers", "l4dc2024_certified_epsilon",
                 "delta_level", "delta_violators", "delta_kept_violators",
                 "l4dc2024_learned_{w}_volume_pct", "l4dc2024_assured_{w}_volume_pct"),
}
TITLES = {"icra2023": "Lin & Bansal, ICRA 2023: iterative delta-level recovery",
          "l4dc2024": "Lin & Bansal, L4DC 2024: outlier-robust (conformal) one pass"}


def run_figures(folder, system, models, reference, manifest) -> list[dict[str, str]]:
    """One eps-against-volume figure per saved curve; ``[]`` when the run saved none.

    The same signature as the other case-study figures
    (:func:`reachbench.reporting.stage.report_run` calls it).
    """
    from reachbench.evaluation.certify.protocols import CURVES

    out = []
    for path in sorted((Path(folder) / CURVES).glob("*.npz")):
        label = path.stem
        target = Path(folder) / "figures" / f"eps_volume_{label}.png"
        with np.load(path) as data:
            curve = {k: data[k] for k in data.files}
        plot_curve(curve, target, title=f"{system.name}: {label}")
        out.append({"path": f"figures/{target.name}", "caption": (
            f"Certified eps against the assured volume for {label} (L4DC 2024 Fig. 2): each "
            f"point allows k outliers (k = 0 at the left), N = {int(curve['n']):,}, beta = "
            f"{float(curve['beta']):g}. Each point is a certificate if k was fixed before the "
            "rollouts; picking the best point afterwards is not covered.")})
    return out


def plot_curve(curve: dict[str, Any], path: Path, title: str = "") -> None:
    """Volume (y) against eps (x, log scale), one marker per ``k``, ``k`` written beside a few."""
    from reachbench.reporting.plotting import _pyplot, save_figure

    plt = _pyplot()
    eps, vol, k = (np.asarray(curve[n], dtype=float) for n in ("epsilon", "volume_pct", "k"))
    fig, ax = plt.subplots(figsize=(5.2, 3.6))
    ax.plot(eps, vol, "-o", ms=3, color="#1f5fa8")
    for i in sorted({0, len(k) // 4, len(k) // 2, len(k) - 1}):
        if 0 <= i < len(k):
            ax.annotate(f"k={int(k[i])}", (eps[i], vol[i]), textcoords="offset points",
                        xytext=(4, -10), fontsize=8)
    ax.set_xscale("log")
    ax.set_xlabel("certified eps (share of the domain marked safe yet violating)")
    ax.set_ylabel("assured volume (% of the domain)")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, path)
    plt.close(fig)


def protocol_section(lookup, solvers, ev) -> list[Any]:
    """The run's numbers under ``--verification`` (none without a preset)."""
    preset = (ev.get("settings") or {}).get("verification")
    if preset not in PROTOCOL_METRICS:
        return []
    keys = sorted({(s, d) for (s, m, _, d) in lookup if m == "delta_level"},
                  key=lambda k: (solvers.index(k[0]) if k[0] in solvers else 99, k[1]))
    if not keys:
        return []
    names = []
    for pattern in PROTOCOL_METRICS[preset]:
        for w, b in (("safe", "violation"), ("reach", "failure")):
            name = pattern.format(w=w, b=b)
            if name not in names and any((s, name, "", d) in lookup for s, d in keys):
                names.append(name)
    rows = [[name] + [fmt(lookup.get((s, name, "", d))) for s, d in keys] for name in names]
    return [Heading(f"Verification in the papers' terms: {TITLES[preset]}"), Paragraph(
        "The run's numbers under the paper's protocol (--verification "
        f"{preset}); the papers' own numbers for their systems are in reports/BENCHMARKS.md."),
        Table(["metric"] + [f"{s} [{d}]" for s, d in keys], rows)]
