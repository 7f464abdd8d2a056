"""The reporting stage of a run: figures, then report.md/html built from the folder itself.

It runs after ``metrics.csv`` and ``manifest.json`` are complete (timings included),
and builds the report with :func:`reachbench.reporting.report.rebuild` -- exactly what
``reachbench report RUN`` later writes for the same folder.
"""

from __future__ import annotations

import logging

from reachbench.harness.run import Stage, write_manifest

log = logging.getLogger(__name__)


def report_run(ctx) -> None:
    """Draw every figure of the run, record them in the manifest, write the reports."""
    from reachbench.reporting import figures, report

    info = ctx.manifest.setdefault("evaluation", {})
    try:
        for name, vf in ctx.values.items():
            figures.plot_value_slice(vf, ctx.system, ctx.solver_dir(name) / "slice.png",
                                     title=name)
        info["figures"] = figures.run_figures(ctx.staging, ctx.system, ctx.values, ctx.models,
                                              ctx.request.reference, ctx.manifest)
        for extra in _case_study_figures():  # each decides whether the run is its case
            info["figures"] += extra(ctx.staging, ctx.system, ctx.models, ctx.request.reference,
                                     ctx.manifest)
    except Exception:  # a figure must never cost the user a finished run
        log.exception("figures failed; the run folder has the numbers without them")
        ctx.note("reporting: figures failed (see the log); numbers are complete")
    info["notes"] = list(ctx.notes)
    write_manifest(ctx)
    report.rebuild(ctx.staging)


def _case_study_figures():
    """The paper's case-study figures: ``(folder, system, models, reference, manifest) ->
    [{path, caption}]``, an empty list when the run is not their case."""
    from reachbench.reporting import collision9d_figures, conformal_figure, passage_figures

    return (collision9d_figures.run_figures, passage_figures.run_figures,
            conformal_figure.run_figures)


STAGE = Stage("reporting", report_run, after_tables=True)
