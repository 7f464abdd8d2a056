"""The ``hj`` solver in a run: hj_reachability (JAX) as a peer of the grid solver.

It solves the run's system on the run's grid at the run's saved times with the
same preset (``--accuracy``), precision (``--dtype``), CFL number and problem as the
grid solver, through the one generic adapter of
:mod:`reachbench.harness.runners.hj_worker`. JAX's x64 switch is process-wide, so the
solve runs in a child process (``python -m reachbench.harness.runners.hj_worker``)
and comes back as a ``value.npz``; this process never imports JAX. The result is
cached under ``RESULTS/cache/hj`` keyed by everything that determines it, the
versions of hj_reachability, jax and jaxlib included.

``--threads`` is not applied (XLA picks its own); ``--dissipation local`` is refused
(hj_reachability's bound for control-affine dynamics is the global one).
"""

from __future__ import annotations

import importlib.metadata
import json
import logging
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from reachbench.core import cfl
from reachbench.core.errors import Diverged, ResourceError, UsageError
from reachbench.core.hashing import digest, source_hash, system_source_hash
from reachbench.core.systems import ControlAffineSystem, spec_entry
from reachbench.core.value import ValueFunction
from reachbench.harness.context import RunContext, SolverRecord
from reachbench.harness.solvers import SOLVERS
from reachbench.harness.integrity import private_copy

log = logging.getLogger(__name__)

NAME = "hj"
WORKER = "reachbench.harness.runners.hj_worker"
ACCURACIES = ("low", "medium", "high", "very_high")  # --accuracy is hj's with_accuracy name
#: The distributions whose versions decide the numbers (part of the cache key).
PEERS = ("hj-reachability", "jax", "jaxlib")
#: The same default limit on time steps as the grid solver's.
DEFAULT_MAX_STEPS = 100_000
#: The child's peak memory, measured (Air3D 41^3 to 121^3, float64 and float32): JAX's
#: runtime plus about ``item * (n_saved + 12 * ndim)`` bytes per node.
BASE_BYTES = 320 * 2**20
WORK_ARRAYS_PER_AXIS = 12


def _problem(request) -> str:
    problem = request.options.get("problem") or request.system.default_problem
    if problem == "brat" and not request.system.has_obstacle:
        raise UsageError(f"--problem brat needs an obstacle, and {request.system.name} has none")
    return problem


def validate_options(request) -> None:
    """Refuse, in one line, what hj cannot do here, before anything is written.

    Raises
    ------
    UsageError
        hj_reachability or jax missing (naming the install command), a system that is
        not control-affine, or an option the peer cannot honour.
    ResourceError
        When the solve would not fit in memory or needs too many time steps.
    """
    reason = SOLVERS[NAME].unavailable()
    if reason:
        raise UsageError(f"--solvers {NAME} {reason}")
    system, opts = request.system, request.options
    if not isinstance(system, ControlAffineSystem):
        raise UsageError(f"--solvers {NAME}: {system.name} is not control-affine, and the "
                         "hj_reachability adapter needs drift, control_matrix and "
                         f"disturbance_matrix; drop {NAME} from --solvers (the grid solver "
                         "takes any system's Hamiltonian)")
    if system.has_state_bounds:
        raise UsageError(f"--solvers {NAME}: {system.name} has input bounds that depend on the "
                         "state, and hj_reachability's input sets are constant boxes; drop "
                         f"{NAME} from --solvers")
    if not system.has_box_inputs:
        raise UsageError(f"--solvers {NAME}: {system.name} draws an input from a ball, and this "
                         f"adapter passes hj_reachability boxes only; drop {NAME} from --solvers")
    if spec_entry(system).get("spec", "") is None:
        raise UsageError(f"--solvers {NAME}: {system.name} was handed over in Python, and the "
                         f"{NAME} worker process re-creates its system by name; give it as "
                         "FILE.py:CLASS or drop hj")
    _problem(request)
    checks = (("accuracy", "very_high", ACCURACIES), ("dtype", "float64", ("float64", "float32")),
              ("dissipation", "global", ("global",)))
    for key, default, allowed in checks:
        if opts.get(key, default) not in allowed:
            raise UsageError(f"--{key} {opts.get(key)!r}: the {NAME} solver (hj_reachability) "
                             f"supports {', '.join(allowed)}; change it or drop {NAME} from --solvers")
    cfl = float(opts.get("cfl", 0.75))
    if not 0 < cfl <= 1:
        raise UsageError(f"--cfl {cfl!r}: must lie in (0, 1]")
    check_memory(request)
    check_steps(request)


def estimate_bytes(grid, dtype: str, n_saved: int) -> int:
    """Peak bytes of the child process (see :data:`BASE_BYTES`)."""
    item = np.dtype(dtype).itemsize
    return BASE_BYTES + item * grid.size * (n_saved + WORK_ARRAYS_PER_AXIS * grid.ndim)


def check_memory(request) -> int:
    from reachbench.core import resources

    need = estimate_bytes(request.grid, request.options.get("dtype", "float64"),
                          len(request.times) + 1)  # the child holds every saved time
    avail, source = resources.available_memory()
    if need > 0.8 * avail:
        raise ResourceError(
            f"{NAME}: grid {'x'.join(map(str, request.grid.shape))} needs an estimated "
            f"{need / 2**30:.1f} GiB, over {0.8 * avail / 2**30:.1f} GiB (80% of {source}); use a "
            "smaller --grid, fewer --times, or --dtype float32")
    return need


