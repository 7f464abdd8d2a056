"""The run specification: one programmatic description of a run, with the only defaults.

The command line builds a :class:`RunSpec` from its flags; so can a sweep or a
notebook::

    from reachbench.harness.spec import RunSpec
    from reachbench.core.systems import make_system

    spec = RunSpec.build(make_system("air3d"), ("grid", "neural"), 51, 11, "runs/a",
                         options={"profile": "ci"})

``options`` hold every solver and evaluation setting by its long flag name
(``--rollout-dt`` is ``rollout_dt``); :data:`DEFAULT_OPTIONS` is the one place their
defaults live, and an unknown key is refused.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from reachbench.core.errors import UsageError
from reachbench.core.grid import Grid
from reachbench.core.systems import AbstractSystem
from reachbench.harness import references
from reachbench.harness.runfolder import check_out, check_results

#: Every run option and its default (``None``: decided by the solver, the system or
#: the profile, as the CLI's help says).
DEFAULT_OPTIONS: Mapping[str, Any] = MappingProxyType({
    # grid solver
    "accuracy": "very_high", "dtype": "float64", "dissipation": "global", "cfl": 0.75,
    "threads": None, "problem": None, "save": "all", "max_steps": None,
    # neural solver
    "profile": "quick", "device": "cpu", "seed": 0, "resume": False, "checkpoint": None,
    # checkpoint_format None: told from the file (a DeepReach run folder is deepreach)
    "checkpoint_format": None, "checkpoint_epoch": None, "projection": "auto",
    "neural_overrides": {},
    "deepreach_angle_alpha": None, "deepreach_value_scale": None,
    "deepreach_value_offset": None, "deepreach_tmin": None, "deepreach_tmax": None,
    "deepreach_form": None,
    # evaluation
    "rollout_samples": None, "rollout_dt": None, "rollout_sampling": None,
    "rollout_disturbance": None, "rollout_epsilon": None, "rollout_beta": None,
    "rollout_rounds": None, "rollout_seed": None, "rollout_record": None,
    "band_width": None, "eval_times": None, "eval_samples": None, "delta_method": None,
    # a rollout's disturbance field covers this many times the domain's width, so that
    # trajectories leaving the domain stay verified (reachbench.harness.runners.grid)
    "rollout_box": 2.0,
    # the rollouts split over dask workers (reachbench.evaluation.distributed.pool): an existing
    # scheduler's address, or local worker processes; neither: in the run's own process
    "rollout_scheduler": None, "rollout_workers": None,
    # the least-restrictive safety filter of systems with a nominal controller
    # (reachbench.evaluation.studies.safety_filter): override the nominal input once V > -margin
    "filter_margin": 0.1,
    # a paper's verification protocol and its inputs (reachbench.evaluation.settings.PRESETS)
    "verification": None, "outliers": None, "volume_samples": None, "mass_samples": None,
    # the reference (reachbench.harness.references)
    "reference": None, "reference_grid": None, "reference_check": "auto",
    # score a solver with non-finite values on its finite part (reachbench.evaluation.scoring.finite)
    "score_finite_part": False,
    # a training's steps x points limit (reachbench.harness.runners.training_size)
    "max_point_steps": None,
})
DEFAULT_GRID = 101
DEFAULT_TIMES = 11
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
    def build(cls, system: AbstractSystem, solvers, grid_shape, n_times: int, out,
              **kwargs) -> "RunSpec":
        """Validate the grid, the saved times and the folders, then build the request.

        Raises
        ------
        UsageError
            Naming the option (``--grid``, ``--times``, ``--out``, ``--results``) and the fix.
        """
        if not MIN_TIMES <= n_times <= MAX_TIMES:
            raise UsageError(f"--times {n_times}: save between {MIN_TIMES} (0 and the horizon) and "
                             f"{MAX_TIMES} times; the solvers step between saved times on their own")
        unknown = sorted(set(kwargs.get("options") or {}) - set(DEFAULT_OPTIONS))
        if unknown:
            raise UsageError(f"unknown run option {unknown[0]!r}; valid: {', '.join(DEFAULT_OPTIONS)}")
        kwargs["options"] = {**DEFAULT_OPTIONS, **(kwargs.get("options") or {})}
        results = check_results(kwargs.pop("results_dir", Path("results")))
        out = check_out(out, results, bool(kwargs.get("overwrite", False)))
        grid = Grid.for_system(system, grid_shape)
        times = np.linspace(0.0, system.horizon, n_times)
        plan = references.plan(system, tuple(solvers), kwargs["options"].get("reference"))
        return cls(system=system, solvers=tuple(solvers), grid=grid, times=times, out=out,
                   results_dir=results, reference_plan=plan, **kwargs)


#: Saved times of a run: each holds a full copy of every value function.
MIN_TIMES, MAX_TIMES = 2, 10_000
