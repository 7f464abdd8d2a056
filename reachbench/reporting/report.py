"""``report.md`` and a self-contained ``report.html`` for a run folder.

A report is built from what the folder holds, never by recomputing: the metric
table (``metrics.csv`` or the rows in memory), ``manifest.json`` and the PNG
figures under ``figures/``. Its blocks and their rendering are in
:mod:`reachbench.reporting.blocks`, the rollout section in
:mod:`reachbench.reporting.rollout_report`.

One module over 300 lines: the headline, setup and reference sections read the same
metric lookup and manifest, and reading a folder back (``load_run``, ``rebuild``) is the
other half of writing it.
"""

from __future__ import annotations

import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.io import write_text
from reachbench.reporting.blocks import (Bullets, Figure, Heading, Paragraph, Report,  # noqa: F401
                                         Table, fmt, to_html, to_markdown)
from reachbench.evaluation.rollouts.outcomes import TERMS
from reachbench.evaluation.scoring.metrics import split_label, split_names
from reachbench.reporting.conformal_figure import protocol_section
from reachbench.reporting.rollout_report import rollout_section
from reachbench.reporting.split import SPLIT_DEFINITION, current_names, frame_sense

log = logging.getLogger(__name__)

VALUE_METRICS = ("mse", "mae", "max_error", "band_mse", "band_mae", "band_max_error")
BRT_METRICS = ("volume_error_pct", "false_safe_pct", "false_unsafe_pct", "false_reach_pct",
               "false_unreach_pct", "iou", "volume_difference_pct")
BOUND_METRICS = ("bound_certain_error_pct", "bound_certain_error_ucb95_pct",
                 "bound_certain_error_of_set_pct", "bound_set_pct", "three_way_region_pct",
                 "three_way_tested", "three_way_consistent_pct", "three_way_escaped_pct",
                 "three_way_escaped_own_pct", "three_way_escaped_bound_pct",
                 "three_way_unverified_pct")
#: The report's definitions; the volume split's (by sense, SPLIT_DEFINITION) goes second.
DEFINITIONS = [
    "Volumes are percentages of the domain: every node of the uniform evaluation grid "
    "stands for one equal cell.",
    "Band metrics use the nodes with |V_ref| <= band width around the reference BRT boundary.",
    "Beyond the set at tau=0 (sampled states): the share of the domain in a solver's set "
    "{V <= 0} but not in the boundary condition's {V(x, 0) <= 0}; near 0 where the true set "
    "is much larger, the solver learnt its boundary condition and not the game.",
    "Against a bound B (a bound reference): certain errors are states beyond the bound's "
    "error bar e that the solver gets wrong -- inner bound: B < -e but marked safe; outer "
    "bound: B > e but marked inside (V <= 0) -- as a share of the domain and of the "
    "inner bound's set {B < -e} or of the solver's set {V <= 0}. e is the largest "
    "estimated error of a member grid near its zero level.",
    "Rollouts: forward Euler with step dt, inputs held over each step; the control comes from "
    "the solver's own gradient at time-to-go T - t, the worst-case disturbance from the "
    "reference value function ([reference]) or from the solver's own ([own]). A violation is "
    "min over the trajectory of l(x(t)) <= 0, the initial state included. Gradient queries "
    "see states clamped to the domain box; the dynamics use the true state.",
    "The violation-rate bound is the one-sided 95 % Clopper-Pearson upper bound. "
    "Conservatism: the share of uniformly drawn states with reference V > 0 that the solver "
    "marks unsafe.",
    "Delta-level recovery (Lin & Bansal 2023): rounds of N = ceil((2/eps)(ln(1/beta) + 1)) "
    "states marked safe beyond delta; delta is raised to the largest value among violators "
    "until a round has none. Verified: with confidence 1 - beta, at most eps of {V > delta} "
    "is unsafe.",
]


def _lookup(frame) -> dict[tuple[str, str, str, str], float]:
    from reachbench.reporting.tables import row_key

    return {row_key(r): r["value"] for r in frame.to_dict("records")}


def _solvers(frame) -> list[str]:
    return list(dict.fromkeys(str(s) for s in frame["solver"]))


