"""The run specification: one programmatic description of a run, with the only defaults.

The command line builds a :class:`RunSpec` from its flags; so can a sweep or a
notebook::

    from reachbench.harness.spec import RunSpec
    from reachbench.core.systems import make_system

    spec = RunSpec.build(make_system("air3d"), ("grid", "neural"), 51, 11, "runs/a",
                         options={"profile": "ci"})

``options`` hold every solver and evaluation setting by its long flag name
(``--rollout-dt`` is ``rollout_dt``): their types, defaults and checks are the table of
:mod:`reachbench.harness.options`, which :meth:`RunSpec.build` applies (an unknown key
or a bad value is refused as the command line refuses it).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from reachbench.core.errors import UsageError
from reachbench.core.grid import Grid
from reachbench.core.systems import AbstractSystem
from reachbench.harness import references
from reachbench.harness.options import DEFAULT_OPTIONS, check_field, check_options
from reachbench.harness.runfolder import check_out, check_results

#: Saved times of a run: each holds a full copy of every value function.
MIN_TIMES, MAX_TIMES = 2, 10_000


@dataclass(frozen=True)
class RunSpec:
    """Everything a run needs, validated before anything is written."""

    system: AbstractSystem
    solvers: tuple[str, ...]
    grid: Grid
    times: np.ndarray
    out: Path
    options: Mapping[str, Any] = field(default_factory=lambda: dict(DEFAULT_OPTIONS))
    use_cache: bool = True
    results_dir: Path = Path("results")
    progress: bool = False
    #: Replace an existing run folder at ``out`` (never anything else).
    overwrite: bool = False

    #: Which reference the run scores against (:mod:`reachbench.harness.references`).
    reference_plan: Any = None
    #: What the manifest records as the run's command (``None``: this process's argv).
    command: str | None = None

    @property
    def reference(self) -> str | None:
        """The name of the reference the solvers are scored against (``None``: none)."""
        return self.reference_plan.name if self.reference_plan is not None else None

    def evaluation_times(self) -> tuple[float, ...]:
        """The saved times the evaluation scores: the ``eval_times`` option (default
        ``T/2`` and ``T``), each snapped to the nearest saved time.

        A solver without values of its own on the grid (the network) is sampled there at
        these times only: nothing else reads its grid values.

        Raises
        ------
        UsageError
            For a time outside ``[0, T]``.
        """
        saved = np.asarray(self.times, dtype=float)
        horizon = float(saved[-1])
        wanted = self.options.get("eval_times")
        wanted = (horizon / 2, horizon) if wanted is None else tuple(float(t) for t in wanted)
        out = []
        for t in wanted:
            if not saved[0] - 1e-9 <= t <= horizon + 1e-9:
                raise UsageError(f"evaluation time {t:g} is outside [0, {horizon:g}]")
            snapped = float(saved[np.argmin(np.abs(saved - t))])
            if snapped not in out:
                out.append(snapped)
        if horizon not in out:  # the BRT volume and the figures are at T
            out.append(horizon)
        return tuple(sorted(out))

    @classmethod
    def build(cls, system: AbstractSystem, solvers, grid_shape, n_times: int | None, out,
              **kwargs) -> "RunSpec":
        """Validate the grid, the saved times, every option and the folders, then build
        the request (``grid_shape`` or ``n_times`` ``None``: the default).

        Raises
        ------
        UsageError
            Naming the option (``--grid``, ``--times``, ``--out``, ``--results``, any
            run option) and the fix.
        """
        grid_shape, n_times = check_field("grid", grid_shape), check_field("times", n_times)
        if not MIN_TIMES <= n_times <= MAX_TIMES:
            raise UsageError(f"--times {n_times}: save between {MIN_TIMES} (0 and the horizon) and "
                             f"{MAX_TIMES} times; the solvers step between saved times on their own")
        kwargs["options"] = {**DEFAULT_OPTIONS,
                             **check_options(kwargs.get("options") or {}, system, text=False)}
        results = check_results(kwargs.pop("results_dir", Path("results")))
        out = check_out(out, results, bool(kwargs.get("overwrite", False)))
        grid = Grid.for_system(system, grid_shape)
        times = np.linspace(0.0, system.horizon, n_times)
        plan = references.plan(system, tuple(solvers), kwargs["options"].get("reference"))
        return cls(system=system, solvers=tuple(solvers), grid=grid, times=times, out=out,
                   results_dir=results, reference_plan=plan, **kwargs)

