"""What a run shares between its steps: :class:`RunContext` and the runners' :class:`SolverRecord`."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from reachbench.core.systems import AbstractSystem
from reachbench.core.value import ValueFunction
from reachbench.harness.manifest import base_manifest
from reachbench.harness.store import ResultStore

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SolverRecord:
    """What a runner says about itself: evaluation, reports and ``check`` read this,
    never a solver's name.

    Attributes
    ----------
    name : str
        The solver's registry name (a column of the metric rows).
    trained : bool
        ``True`` for a trained model, whose digits move with CPU, threads and library
        versions; ``False`` for a deterministic solver (tight regression tolerances).
    parameters : mapping
        The settings that determine its numbers (the ``parameters`` column).
    cache_key : str or None
        The key of its cached result, if any.
    """

    name: str
    trained: bool
    parameters: Mapping[str, Any]
    cache_key: str | None = None

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "trained": self.trained, "parameters": dict(self.parameters),
                "cache_key": self.cache_key}


class RunContext:
    """Shared state of a run: its staging folder, metric rows and value functions.

    ``request`` is the run's :class:`~reachbench.harness.spec.RunSpec` (not imported here:
    the spec resolves its reference with :mod:`reachbench.harness.references`, whose
    runners build on this context).
    """

    def __init__(self, request: Any, staging: Path) -> None:
        self.request = request
        self.staging = staging
        self.rows: list[dict[str, Any]] = []
        #: Each solver's values on the run's grid.
        self.values: dict[str, ValueFunction] = {}
        #: Coarser solves of a grid reference (finest first), for its own error bar.
        self.reference_checks: dict[str, list[ValueFunction]] = {}
        #: A projection reference's value function on its own (low-dimensional) grid.
        self.low_values: dict[str, ValueFunction] = {}
        #: A reference's worst-case field for rollouts when it is not the reference itself
        #: (a grid reference nested in a solve on a larger box: ``--rollout-box``).
        self.rollout_fields: dict[str, Any] = {}
        #: What each solver says it is (:class:`SolverRecord`), set by its runner.
        self.records: dict[str, SolverRecord] = {}
        #: Each solver's queryable model: ``value(x, tau)`` and ``gradient(x, tau)``
        #: at arbitrary states (for controllers and rollouts). The grid's is its
        #: ValueFunction; the neural solver's evaluates the network itself.
        self.models: dict[str, Any] = {}
        self.notes: list[str] = []
        self.manifest: dict[str, Any] = base_manifest()
        if request.command is not None:  # a call of reachbench.verify, not this argv
            self.manifest["command"] = request.command
        self.store = ResultStore(request.results_dir / "cache")
        #: Where the run folder ends up (set when it is published).
        self.out: Path = request.out

    @property
    def system(self) -> AbstractSystem:
        return self.request.system

    def solver_dir(self, name: str) -> Path:
        path = self.staging / name
        path.mkdir(parents=True, exist_ok=True)
        return path

    def add_metric(self, solver: str, metric: str, value: float, unit: str = "", **extra) -> None:
        self.rows.append({"run": self.request.out.name, "system": self.system.name,
                          "solver": solver, "metric": metric, "value": float(value),
                          "unit": unit, **extra})

    def record(self, record: SolverRecord) -> None:
        """Register what a solver is; it goes into the manifest under ``solver_records``."""
        self.records[record.name] = record
        self.manifest.setdefault("solver_records", {})[record.name] = record.to_dict()

    def note(self, text: str) -> None:
        """A line for the end-of-run summary (and the log)."""
        log.info(text)
        self.notes.append(text)