# -- the content ---------------------------------------------------------------------------------
def _three_way_queries(summary: Mapping[str, Any]) -> str:
    """``"; queried: net raw"``: how the three-way rollouts asked each solver (``--query``)."""
    seen = [f"{name} {s['query']}" for name, s in (summary.get("solvers") or {}).items()
            if isinstance(s, Mapping) and s.get("query")]
    return f"; queried (--query): {', '.join(seen)}" if seen else ""


def _queries(ev: Mapping[str, Any]) -> str:
    """One line: where each solver's rollouts asked it about the state (``--query``), and
    whether the states were given (``--rollout-states``)."""
    seen: dict[str, str] = {}
    given = None
    for key, summary in (ev.get("rollouts") or {}).items():
        if isinstance(summary, Mapping) and summary.get("query"):
            seen.setdefault(key.split("/")[0], summary["query"])
            given = given or (summary.get("states_file") if summary.get("sample") == "given"
                              else None)
    if not seen:
        return ""
    words = {"raw": "raw (the state itself, neither recentred nor clamped into the box)",
             "recentred": "recentred (where the game allows; then clamped into the box)"}
    line = "Rollout queries (--query): " + "; ".join(
        f"{name} {words.get(q, q)}" for name, q in seen.items()) + "."
    if given:
        line += (" Initial states given by --rollout-states, not drawn; each state's "
                 f"outcome is in {given}.")
    return line


def build_report(frame, manifest: Mapping[str, Any], folder: Path) -> Report:
    """The blocks of a run's report from its metric table and manifest."""
    from reachbench.reporting.tables import by_solver, tau_text

    ev = manifest.get("evaluation") or {}
    system = manifest.get("system") or {}
    runs = [str(r) for r in frame["run"].dropna().unique()] if "run" in frame.columns else []
    name = runs[0] if runs else Path(folder).name
    rep = Report(f"reachbench run {name}: {system.get('name', '?')}")
    git = manifest.get("git") or {}
    versions = manifest.get("versions") or {}
    machine = manifest.get("machine") or {}
    rep.blocks.append(Paragraph(
        f"Created {manifest.get('created', '?')} with reachbench {versions.get('reachbench', '?')}"
        f" (commit {str(git.get('commit') or '?')[:10]}{', dirty' if git.get('dirty') else ''})"
        f" on {machine.get('processor', '?')}, {machine.get('cpu_count', '?')} CPUs."))
    if manifest.get("command"):
        rep.blocks.append(Paragraph(f"Command: `{manifest['command']}`"))
    if _queries(ev):  # how the rollouts asked each model: it decides their verdicts
        rep.blocks.append(Paragraph(_queries(ev)))
    if _nonfinite(ev):  # first: every number below depends on it
        rep.blocks.append(Paragraph(_nonfinite(ev)))
    lookup = _lookup(frame)
    solvers = _solvers(frame)
    ref = ev.get("reference")
    members = [s for s in solvers if ref and s.startswith(f"{ref}/")]  # a bound's low solves
    solvers = [s for s in solvers if s not in members]
    others = [s for s in solvers if s != ref]
    sense = frame_sense(frame)
    rep.blocks += _headline(lookup, solvers, ref, [tau_text(t) for t in ev.get("times", [])],
                            sense)
    rep.blocks += _setup(manifest, ev)
    taus = [tau_text(t) for t in ev.get("times", [])]
    if ref and others and taus:
        rep.blocks.append(Heading(f"Accuracy against the {ref} reference"))
        headers = ["metric"] + [f"{s} @ tau={t}" for s in others for t in taus]
        rows = []
        for metric in VALUE_METRICS + BRT_METRICS + BOUND_METRICS:
            cells = [lookup.get((s, metric, t, "")) for s in others for t in taus]
            if any(c is not None for c in cells):
                unit = " %" if metric.endswith("_pct") else ""
                rows.append([metric + unit] + [fmt(c) for c in cells])
        rep.blocks.append(Table(headers, rows))
        vols = [[s] + [fmt(lookup.get((s, m, taus[-1], "")))
                       for m in ("brt_volume_pct", "set_beyond_boundary_pct")] for s in solvers]
        rep.blocks.append(Table(["solver", f"BRT volume % @ tau={taus[-1]}",
                                 "of it beyond the set at tau=0, % of the domain"], vols))
        if ev.get("three_way"):
            rep.blocks.append(Paragraph(
                "Three-way region: states a solver marks unsafe where the inner bound is above "
                "its error bar, rolled out with the solver's and the bound's controller against "
                f"the solver's disturbance{_three_way_queries(ev['three_way'])}. Note: "
                f"{ev['three_way'].get('caveat', '')}."))
        shown: dict[tuple, str] = {}
        for key in members or [ref]:  # a bound's members carry its error bars
            own = tuple(lookup.get((key, m, t, "")) for m in REFERENCE_ERROR for t in taus)
            if own in shown and any(v is not None for v in own):  # the same low solve
                rep.blocks.append(Paragraph(f"{key}: the same low solve as {shown[own]}."))
                continue
            shown[own] = key
            rep.blocks += _reference_error(lookup, key, taus, ev.get("below_resolution"))
    rep.blocks += rollout_section(lookup, solvers, ev)
    rep.blocks += protocol_section(lookup, solvers, ev)  # --verification: the papers' terms
    listed = ev.get("figures") or [  # a folder from before figures were listed: take them all
        {"path": f"figures/{p.name}", "caption": p.stem.replace("_", " ")}
        for p in sorted((Path(folder) / "figures").glob("*.png"))]
    figs = [f for f in listed if (Path(folder) / f["path"]).is_file()]
    if figs:
        rep.blocks.append(Heading("Figures"))
        rep.blocks += [Figure(f["path"], f["caption"]) for f in figs]
    notes = ev.get("notes") or []
    if notes:
        rep.blocks += [Heading("Run notes"), Bullets(list(notes))]
    rep.blocks.append(Heading("All metrics"))
    cols, lines = by_solver(frame.to_dict("records"))
    rep.blocks.append(Table(["metric", "unit", *cols],
                            [[ln["metric"], str(ln["unit"] or "")] + [fmt(ln.get(c)) for c in cols]
                             for ln in lines]))
    rep.blocks += [Heading("Definitions"),
                   Bullets([DEFINITIONS[0], SPLIT_DEFINITION[sense], *DEFINITIONS[1:]])]
    return rep


