"""Solver registry: a name, a one-line description and where its runner lives.

Runners are imported only when a run uses them, so listing solvers or printing
``--help`` never imports numba or torch. A new solver is one runner module plus
one entry here.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass

from .errors import UsageError


@dataclass(frozen=True)
class SolverInfo:
    name: str
    description: str
    runner: str  # "package.module:function", called as function(context)

    def load(self) -> Callable:
        module, _, func = self.runner.partition(":")
        return getattr(importlib.import_module(module), func)


SOLVERS: dict[str, SolverInfo] = {
    s.name: s
    for s in (
        SolverInfo("grid", "numba Lax-Friedrichs HJI-VI grid solver (the ground truth)",
                   "reachbench.runners.grid:run"),
        SolverInfo("neural", "DeepReach: sine-MLP trained on the HJI-VI residual (PyTorch)",
                   "reachbench.runners.neural:run"),
    )
}


def parse_solvers(text: str) -> tuple[str, ...]:
    """``"grid,neural"`` -> ``("grid", "neural")``, validated, duplicates removed."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise UsageError(f"--solvers {text!r} names no solver; choose from: {', '.join(SOLVERS)}")
    for n in names:
        if n not in SOLVERS:
            raise UsageError(f"unknown solver {n!r}; choose from: {', '.join(SOLVERS)}")
    return tuple(dict.fromkeys(names))
