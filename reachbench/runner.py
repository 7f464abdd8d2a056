"""A run: validate the request, run each solver, write the run folder atomically.

The folder is assembled in a hidden staging sibling (``.NAME.partial-PID``) and
renamed into place at the end, so a killed or failed run never leaves a folder a
later command would trust.
"""

from __future__ import annotations

import logging
import os
import shutil
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import UsageError
from .grid import Grid
from .io import write_json
from .manifest import base_manifest
from .solvers import SOLVERS
from .store import ResultStore
from .systems import AbstractSystem
from .value import ValueFunction

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class RunRequest:
    """Everything a run needs, validated before anything is written."""

    system: AbstractSystem
    solvers: tuple[str, ...]
    grid: Grid
    times: np.ndarray
    out: Path
    options: Mapping[str, Any] = field(default_factory=dict)
    use_cache: bool = True
    results_dir: Path = Path("results")
    progress: bool = False

    @classmethod
    def build(cls, system: AbstractSystem, solvers, grid_shape, n_times: int, out,
              **kwargs) -> "RunRequest":
        if n_times < 2:
            raise UsageError(f"--times {n_times}: save at least 2 times (0 and the horizon)")
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise UsageError(f"--out {out}: exists and is not a folder; choose another path")
        grid = Grid.for_system(system, grid_shape)
        times = np.linspace(0.0, system.horizon, n_times)
        return cls(system=system, solvers=tuple(solvers), grid=grid, times=times, out=out, **kwargs)


class RunContext:
    """Shared state of a run: its staging folder, metric rows and value functions."""

    def __init__(self, request: RunRequest, staging: Path) -> None:
        self.request = request
        self.staging = staging
        self.rows: list[dict[str, Any]] = []
        #: Each solver's values on the run's grid (the reference is "grid").
        self.values: dict[str, ValueFunction] = {}
        #: Each solver's queryable model: ``value(x, tau)`` and ``gradient(x, tau)``
        #: at arbitrary states (for controllers and rollouts). The grid's is its
        #: ValueFunction; the neural solver's evaluates the network itself.
        self.models: dict[str, Any] = {}
        self.notes: list[str] = []
        self.manifest: dict[str, Any] = base_manifest()
        self.store = ResultStore(request.results_dir / "cache")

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

    def note(self, text: str) -> None:
        """A line for the end-of-run summary (and the log)."""
        log.info(text)
        self.notes.append(text)


def execute(request: RunRequest) -> RunContext:
    """Run every requested solver and publish the run folder at ``request.out``."""
    out = request.out
    out.parent.mkdir(parents=True, exist_ok=True)
    staging = out.parent / f".{out.name}.partial-{os.getpid()}"
    _remove_stale_staging(out)
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir()
    ctx = RunContext(request, staging)
    try:
        ctx.manifest.update(
            system={"name": request.system.name, "parameters": request.system.parameters()},
            grid=request.grid.to_dict(),
            times=request.times.tolist(),
            solvers=list(request.solvers),
            options=dict(request.options),
            timings={},
        )
        for name in _ordered(request.solvers):
            started = time.perf_counter()
            SOLVERS[name].load().run(ctx)
            ctx.manifest["timings"][name] = time.perf_counter() - started
        from .evaluation import evaluate_run

        started = time.perf_counter()
        evaluate_run(ctx)
        ctx.manifest["timings"]["evaluation"] = time.perf_counter() - started
        _write_tables(ctx)
        _publish(staging, out)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    return ctx


def _remove_stale_staging(out: Path) -> None:
    """Delete staging folders of ``out`` left by killed runs (their process is gone)."""
    for path in out.parent.glob(f".{out.name}.partial-*"):
        pid = path.name.rsplit("-", 1)[-1]
        if pid.isdigit() and not _alive(int(pid)):
            log.info("removing %s, left by a run that was killed", path)
            shutil.rmtree(path, ignore_errors=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: an existence check
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive, owned by another user
    return True


def _ordered(names) -> list[str]:
    """The reference solver runs first so that the others can be scored against it."""
    return sorted(names, key=lambda n: (n != "grid", list(names).index(n)))


def _write_tables(ctx: RunContext) -> None:
    import pandas as pd

    from .io import atomic_open

    frame = pd.DataFrame(ctx.rows, columns=["run", "system", "solver", "metric", "value", "unit"]
                         + sorted({k for r in ctx.rows for k in r} - {"run", "system", "solver",
                                                                       "metric", "value", "unit"}))
    with atomic_open(ctx.staging / "metrics.csv", "w") as fh:
        frame.to_csv(fh, index=False)
    ctx.manifest["finished"] = base_manifest()["created"]
    write_json(ctx.staging / "manifest.json", ctx.manifest)


def _publish(staging: Path, out: Path) -> None:
    """Swap the finished staging folder into place (replacing an older run)."""
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(staging, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
