"""``solve``: march the HJI variational inequality on a grid in time-to-go.

Discretisation (documented for users in the README):

* PDE ``dV/dtau = H(x, grad V)`` from ``V(x, 0) = l(x)`` (``max(l, g)`` for a BRAT);
* Lax-Friedrichs numerical Hamiltonian ``H(x, (p- + p+)/2) + sum_i alpha_i (p+ - p-)/2``;
* CFL rule: ``dt <= cfl / max_x sum_i alpha_i(x) / dx_i`` with the costate-independent
  bound (hj_reachability's rule); each interval between saved times is split into
  equal steps no longer than that;
* clamp order: once per full TVD-RK step (as hj_reachability, helperOC and
  OptimizedDP do), BRT ``V <- min(V, l)``; BRAT ``V <- max(min(V, l), g)``; BRS none.

One module over 300 lines: ``solve`` and the padded buffers it steps (``_Marcher``) are one
concept; the generic path's stage lives in :mod:`gridsolver.generic`.
"""

from __future__ import annotations

import logging
import math
import time as _time
from dataclasses import replace
from collections.abc import Sequence
from typing import Any

import numba
import numpy as np

from reachbench.core.cfl import steps_between
from reachbench.core.errors import Diverged, UsageError
from reachbench.core.grid import Grid
from reachbench.core.systems import AbstractSystem
from reachbench.core.threads import threads as cpu_threads
from reachbench.core.value import ValueFunction

from . import kernels
from .codegen import KernelSpec, load_kernel
from .coefficients import affine_tables
from .generic import GenericStage, array_module, boundary, cfl_rate, torch_threads, uses_generic
from .memory import check_memory
from .settings import PROBLEMS, SolverSettings

log = logging.getLogger(__name__)

#: Bumped whenever a change alters the numbers; part of every cache key.
SOLVER_VERSION = "1"

#: Nodes per kernel segment: long enough to amortise per-row work, short enough
#: for the segment's scratch buffers to stay in L2.
SEGMENT_LENGTH = 1024

#: (weight of the step's start value, weight of the stage update) per TVD-RK stage.
_RK_STAGES = {
    1: ((0.0, 1.0),),
    2: ((0.0, 1.0), (0.5, 0.5)),
    3: ((0.0, 1.0), (0.75, 0.25), (1 / 3, 2 / 3)),
}


class SolverDiverged(Diverged):
    """The value function became non-finite (exit code 3)."""


def solve(
    system: AbstractSystem,
    grid: Grid,
    times: Sequence[float] | np.ndarray,
    settings: SolverSettings | None = None,
    *,
    problem: str | None = None,
    progress: bool | Any = False,
    memory_limit: float | None = None,
    save_times: str = "all",
) -> ValueFunction:
    """Solve the reachability problem of ``system`` on ``grid``.

    Parameters
    ----------
    system : AbstractSystem
        The problem; control-affine systems use the fused numba kernel, others (and
        ``array_module = "torch"`` systems) the generic path: numba derivatives and the
        system's own batched ``hamiltonian`` in numpy or torch (:mod:`gridsolver.generic`).
    grid : Grid
        Nodes; typically ``Grid.for_system(system, 101)``.
    times : sequence of float
        Increasing times-to-go starting at 0; the last is the horizon.
    settings : SolverSettings, optional
        Defaults to ``SolverSettings()`` (WENO5, TVD-RK3, global LF, CFL 0.75, float64).
    problem : {"brt", "brs", "brat"}, optional
        Defaults to the system's (``brat`` when it has an obstacle).
    progress : bool or tqdm-like
        ``True`` shows a tqdm bar in simulated seconds; an object with ``update(dt)``
        is updated instead.
    memory_limit : float, optional
        Bytes the solve may use; defaults to 80 % of the available memory.
    save_times : {"all", "last"}
        Keep every requested time or only the last.

    Returns
    -------
    ValueFunction
        Values of shape ``(n_saved, *grid.shape)`` with solver metadata.
    """
    settings = settings or SolverSettings()
    problem = problem or system.default_problem
    times = _check_times(times)
    if problem not in PROBLEMS:
        raise UsageError(f"problem {problem!r} is not valid; choose from: {', '.join(PROBLEMS)}")
    if problem == "brat" and not system.has_obstacle:
        raise UsageError(f"problem 'brat' needs an obstacle, and system {system.name!r} has none")
    if save_times not in ("all", "last"):
        raise UsageError(f"save_times={save_times!r}; choose 'all' or 'last'")
    generic = uses_generic(system, settings)
    n_saved = len(times) if save_times == "all" else 1
    check_memory(grid, settings, n_saved, generic=generic, limit=memory_limit)
    # None: the free cores, not numba's every core (reachbench.core.threads, issue 27)
    numba.set_num_threads(min(cpu_threads(settings.threads), numba.config.NUMBA_NUM_THREADS))

    with torch_threads(system, generic):
        return _march(system, grid, times, settings, problem, progress, save_times, generic, n_saved)


