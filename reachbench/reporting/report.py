"""``report.md`` and a self-contained ``report.html`` for a run folder.

A report is built from what the folder holds, never by recomputing: the metric
table (``metrics.csv`` or the rows in memory), ``manifest.json`` and the PNG
figures under ``figures/``. The content is a list of blocks (heading, paragraph,
table, figure, list) rendered twice: to Markdown (figures linked) and to plain
HTML with the PNGs embedded as base64 (no template engine, no network).
"""

from __future__ import annotations

import base64
import html
import json
import logging
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.io import write_text

log = logging.getLogger(__name__)

VALUE_METRICS = ("mse", "mae", "max_error", "band_mse", "band_mae", "band_max_error")
BRT_METRICS = ("volume_error_pct", "false_safe_pct", "false_unsafe_pct", "iou",
               "volume_difference_pct")
BOUND_METRICS = ("bound_certain_error_pct", "bound_certain_error_ucb95_pct",
                 "bound_certain_error_of_set_pct", "bound_set_pct")
ROLLOUT_METRICS = (
    ("rollout_marked_safe", "marked safe"), ("rollout_violations", "violations"),
    ("rollout_start_in_target", "of which at t=0"), ("rollout_violation_rate_pct", "rate %"), ("rollout_violation_ucb_pct", "95 % UCB %"),
    ("conservatism_pct", "conservatism %"), ("rollout_left_domain_pct", "left box %"),
    ("rollout_time", "time s"))
DELTA_METRICS = (
    ("delta_level", "delta"), ("delta_verified", "verified"), ("delta_rounds", "rounds"),
    ("delta_samples", "N / round"), ("delta_epsilon", "epsilon"), ("delta_beta", "beta"),
    ("recovered_safe_volume_pct", "safe volume %"), ("recovered_false_safe_pct", "false-safe %"))

