"""Everything a sweep writes once its cells are done: tables, figures and the report.

``cells.csv`` (one row per cell: parameters, status, seconds, error, folder),
``sweep.csv`` and ``summary.csv`` (:mod:`reachbench.sweeps.aggregate`),
``figures/metrics.png`` and ``figures/slices.png`` (:mod:`reachbench.sweeps.figures`),
and ``report.md`` / self-contained ``report.html`` in the run reports' format
(:mod:`reachbench.reporting.report`). Everything is rebuilt from the cell folders on
every sweep run, so a resumed sweep reports all its cells, old and new.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from reachbench.sweeps import aggregate
from reachbench.sweeps.figures import group_label, plot_metrics, plot_slices
from reachbench.sweeps.spec import SweepSpec

log = logging.getLogger(__name__)

SUMMARY_HEAD = ["n", "mean", "std", "min", "max", "x best"]


def write_outputs(out: Path, spec: SweepSpec, results: Sequence[Any],
                  system: Any = None) -> dict[str, Any]:
    """Write the sweep's tables, figures and reports into ``out``; what the command prints.

    ``results`` are the engine's :class:`~reachbench.sweeps.engine.CellResult` objects,
    in the order of ``spec.cells()``; ``system`` the cells' system (default: built from
    ``spec.system``, which a user's class of ``--dynamics`` is not).
    """
    import pandas as pd

    from reachbench.core.io import atomic_open, write_text
    from reachbench.reporting.report import Report, to_html, to_markdown

    cells = spec.cells()
    status = pd.DataFrame([{**c.values, "cell": c.name, "status": r.status,
                            "seconds": round(r.seconds, 1), "error": r.error, "folder": r.out}
                           for c, r in zip(cells, results)],
                          columns=["cell", *spec.parameters, "status", "seconds", "error", "folder"])
    with atomic_open(out / "cells.csv", "w") as fh:
        status.to_csv(fh, index=False)
    done = {r.name: Path(r.out) for r in results if r.status in ("finished", "skipped")}
    frame = aggregate.tidy(spec, done)
    reference = aggregate.reference_of(next(iter(done.values()))) if done else None
    rows = aggregate.selected(frame, spec, reference)
    records = aggregate.summary(rows, spec)
    aggregate.write_tables(out, frame, records, spec)
    figures = []
    (out / "figures").mkdir(exist_ok=True)
    if len(rows) and plot_metrics(rows, spec, out / "figures" / "metrics.png"):
        figures.append(("figures/metrics.png", "each metric per group, one point per cell"))
    scored = [s for s in spec.solvers if s != reference]
    if done and scored and plot_slices(spec, _firsts(spec, done), scored[0], reference,
                                       out / "figures" / "slices.png", system):
        figures.append(("figures/slices.png",
                        f"{scored[0]}'s value at tau = T on the plot plane, first cell of each "
                        "group; solid: its BRT boundary, dashed: the reference's"))
    rep = Report(f"Sweep {spec.name}: {spec.system}", _blocks(spec, status, records, figures,
                                                             reference))
    write_text(out / "report.md", to_markdown(rep))
    write_text(out / "report.html", to_html(rep, out))
    log.info("wrote %s and %s", out / "report.md", out / "report.html")
    return {"summary": summary_markdown(records, spec), "failed": int((status["status"] == "failed").sum()),
            "finished": len(done)}


def _firsts(spec: SweepSpec, done: dict[str, Path]) -> dict[str, Path]:
    """The first finished cell of each group (by the spec's order: the lowest seed first)."""
    firsts: dict[str, Path] = {}
    for cell in spec.cells():
        label = group_label([cell.values[g] for g in spec.groups], spec.groups)
        if cell.name in done and label not in firsts:
            firsts[label] = done[cell.name]
    return firsts


def _summary_rows(records, spec: SweepSpec) -> list[list[str]]:
    from reachbench.reporting.report import fmt

    return [[r["metric"] + (f" @ tau={r['tau']}" if r["tau"] else "")
             + (f" [{r['disturbance']}]" if r["disturbance"] else ""), r["solver"],
             *[str(r[g]) for g in spec.groups],
             *[fmt(r[k]) for k in ("n", "mean", "std", "min", "max")], fmt(r["vs_best"])]
            for r in records]


def summary_markdown(records, spec: SweepSpec) -> str:
    """The summary as a Markdown table (what the command prints)."""
    from reachbench.reporting.tables import markdown_table

    heads = ["metric", "solver", *spec.groups, *SUMMARY_HEAD]
    rows = [dict(zip(heads, row)) for row in _summary_rows(records, spec)]
    return markdown_table(rows, heads)


def _blocks(spec: SweepSpec, status, records, figures, reference) -> list[Any]:
    from reachbench.reporting.report import Bullets, Figure, Heading, Paragraph, Table, fmt

    counts = status["status"].value_counts().to_dict()
    blocks: list[Any] = []
    if spec.description:
        blocks.append(Paragraph(spec.description))
    opts = ", ".join(f"`{k} = {v!r}`" for k, v in spec.options.items()) or "none"
    params = ", ".join(f"`{k}` = {list(v)}" for k, v in spec.parameters.items()) or "none"
    blocks += [Heading("Setup"), Bullets([
        f"system `{spec.system}`, solvers {', '.join(spec.solvers)}, scored against "
        f"`{reference or 'no reference'}`",
        f"fixed options: {opts}", f"parameters (every combination is a cell): {params}",
        f"cells: {len(status)} ({', '.join(f'{n} {s}' for s, n in sorted(counts.items()))})",
        "statistics over " + (", ".join(spec.replicates) or "the cells of each group")
        + "; std with n - 1; `x best`: the group's mean over the best group's mean"])]
    blocks += [Heading("Summary"),
               Table(["metric", "solver", *spec.groups, *SUMMARY_HEAD],
                     _summary_rows(records, spec),
                     "every metric at the last time-to-go it has (tau = T); rollout "
                     "metrics with the reference's disturbance")]
    blocks += [_best_sentence(records, spec)] if spec.groups else []
    for path, caption in figures:
        blocks.append(Figure(path, caption))
    failed = status[status["status"] == "failed"]
    blocks.append(Heading("Cells"))
    if len(failed):
        blocks.append(Paragraph(f"{len(failed)} cell(s) failed; a rerun of the sweep runs them "
                                "again (finished cells are skipped)."))
    pending = int((status["status"] == "pending").sum())
    if pending:
        blocks.append(Paragraph(f"{pending} cell(s) not run yet: this report covers the "
                                "finished ones; rerun the sweep to run the rest."))
    blocks.append(Table(["cell", "status", "seconds", "error"],
                        [[r.cell, r.status, fmt(r.seconds) if r.status == "finished" else "",
                          r.error] for r in status.itertuples()],
                        "each cell is a run folder under cells/ with its own report"))
    return blocks


def _best_sentence(records, spec: SweepSpec):
    """Per metric, the best group and how far the others are from it (the study's claim)."""
    from reachbench.reporting.report import Bullets, fmt

    lines = []
    for metric in spec.metrics:
        part = [r for r in records if r["metric"] == metric]
        ranked = sorted((r for r in part if r["vs_best"] == r["vs_best"]), key=lambda r: r["vs_best"])
        if len(ranked) < 2:
            continue
        best = ranked[0]
        others = ", ".join(f"{group_label([r[g] for g in spec.groups], spec.groups)} "
                           f"{fmt(r['vs_best'])}x" for r in ranked[1:])
        lines.append(f"{metric} ({best['solver']}): best mean "
                     f"{group_label([best[g] for g in spec.groups], spec.groups)} "
                     f"({fmt(best['mean'])}); the others' means are {others} the best's")
    return Bullets(lines)