def count_steps(request) -> float | int:
    """hj_reachability's steps: full CFL steps of ``cfl / rate``, then the rest of each saved
    interval -- the count of :func:`reachbench.core.cfl.count_steps` at the run's ``--cfl``."""
    return cfl.count_steps(request.system, request.grid,
                           [float(t) for t in request.times],
                           float(request.options.get("cfl", 0.75)))


def check_steps(request) -> float:
    limit = request.options.get("max_steps") or DEFAULT_MAX_STEPS
    steps = count_steps(request)
    if steps > limit:
        what = "an unbounded number of" if not math.isfinite(steps) else f"{steps:,.0f}"
        raise ResourceError(f"{NAME}: the CFL rule needs {what} time steps on this grid, over the "
                            f"limit of {int(limit):,}; check --cfl, --horizon and --set, use a "
                            "coarser --grid, or raise the limit with --max-steps")
    return steps


def peer_versions() -> dict[str, str]:
    return {name: importlib.metadata.version(name) for name in PEERS}


def cache_spec(request) -> dict:
    """Everything that determines the hj solution (the cache key is its digest)."""
    opts, system = request.options, request.system
    here = Path(__file__).parent
    return {
        "solver": NAME,
        "versions": peer_versions(),
        "adapter_source": source_hash([here / "hj_worker.py"]),
        "system": system.name,
        # an outside system: the worker process re-creates it from its spec
        **{f"system_{k}": v for k, v in spec_entry(system).items()},
        "system_source": system_source_hash(system),
        "parameters": system.parameters(),
        "grid": request.grid.to_dict(),
        "times": [float(t) for t in request.times],
        "save": opts.get("save", "all"),
        "accuracy": opts.get("accuracy", "very_high"),
        "dtype": opts.get("dtype", "float64"),
        "cfl": float(opts.get("cfl", 0.75)),
        "problem": _problem(request),
    }


def solve(request, spec: dict) -> ValueFunction:
    """Run the worker in a child process on ``spec``; its ValueFunction."""
    from reachbench.harness.runners.hj_worker import DIVERGED_EXIT

    root = Path(__file__).resolve().parents[3]  # the checkout holding reachbench
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(root), env.get("PYTHONPATH")) if p)
    with tempfile.TemporaryDirectory(prefix="reachbench-hj-") as tmp:
        job, out = Path(tmp) / "request.json", Path(tmp) / "value.npz"
        job.write_text(json.dumps({**spec, "metadata": {
            "solver": NAME, "n_steps": count_steps(request),
            "clamp": {"brt": "V <- min(V, l) after each full RK step",
                      "brat": "V <- max(min(V, l), g) after each full RK step",
                      "brs": "none"}[spec["problem"]]}}))
        proc = subprocess.run([sys.executable, "-m", WORKER, str(job), str(out)],
                              capture_output=True, text=True, env=env)
        if proc.returncode == DIVERGED_EXIT:
            raise Diverged((proc.stderr.strip().splitlines() or ["hj_reachability diverged"])[-1])
        if proc.returncode != 0 or not out.exists():
            raise RuntimeError(f"the hj_reachability worker failed (exit {proc.returncode}):\n"
                               f"{proc.stderr[-4000:]}")
        vf = ValueFunction.load(out)
    if spec["save"] != "all":
        vf = ValueFunction(vf.values[-1:], vf.times[-1:], vf.grid, vf.metadata)
    return vf


def run(ctx: RunContext) -> None:
    req = ctx.request
    spec = cache_spec(req)
    key = digest(spec)
    if req.use_cache:  # computed once across processes (see ResultStore.get_or_compute)
        vf, hit = ctx.store.get_or_compute(NAME, spec, lambda: solve(req, spec))
    else:
        vf, hit = solve(req, spec), False
    meta = vf.metadata
    if hit:
        ctx.note(f"{NAME}: reused cached solution {key[:12]} ({ctx.store.path(NAME, key)})")
    else:
        ctx.note(f"{NAME}: solved {req.system.name} on {'x'.join(map(str, req.grid.shape))} with "
                 f"hj_reachability {spec['versions']['hj-reachability']} ({spec['accuracy']}, "
                 f"{meta['wall_time_s']:.1f} s + {meta['compile_time_s']:.1f} s compiling)")
    if req.options.get("threads") is not None:
        ctx.note(f"{NAME}: --threads is not applied to hj_reachability (XLA picks its own)")
    ctx.values[NAME] = vf
    ctx.models[NAME] = vf
    target = ctx.solver_dir(NAME) / "value.npz"
    cached = ctx.store.path(NAME, key)
    if req.use_cache and cached.exists():  # its own copy: never a link into the cache
        private_copy(cached, target)
    else:
        vf.save(target)
    ctx.add_metric(NAME, "solve_time", meta["wall_time_s"], "s")
    ctx.add_metric(NAME, "compile_time", meta["compile_time_s"], "s")
    ctx.add_metric(NAME, "cache_hit", float(hit), "bool")
    ctx.add_metric(NAME, "time_steps", meta["n_steps"], "count")
    ctx.add_metric(NAME, "grid_points", req.grid.size, "count")
    ctx.add_metric(NAME, "brt_volume_fraction", float((vf.final <= 0).mean()), "fraction")
    ctx.manifest["hj_solver"] = {"cache_key": key, "cache_hit": hit, **meta}
    params = {k: spec[k] for k in ("accuracy", "dtype", "cfl", "problem", "versions")}
    params.update(grid=list(req.grid.shape), dissipation="global")
    ctx.record(SolverRecord(NAME, trained=False, parameters=params, cache_key=key))
