"""After the solvers: score each solver against the reference (metrics, rollouts, figures)."""

from __future__ import annotations


def evaluate_run(ctx) -> None:
    """Add comparison metrics and figures to the run folder (none yet)."""