def _nonfinite(ev) -> str:
    """The line on non-finite values (``evaluation.scoring.finite``); empty when every value is finite."""
    counts = ev.get("nonfinite") or {}
    bad = {n: c for n, c in counts.items() if c.get("nonfinite")}
    if not bad:
        return ""
    parts = [f"{n}: {c['nonfinite']:,} of {c['values']:,}"
             + (" -- PARTIAL, scored on its finite part only" if c.get("partial") else "")
             for n, c in bad.items()]
    return "Non-finite values (NaN or inf) on the evaluation set: " + "; ".join(parts) + "."


def _headline(lookup, solvers, ref, taus, sense: str = "avoid") -> list[Any]:
    """One line per solver: accuracy at tau = T and the verdict of its rollouts."""
    danger = split_names(sense)[0]
    t = taus[-1] if taus else ""
    bound = any(m == "bound_certain_error_pct" for (_, m, _, _) in lookup)
    rows = []
    for s in solvers:
        get = lambda m, tau="", d="reference": lookup.get((s, m, tau, d))  # noqa: E731
        sense = "avoid" if get("rollout_marked_safe") is not None else "reach"
        k, n = get(TERMS[sense]["failures"]), get(TERMS[sense]["marked"])
        rate, ucb = get(TERMS[sense]["rate"]), get(TERMS[sense]["ucb"])
        delta, ok = get("delta_level"), get("delta_verified")
        rows.append([
            s + (" (reference)" if s == ref else ""),
            *([f"{fmt(get('bound_certain_error_pct', t, ''))} "
               f"({fmt(get('bound_certain_error_ucb95_pct', t, ''))})"
               if get("bound_certain_error_pct", t, "") is not None else ""] if bound else
              [fmt(get("mse", t, "")), fmt(get("volume_error_pct", t, "")),
               fmt(get(danger, t, "")), fmt(get("iou", t, ""))]),
            f"{fmt(k)} / {fmt(n)}" if n is not None else "",
            f"{fmt(rate)} ({fmt(ucb)})"
            if n is not None else "",
            fmt(get("conservatism_pct")),
            (f"{fmt(delta)} ({'verified' if ok == 1 else 'not verified'})"
             if delta is not None else ""),
            fmt(get(TERMS[sense]["volume"])),
        ])
    if not rows:
        return []
    return [Heading("Summary"), Table(
        ["solver", *([f"certain errors % @ tau={t} (95 % UCB)"] if bound else
                     [f"MSE @ tau={t}", "BRT volume error %",
                      f"{split_label(danger)} % (dangerous)", "IoU"]),
         "failures / marked (avoid: violations / marked safe)", "rate % (95 % UCB)",
         "conservatism %", "delta", "recovered volume %"], rows,
        caption="Accuracy against the reference at tau = T; rollouts against the reference's "
                "worst-case disturbance.")]


