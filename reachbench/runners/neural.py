"""The ``neural`` solver in a run (DeepReach); implemented with the neural package."""

from __future__ import annotations

from ..errors import UsageError


def validate_options(request) -> None:
    raise UsageError("the neural solver is not available yet in this build; use --solvers grid")


def run(ctx) -> None:  # pragma: no cover - replaced by the neural implementation
    raise UsageError("the neural solver is not available yet in this build; use --solvers grid")