def _march(system, grid, times, settings, problem, progress, save_times, generic, n_saved):
    compile_time = _warm_up(system, grid, settings, problem, generic)
    started = _time.perf_counter()
    marcher = _Marcher(system, grid, settings, problem, generic)
    rate = cfl_rate(system, grid)
    dt_max = settings.cfl / rate if rate > 0 else math.inf
    saved = np.empty((n_saved, *grid.shape), dtype=settings.dtype)
    if save_times == "all":
        saved[0] = marcher.interior()
    bar, close = _progress(progress, float(times[-1]))
    n_steps = 0
    try:
        for k in range(1, len(times)):
            span = float(times[k] - times[k - 1])
            steps = steps_between(span, dt_max)
            dt = span / steps
            for _ in range(steps):
                marcher.step(dt)
                if bar is not None:
                    bar.update(dt)
            n_steps += steps
            values = marcher.interior()
            if not np.all(np.isfinite(values)):
                raise SolverDiverged(
                    f"value function became non-finite before tau={times[k]:g}; "
                    f"lower --cfl (now {settings.cfl}) or check the system's dissipation bounds"
                )
            if save_times == "all":
                saved[k] = values
            elif k == len(times) - 1:
                saved[0] = values
    finally:
        close()
        marcher.close()
    wall = _time.perf_counter() - started
    log.info("grid solve: %s %s on %s, %d steps, %.2f s", system.name, problem, grid.shape, n_steps, wall)
    meta = {
        "solver": "grid",
        "solver_version": SOLVER_VERSION,
        "system": system.name,
        "parameters": system.parameters(),
        "problem": problem,
        "settings": settings.to_dict(),
        "kernel": "generic" if generic else "affine",
        "array_module": array_module(system),
        "cfl_rule": "dt <= cfl / max_x sum_i alpha_i(x)/dx_i (costate-independent alpha)",
        "clamp": {"brt": "V <- min(V, l) after each full RK step",
                  "brat": "V <- max(min(V, l), g) after each full RK step",
                  "brs": "none"}[problem],
        "dt_max": dt_max,
        "n_steps": n_steps,
        "wall_time_s": wall,
        "compile_time_s": compile_time,
        "threads": numba.get_num_threads(),
    }
    out_times = times if save_times == "all" else times[-1:]
    return ValueFunction(saved, out_times, grid, meta)


def _warm_up(system, grid: Grid, settings: SolverSettings, problem: str, generic: bool) -> float:
    """Compile (or load from cache) this solve's kernels on a tiny grid; return seconds.

    Keeps JIT compilation out of the reported solve time (benchopt's warm-up).
    """
    started = _time.perf_counter()
    tiny = Grid(grid.lo, grid.hi, tuple(min(n, 7) for n in grid.shape), grid.periodic)
    marcher = _Marcher(system, tiny, settings, problem, generic)
    marcher.step(1e-9)
    marcher.close()
    return _time.perf_counter() - started


def _check_times(times) -> np.ndarray:
    times = np.asarray(times, dtype=np.float64).ravel()
    if times.size < 2 or times[0] != 0.0:
        raise UsageError("times must start at 0 and hold at least one later time-to-go")
    if not np.all(np.isfinite(times)) or np.any(np.diff(times) <= 0):
        raise UsageError(f"times must be finite and strictly increasing, got {times.tolist()}")
    return times


def _progress(progress, total: float):
    """A bar (``progress=True``), log lines every 30 s (``False``/``None``), or the caller's."""
    if progress is True or progress is False or progress is None:
        from reachbench.core.progress import progress as make

        bar = make(total, "grid solve", "sim_s", bar=bool(progress))
        return bar, bar.close
    return progress, lambda: None