def _setup(manifest, ev) -> list[Any]:
    system = manifest.get("system") or {}
    grid = manifest.get("grid") or {}
    params = ", ".join(f"{k} = {v}" for k, v in (system.get("parameters") or {}).items())
    settings = ev.get("settings") or {}
    timings = manifest.get("timings") or {}
    rows = [
        ["system", f"{system.get('name', '?')} ({params})"],
        ["grid" if (ev.get("set") or {}).get("kind") != "samples" else "grid (figure slices)",
         " x ".join(map(str, grid.get("shape", []))) +
         (f" on [{', '.join(fmt(v) for v in grid.get('lo', []))}] to "
          f"[{', '.join(fmt(v) for v in grid.get('hi', []))}]" if grid else "")],
        ["saved times", f"{len(manifest.get('times', []))} from 0 to "
                        f"{fmt((manifest.get('times') or [float('nan')])[-1])}"],
        ["solvers", ", ".join(manifest.get("solvers", []))],
        ["reference", _reference(manifest, ev)],
        ["evaluation set", _evaluation_set(ev.get("set") or {})],
    ]
    for name, record in (manifest.get("solver_records") or {}).items():
        kind = "trained model" if record.get("trained") else "deterministic solver"
        params = ", ".join(f"{k} {v}" for k, v in (record.get("parameters") or {}).items())
        rows.append([name, f"{kind}: {params}"])
    rows += _deepreach_run(manifest.get("deepreach_run"))
    rows += _model_card(manifest.get("model_card"))
    if settings:
        rows.append(["rollouts", f"{settings.get('sampling')} sampling, Euler dt "
                                 f"{settings.get('dt')}, disturbance {settings.get('disturbance')},"
                                 f" seed {settings.get('seed')}, delta recovery eps "
                                 f"{settings.get('epsilon')}, beta {settings.get('beta')}, up to "
                                 f"{settings.get('rounds')} rounds"])
        rows.append(["band width", str(settings.get("band_width"))])
    if timings:
        rows.append(["wall time", ", ".join(f"{k} {float(v):.1f} s" for k, v in timings.items())])
    return [Heading("Setup"), Table(["", ""], rows)]


def _deepreach_run(run) -> list[list[str]]:
    """Setup rows of a DeepReach run folder: where, which class, the training options."""
    if not run:
        return []
    norm = run.get("normalisation") or {}
    options = run.get("training_options") or {}
    return [["DeepReach run folder", f"{run.get('run_folder')} ({run.get('checkpoint_file')})"],
            ["dynamics class", f"{run.get('dynamics_class')} -> {run.get('system')}; "
                               + ", ".join(f"{k} {v}" for k, v in norm.items())],
            ["training options", ", ".join(f"{k} = {options[k]}" for k in sorted(options))]]


def _model_card(card) -> list[list[str]]:
    """Setup rows of the model card (``--card``, or the one a run folder implies): its top
    level, then one row per table, as ``key = value`` pairs."""
    if not card:
        return []
    def pairs(table):
        return ", ".join(f"{k} = {v}" for k, v in table.items() if not isinstance(v, dict))

    rows = [["model card", pairs(card)]]
    rows += [[f"model card [{name}]", pairs(table)] for name, table in card.items()
             if isinstance(table, dict)]
    return rows


REFERENCE_ERROR = ("reference_value_rms", "reference_band_rms", "reference_band_max",
                   "reference_zero_level_rms", "reference_zero_level_max",
                   "reference_volume_uncertainty_pct", "reference_order",
                   "reference_zero_level_order")