DEFINITIONS = [
    "Volumes are percentages of the domain: every node of the uniform evaluation grid "
    "stands for one equal cell.",
    "BRT = {V <= 0}; a state is marked safe when V(x, T) > 0. False-safe: truly unsafe "
    "(reference V <= 0) but marked safe, the dangerous error; false-unsafe: the reverse. "
    "BRT volume error = false-safe + false-unsafe (the DeepReach paper's definition). "
    "IoU = |both BRTs| / |either BRT|.",
    "Band metrics use the nodes with |V_ref| <= band width around the reference BRT boundary.",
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


# -- blocks --------------------------------------------------------------------------------------
@dataclass
class Heading:
    text: str
    level: int = 2


@dataclass
class Paragraph:
    text: str


@dataclass
class Bullets:
    items: list[str]


@dataclass
class Table:
    headers: list[str]
    rows: list[list[str]]
    caption: str = ""


@dataclass
class Figure:
    path: str  # relative to the run folder
    caption: str


@dataclass
class Report:
    title: str
    blocks: list[Any] = field(default_factory=list)


# -- formatting --------------------------------------------------------------------------------
def fmt(v: Any) -> str:
    """A number as a table shows it (4 significant digits, integers plain)."""
    if v is None:
        return ""
    if isinstance(v, str):
        return v
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    if math.isnan(f):
        return "–"
    if f == int(f) and abs(f) < 1e9:
        return str(int(f))
    if f != 0 and (abs(f) < 1e-3 or abs(f) >= 1e5):
        return f"{f:.3e}"
    return f"{f:.4g}"


def _lookup(frame) -> dict[tuple[str, str, str, str], float]:
    from reachbench.reporting.tables import row_key

    return {row_key(r): r["value"] for r in frame.to_dict("records")}


def _solvers(frame) -> list[str]:
    return list(dict.fromkeys(str(s) for s in frame["solver"]))


# -- the content ---------------------------------------------------------------------------------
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
    lookup = _lookup(frame)
    solvers = _solvers(frame)
    ref = ev.get("reference")
    members = [s for s in solvers if ref and s.startswith(f"{ref}/")]  # a bound's low solves
    solvers = [s for s in solvers if s not in members]
    others = [s for s in solvers if s != ref]
    rep.blocks += _headline(lookup, solvers, ref, [tau_text(t) for t in ev.get("times", [])])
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
        vols = [[s, fmt(lookup.get((s, "brt_volume_pct", taus[-1], "")))] for s in solvers]
        rep.blocks.append(Table(["solver", f"BRT volume % @ tau={taus[-1]}"], vols))
        for key in members or [ref]:  # a bound's members carry its error bars
            rep.blocks += _reference_error(lookup, key, taus, ev.get("below_resolution"))
    rep.blocks += _rollout_section(lookup, solvers, ev)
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
    rep.blocks += [Heading("Definitions"), Bullets(DEFINITIONS)]
    return rep


def _headline(lookup, solvers, ref, taus) -> list[Any]:
    """One line per solver: accuracy at tau = T and the verdict of its rollouts."""
    t = taus[-1] if taus else ""
    bound = any(m == "bound_certain_error_pct" for (_, m, _, _) in lookup)
    rows = []
    for s in solvers:
        get = lambda m, tau="", d="reference": lookup.get((s, m, tau, d))  # noqa: E731
        k, n = get("rollout_violations"), get("rollout_marked_safe")
        delta, ok = get("delta_level"), get("delta_verified")
        rows.append([
            s + (" (reference)" if s == ref else ""),
            *([f"{fmt(get('bound_certain_error_pct', t, ''))} "
               f"({fmt(get('bound_certain_error_ucb95_pct', t, ''))})"
               if get("bound_certain_error_pct", t, "") is not None else ""] if bound else
              [fmt(get("mse", t, "")), fmt(get("volume_error_pct", t, "")),
               fmt(get("false_safe_pct", t, "")), fmt(get("iou", t, ""))]),
            f"{fmt(k)} / {fmt(n)}" if n is not None else "",
            f"{fmt(get('rollout_violation_rate_pct'))} ({fmt(get('rollout_violation_ucb_pct'))})"
            if n is not None else "",
            fmt(get("conservatism_pct")),
            (f"{fmt(delta)} ({'verified' if ok == 1 else 'not verified'})"
             if delta is not None else ""),
            fmt(get("recovered_safe_volume_pct")),
        ])
    if not rows:
        return []
    return [Heading("Summary"), Table(
        ["solver", *([f"certain errors % @ tau={t} (95 % UCB)"] if bound else
                     [f"MSE @ tau={t}", "BRT volume error %", "false-safe %", "IoU"]),
         "violations / marked safe", "violation rate % (95 % UCB)", "conservatism %",
         "delta", "recovered safe volume %"], rows,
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
        ["grid", " x ".join(map(str, grid.get("shape", []))) +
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


REFERENCE_ERROR = ("reference_value_rms", "reference_band_rms", "reference_band_max",
                   "reference_volume_uncertainty_pct", "reference_order")


def _reference_error(lookup, ref, taus, flags) -> list[Any]:
    """The reference's own error bar, and the solver metrics below its resolution."""
    rows = [[m] + [fmt(lookup.get((ref, m, t, ""))) for t in taus] for m in REFERENCE_ERROR
            if any(lookup.get((ref, m, t, "")) is not None for t in taus)]
    if not rows:
        return [Paragraph(f"The {ref} reference's own error was not estimated "
                          "(`--reference-check on` for a grid reference).")]
    out = [Heading(f"The {ref} reference's own error"),
           Paragraph("Estimated from a second solve on about 2/3 of the nodes per axis "
                     "(Richardson, order at most 1, safety factor 1.5): an error bar on the "
                     "reference, not on the coarse solve."),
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


def _rollout_section(lookup, solvers, ev) -> list[Any]:
    keys = sorted({(s, d) for (s, m, _, d) in lookup if m == "rollout_marked_safe"},
                  key=lambda k: (solvers.index(k[0]) if k[0] in solvers else 99, k[1]))
    if not keys:
        return []
    settings = ev.get("settings") or {}
    out: list[Any] = [Heading("Rollout verification"), Paragraph(
        f"Closed-loop rollouts over [0, T] with forward Euler, dt = {settings.get('dt')}, from "
        f"initial states the solver marks safe ({settings.get('sampling')} sampling). Each "
        "solver steers with its own gradient; the disturbance plays the worst case of the "
        "value function in brackets. A violation is entering the target within T.")]
    rows = [[f"{s} [{d}]"] + [fmt(lookup.get((s, m, "", d))) for m, _ in ROLLOUT_METRICS]
            for s, d in keys]
    out.append(Table(["controller [disturbance]"] + [h for _, h in ROLLOUT_METRICS], rows))
    drows = [[f"{s} [{d}]"] + [fmt(lookup.get((s, m, "", d))) for m, _ in DELTA_METRICS]
             for s, d in keys if (s, "delta_level", "", d) in lookup]
    if drows:
        out.append(Paragraph("Scenario-optimisation delta-level recovery (Lin & Bansal): the "
                             "level beyond which no sampled state violates, and the safe volume "
                             "{V > delta} it leaves."))
        out.append(Table(["controller [disturbance]"] + [h for _, h in DELTA_METRICS], drows))
        lines = []
        for s, d in keys:
            delta = lookup.get((s, "delta_level", "", d))
            if delta is None:
                continue
            eps, beta = lookup.get((s, "delta_epsilon", "", d)), lookup.get((s, "delta_beta", "", d))
            if lookup.get((s, "delta_verified", "", d)) == 1:
                lines.append(f"{s} [{d}]: with confidence 1 - {fmt(beta)}, at most "
                             f"{fmt(100 * eps)} % of {{V > {fmt(delta)}}} is unsafe.")
            else:
                lines.append(f"{s} [{d}]: no guarantee; violations remained after the last round "
                             f"(delta {fmt(delta)}).")
        out.append(Bullets(lines))
    return out


# -- rendering ---------------------------------------------------------------------------------
def to_markdown(rep: Report) -> str:
    """The report as GitHub-flavoured Markdown (figures as relative links)."""
    out = [f"# {rep.title}", ""]
    for b in rep.blocks:
        if isinstance(b, Heading):
            out += ["#" * b.level + " " + b.text, ""]
        elif isinstance(b, Paragraph):
            out += [b.text, ""]
        elif isinstance(b, Bullets):
            out += [f"- {item}" for item in b.items] + [""]
        elif isinstance(b, Table):
            out += [_md_table(b), ""] + ([f"*{b.caption}*", ""] if b.caption else [])
        elif isinstance(b, Figure):
            out += [f"![{b.caption}]({b.path})", "", f"*{b.caption}*", ""]
    return "\n".join(out).rstrip() + "\n"


def _md_table(t: Table) -> str:
    def cell(s: str) -> str:
        return str(s).replace("|", "\\|")

    heads = [cell(h) or " " for h in t.headers]
    lines = ["| " + " | ".join(heads) + " |", "|" + "|".join("---" for _ in heads) + "|"]
    lines += ["| " + " | ".join(cell(c) for c in row) + " |" for row in t.rows]
    return "\n".join(lines)


_CSS = """body{font-family:system-ui,-apple-system,Segoe UI,sans-serif;max-width:1100px;margin:2em auto;
padding:0 1em;color:#222;line-height:1.45}h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em;
border-bottom:1px solid #ddd}table{border-collapse:collapse;margin:.6em 0;font-size:.86em}
td,th{border:1px solid #ccc;padding:.25em .55em;text-align:right}td:first-child,th:first-child
{text-align:left}th{background:#f4f4f4}figure{margin:1em 0}figure img{max-width:100%}
figcaption,caption{font-size:.85em;color:#555}caption{caption-side:bottom;text-align:left}code{background:#f4f4f4;padding:0 .2em}"""


def _inline(text: str) -> str:
    """Escape text; `code` spans become <code>."""
    parts = html.escape(text).split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def to_html(rep: Report, folder: Path) -> str:
    """The report as one HTML file with every figure embedded (base64 PNG)."""
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           f"<title>{html.escape(rep.title)}</title><style>{_CSS}</style></head><body>",
           f"<h1>{html.escape(rep.title)}</h1>"]
    for b in rep.blocks:
        if isinstance(b, Heading):
            out.append(f"<h{b.level}>{_inline(b.text)}</h{b.level}>")
        elif isinstance(b, Paragraph):
            out.append(f"<p>{_inline(b.text)}</p>")
        elif isinstance(b, Bullets):
            out.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b.items) + "</ul>")
        elif isinstance(b, Table):
            head = "".join(f"<th>{html.escape(h)}</th>" for h in b.headers)
            body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row)
                           + "</tr>" for row in b.rows)
            cap = f"<caption>{_inline(b.caption)}</caption>" if b.caption else ""
            out.append(f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif isinstance(b, Figure):
            data = base64.b64encode((Path(folder) / b.path).read_bytes()).decode("ascii")
            out.append(f'<figure><img alt="{html.escape(b.caption)}" '
                       f'src="data:image/png;base64,{data}"><figcaption>'
                       f"{_inline(b.caption)}</figcaption></figure>")
    out.append("</body></html>")
    return "\n".join(out) + "\n"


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
    return metrics_frame(rows), manifest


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
