"""The ``hj`` solver's child process: hj_reachability (JAX) on a reachbench system.

    python -m reachbench.harness.runners.hj_worker REQUEST.json VALUE.npz

JAX's x64 switch is process-wide, so every solve runs in a process of its own
(:mod:`reachbench.harness.runners.hj` starts it); this module imports JAX only
inside its functions. :func:`hj_dynamics` is the one adapter from any
:class:`~reachbench.core.systems.ControlAffineSystem` to hj_reachability's
``ControlAndDisturbanceAffineDynamics``: it evaluates the system's own ``drift``,
``control_matrix`` and ``disturbance_matrix`` with ``xp = jax.numpy``, so no
system is written twice (``benchmarks/test_grid.py`` uses it too).

The discretisation is hj_reachability's ``SolverSettings.with_accuracy`` preset with
global Lax-Friedrichs and the run's CFL number; the initial value and the clamps are
the grid solver's: ``V(x, 0) = l(x)`` (``max(l, g)`` for a BRAT), then after each full
RK step BRT ``V <- min(V, l)``, BRAT ``V <- max(min(V, l), g)``, BRS none (hj's
``value_postprocessor``). Time runs backwards in hj_reachability: the time-to-go
``tau`` is hj's ``t = -tau``.
"""

from __future__ import annotations

import json
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from reachbench.core.errors import Diverged

#: The child's exit code when the value function became non-finite (the CLI's 3).
DIVERGED_EXIT = 3
ACCURACIES = ("low", "medium", "high", "very_high")  # hj's with_accuracy names


def configure(dtype: str) -> None:
    """Set JAX's process-wide precision; call before any JAX array exists."""
    import jax

    jax.config.update("jax_enable_x64", dtype == "float64")


def _array(values) -> Any:
    """Numbers as a JAX array of the process's float type (float64 only with x64 on)."""
    import jax.numpy as jnp

    return jnp.asarray(np.asarray(values, dtype=float), dtype=jnp.zeros(()).dtype)


def hj_dynamics(system) -> Any:
    """hj_reachability dynamics that evaluate ``system``'s own control-affine formulas.

    Entries the system returns as plain numbers (structural zeros, constants) are
    broadcast; a system without controls or disturbances gets an empty box.
    """
    if system.has_state_bounds:
        raise ValueError(f"{system.name} has input bounds that depend on the state; "
                         "hj_reachability's input sets are constant boxes")
    import hj_reachability as hj
    import jax.numpy as jnp

    def components(state):
        return tuple(state[i] for i in range(system.state_dim))

    def column(entries, like):
        return jnp.stack([jnp.broadcast_to(jnp.asarray(e, like.dtype), like.shape)
                          for e in entries])

    def matrix(rows, m, state):
        if m == 0:
            return jnp.zeros((system.state_dim, 0), state.dtype)
        return jnp.stack([column(row, state[0]) for row in rows])

    def box(b):
        return hj.sets.Box(_array(b.lo), _array(b.hi))

    class Dynamics(hj.ControlAndDisturbanceAffineDynamics):
        def open_loop_dynamics(self, state, time):
            return column(system.drift(components(state), jnp), state[0])

        def control_jacobian(self, state, time):
            return matrix(system.control_matrix(components(state), jnp),
                          system.control_box.dim, state)

        def disturbance_jacobian(self, state, time):
            return matrix(system.disturbance_matrix(components(state), jnp),
                          system.disturbance_box.dim, state)

    modes = ("max", "min") if system.mode == "avoid" else ("min", "max")
    return Dynamics(*modes, box(system.control_box), box(system.disturbance_box))


def hj_grid(grid) -> Any:
    """hj_reachability's grid with the nodes of ``grid`` (periodic axes exclude ``hi``)."""
    import hj_reachability as hj

    bc = hj.boundary_conditions
    return hj.Grid.from_lattice_parameters_and_boundary_conditions(
        hj.sets.Box(_array(grid.lo), _array(grid.hi)),
        tuple(grid.shape),
        tuple(bc.periodic if p else bc.extrapolate_away_from_zero for p in grid.periodic))


def solve(system, grid, times, *, accuracy: str, problem: str,
          cfl: float = 0.75) -> tuple[np.ndarray, dict[str, float]]:
    """``(values, timings)``: V at each time-to-go of ``times`` on ``grid``.

    The first interval is stepped once beforehand to compile (``compile_time_s``),
    so ``wall_time_s`` is the march alone, as the grid solver reports it.
    """
    import hj_reachability as hj
    import jax.numpy as jnp

    if accuracy not in ACCURACIES:
        raise ValueError(f"accuracy {accuracy!r}; choose from {ACCURACIES}")
    x = grid.components(sparse=True)
    l = _array(np.broadcast_to(system.target(x, np), grid.shape))
    if problem == "brat":
        g = _array(np.broadcast_to(system.obstacle(x, np), grid.shape))
        post, v0 = (lambda t, v: jnp.maximum(jnp.minimum(v, l), g)), jnp.maximum(l, g)
    elif problem == "brt":
        post, v0 = (lambda t, v: jnp.minimum(v, l)), l
    else:
        post, v0 = hj.solver.identity, l
    settings = hj.SolverSettings.with_accuracy(accuracy, value_postprocessor=post, CFL_number=cfl)
    dynamics, hgrid = hj_dynamics(system), hj_grid(grid)

    def step(values, tau_from, tau_to):
        return hj.step(settings, dynamics, hgrid, -float(tau_from), values, -float(tau_to),
                       progress_bar=False)

    started = time.perf_counter()
    step(v0, 0.0, 1e-9 * float(times[1])).block_until_ready()  # compile (one short step)
    compiled = time.perf_counter()
    out = np.empty((len(times), *grid.shape), dtype=np.dtype(str(l.dtype)))
    out[0] = np.asarray(v0)
    values = v0
    for k in range(1, len(times)):
        values = step(values, times[k - 1], times[k])
        out[k] = np.asarray(values)  # waits for the step
        if not np.all(np.isfinite(out[k])):
            raise Diverged(f"hj_reachability: the value function became non-finite before "
                           f"tau={times[k]:g}; lower --cfl (now {cfl})")
    return out, {"compile_time_s": compiled - started,
                 "wall_time_s": time.perf_counter() - compiled}


def main(argv: list[str]) -> int:
    """Solve the request in ``argv[0]`` (JSON) and write the ValueFunction to ``argv[1]``."""
    request = json.loads(Path(argv[0]).read_text())
    configure(request["dtype"])
    import hj_reachability
    import jax

    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system
    from reachbench.core.value import ValueFunction

    system = make_system(request.get("system_spec") or request["system"], request["parameters"])
    g = request["grid"]
    grid = Grid(tuple(g["lo"]), tuple(g["hi"]), tuple(g["shape"]), tuple(g["periodic"]))
    times = np.asarray(request["times"], dtype=float)
    try:
        values, timings = solve(system, grid, times, accuracy=request["accuracy"],
                                problem=request["problem"], cfl=request["cfl"])
    except Diverged as exc:
        print(exc, file=sys.stderr)
        return DIVERGED_EXIT
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # KiB on Linux
    meta = {**request["metadata"], **timings, "peak_rss_bytes": peak,
            "jax_backend": jax.default_backend(),
            "versions": {"hj_reachability": hj_reachability.__version__,
                         "jax": jax.__version__}}
    ValueFunction(values, times, grid, meta).save(argv[1])
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