def _reference_error(lookup, ref, taus, flags) -> list[Any]:
    """The reference's own error bar, and the solver metrics below its resolution."""
    rows = [[m] + [fmt(lookup.get((ref, m, t, ""))) for t in taus] for m in REFERENCE_ERROR
            if any(lookup.get((ref, m, t, "")) is not None for t in taus)]
    if not rows:
        return [Paragraph(f"The {ref} reference's own error was not estimated "
                          "(`--reference-check on` for a grid reference).")]
    out = [Heading(f"The {ref} reference's own error"),
           Paragraph("Estimated from solves on about 2/3 and 4/9 of the nodes per axis "
                     "(Richardson, safety factor 1.5; the zero-level rows at interpolated "
                     "points of the reference's zero level, with the observed order where "
                     "reliable, else 0.5; the metric details say which): an error bar on "
                     "the reference, not on the coarse solves."),
           Table(["metric"] + [f"@ tau={t}" for t in taus], rows)]
    if flags:
        out.append(Paragraph("**Below the reference's resolution** (the reference cannot tell "
                             "these numbers from zero):"))
        out.append(Bullets([f"{f['solver']} {f['metric']} @ tau={f['tau']:g}: {fmt(f['value'])} "
                            f"({f['reason']})" for f in flags]))
    return out


def _reference(manifest, ev) -> str:
    """The reference, its kind and what it can and cannot prove."""
    name = ev.get("reference")
    if not name:
        return "none"
    ref = manifest.get("reference")
    if not isinstance(ref, dict) or not ref.get("kind"):
        return str(name)
    return (f"{name} ({ref['kind']}) -- can prove: {ref.get('proves', '?')}; cannot prove: "
            f"{ref.get('cannot_prove', '?')}")


def _evaluation_set(info) -> str:
    if info.get("kind") == "samples":
        return (f"{int(info['n']):,} states drawn uniformly on the domain (seed {info.get('seed')});"
                " volume shares are estimates with 95 % intervals")
    if info.get("kind") == "nodes":
        return f"the grid's {int(info['n']):,} nodes"
    return "the grid's nodes"


def write_reports(folder: str | os.PathLike, frame, manifest: Mapping[str, Any]) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``folder`` (atomically)."""
    folder = Path(folder)
    rep = build_report(frame, manifest, folder)
    md, page = folder / "report.md", folder / "report.html"
    write_text(md, to_markdown(rep))
    write_text(page, to_html(rep, folder))
    log.info("wrote %s and %s", md, page)
    return md, page


def load_run(folder: str | os.PathLike):
    """``(metrics frame, manifest)`` of a finished run folder.

    Raises
    ------
    UsageError
        When the folder, its ``metrics.csv`` or ``manifest.json`` is missing or unreadable,
        or ``metrics.csv`` is not a run's metric table (see :func:`.tables.read_table`).
    """
    from reachbench.reporting.tables import RUN_COLUMNS, metrics_frame, read_table

    folder = Path(folder)
    if not folder.is_dir():
        raise UsageError(f"{folder}: no such run folder")
    for name in ("metrics.csv", "manifest.json"):
        if not (folder / name).is_file():
            raise UsageError(f"{folder}: not a run folder (no {name}); point at a folder "
                             "written by `reachbench run`")
    try:
        manifest = json.loads((folder / "manifest.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:  # binary: a decode error
        raise UsageError(f"{folder / 'manifest.json'}: unreadable ({exc})") from None
    if not isinstance(manifest, dict):
        raise UsageError(f"{folder / 'manifest.json'}: not a run manifest (a JSON object); "
                         "point at a folder written by `reachbench run`")
    raw = read_table(folder / "metrics.csv", RUN_COLUMNS)  # one-line errors, as above
    rows = [{k: v for k, v in r.items() if k == "value" or not _blank(v)}
            for r in raw.to_dict("records")]
    frame = metrics_frame(rows)
    return current_names(frame, frame_sense(frame, manifest)), manifest


def _blank(v: Any) -> bool:
    return v is None or (isinstance(v, float) and math.isnan(v))


def rebuild(folder: str | os.PathLike) -> tuple[Path, Path]:
    """Rebuild ``report.md`` and ``report.html`` of a saved run folder without recomputing."""
    frame, manifest = load_run(folder)
    return write_reports(folder, frame, manifest)


def missing_figures(folder: str | os.PathLike, manifest: Mapping[str, Any]) -> Sequence[str]:
    """Figures the manifest lists that the folder no longer holds."""
    ev = manifest.get("evaluation") or {}
    return [f["path"] for f in ev.get("figures", []) if not (Path(folder) / f["path"]).is_file()]