class _Marcher:
    """Padded value arrays and the TVD-RK step over them."""

    def __init__(self, system, grid: Grid, settings: SolverSettings, problem: str, generic: bool):
        self.system, self.grid, self.settings = system, grid, settings
        self.dtype = np.dtype(settings.dtype)
        self.g = g = settings.ghost_width
        self.shape = np.asarray(grid.shape, np.int64)
        self.pshape = tuple(n + 2 * g for n in grid.shape)
        pstr = np.ones(grid.ndim, np.int64)
        for d in range(grid.ndim - 2, -1, -1):
            pstr[d] = pstr[d + 1] * self.pshape[d + 1]
        self.pstr = pstr
        h = np.asarray(grid.spacings)
        self.deriv_scale = (kernels.DERIVATIVE_SCALE[settings.scheme] / h).astype(self.dtype)
        self.inv_eps = kernels.inverse_eps(settings.scheme, h).astype(self.dtype)
        self.K = kernels.constants(self.dtype)
        self.scheme = kernels.SCHEME_CODE[settings.scheme]
        self.clamp = {"brs": 0, "brt": 1, "brat": 2}[problem]
        self.rows_per, self.n_segments = kernels.segment_layout(self.shape, g, SEGMENT_LENGTH)
        self.nchunks = max(1, min(self.n_segments, 8 * numba.get_num_threads()))
        n_buffers = 2 if settings.rk_order == 1 else 3
        self.buffers = [np.zeros(self.pshape, self.dtype) for _ in range(n_buffers)]
        target, obstacle = boundary(system, grid, problem)
        v0 = np.maximum(target, obstacle) if obstacle is not None else target
        self._interior_view(self.buffers[0])[...] = v0
        self._fill(self.buffers[0])
        if generic:
            self.rhs_stage = GenericStage(self, target, obstacle)
        else:
            self._prepare_affine(problem)

    def _prepare_affine(self, problem: str) -> None:
        t = self.tables = affine_tables(self.system, self.grid, self.dtype, problem == "brat")
        spec = KernelSpec(
            ndim=self.grid.ndim,
            scheme=self.settings.scheme,
            f0=tuple(int(c) for c in t.f0_id),
            gu=tuple(tuple(int(c) for c in row) for row in t.gu_id),
            gd=tuple(tuple(int(c) for c in row) for row in t.gd_id),
            control_sign=int(t.signs[0]),
            local=self.settings.dissipation == "local",
            clamp=0,
            l_id=t.l_id,
            g_id=max(t.g_id, 0),
            u_nodal=t.u_nodal,
            d_nodal=t.d_nodal,
        )
        # intermediate RK stages do not clamp; the last stage of each step does
        self.kernels = {0: load_kernel(spec), self.clamp: load_kernel(replace(spec, clamp=self.clamp))}
        g, pstr = self.g, self.pstr
        # uint64 offsets of each stencil point from the segment's halo start: an
        # unsigned index needs no negative-index fix-up, so the loop vectorises
        self.offsets = np.array(
            [[g * pstr[0] + (m - g) * pstr[d] for m in range(2 * g + 1)] for d in range(self.grid.ndim)],
            dtype=np.uint64,
        )
        self.scale = (0.5 * self.deriv_scale).astype(self.dtype)  # also halves p- + p+
        self.params = np.concatenate([t.u_par.T.ravel(), t.d_par.T.ravel(), [0.0]]).astype(self.dtype)

    def close(self) -> None:
        """Release the generic stage's worker threads (if any)."""
        if hasattr(self, "rhs_stage"):
            self.rhs_stage.close()

    def _interior_view(self, padded: np.ndarray) -> np.ndarray:
        g = self.g
        return padded[tuple(slice(g, g + n) for n in self.grid.shape)]

    def interior(self) -> np.ndarray:
        return self._interior_view(self.buffers[0]).copy()

    def _fill(self, padded: np.ndarray) -> None:
        flat = padded.reshape(-1)
        for d, (n, per) in enumerate(zip(self.grid.shape, self.grid.periodic)):
            outer = int(np.prod(self.pshape[:d]))
            inner = int(np.prod(self.pshape[d + 1:]))
            kernels.fill_ghosts(flat.reshape(outer, n + 2 * self.g, inner), n, self.g, per)

    def _stage(self, vin, vbase, out, a, b, dt, clamp) -> None:
        if hasattr(self, "rhs_stage"):
            self.rhs_stage(vin, vbase, out, a, b, dt, clamp)
        else:
            s, f = self.tables.store, self.dtype.type
            self.kernels[clamp](
                vin.reshape(-1), vbase.reshape(-1), out.reshape(-1), f(a), f(b), f(dt),
                self.shape, self.pstr, self.g, self.scale, self.inv_eps, self.offsets, self.K, self.params,
                s.data, s.offsets, s.strides, self.rows_per, self.n_segments, self.nchunks,
            )
        self._fill(out)

    def step(self, dt: float) -> None:
        """One full TVD-RK step of length ``dt``; the clamp comes after the last stage.

        No stage writes in place (an aliased output would keep LLVM from
        vectorising): stages write into spare buffers, which are then rotated.
        """
        stages = _RK_STAGES[self.settings.rk_order]
        v, spare = self.buffers[0], self.buffers[1:]
        vin = v
        for i, (a, b) in enumerate(stages):
            last = i == len(stages) - 1
            out = spare[0] if last or i == 0 else spare[1]
            if last and out is vin:  # RK2: stage 1 holds the input of the last stage
                out = spare[1]
            self._stage(vin, v, out, a, b, dt, self.clamp if last else 0)
            vin = out
        self.buffers = [vin] + [buf for buf in self.buffers if buf is not vin]


def warmup(dtypes: Sequence[str] = ("float64",)) -> None:
    """Compile (or load from numba's cache) every kernel on a tiny grid."""
    from reachbench.core.systems import make_system

    system = make_system("air3d")
    grid = Grid.for_system(system, (5, 5, 5))
    for dtype in dtypes:
        for accuracy in ("low", "very_high"):
            solve(system, grid, [0.0, 0.01], SolverSettings.with_accuracy(accuracy, dtype=dtype))

