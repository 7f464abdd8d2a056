"""The contract every system honours, as checks a user's system can be put through too.

Each check takes a system and returns its failures, one line each (an empty list: it
passes). ``tests/contract/test_systems.py`` runs them on every registered system and
``reachbench check-system SPEC`` on a user's: one copy of each check. A wrong
Hamiltonian makes every verdict built on it wrong while every solver agrees with
every other, so these are worth running before trusting a run of a new system.

* ``structure``: axes, domain, periodic axes, mode, horizon and parameters agree;
* ``shapes``: target, obstacle, dynamics, inputs and dissipation bounds come back with
  the shapes the solvers use, broadcast grids included, and finite;
* ``parity``: the numpy and the torch formulas agree (torch is imported here only);
* ``hamiltonian``: ``H(x, p) = p . f(x, u*, d*)``, the optimal inputs lie in their
  bounds, and no input from the boxes (their vertices and random draws: brute force)
  does better for its player than the optimal one;
* ``dissipation``: ``alpha_i(x) >= |dH/dp_i|`` (central differences in ``p``);
* ``periodic``: target, obstacle and Hamiltonian take the same values at both ends of
  each periodic axis.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from reachbench.core.systems.base import MODES, AbstractSystem, Box

#: Vertices of an input box are enumerated up to this dimension (2**6 = 64 of them).
MAX_VERTEX_DIM = 6


def _states(system: AbstractSystem, n: int, rng) -> np.ndarray:
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    return lo + (hi - lo) * rng.random((n, system.state_dim))


def _full(v: Any, n: int) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()


def _where(mask: np.ndarray, worst: float, what: str) -> str:
    return f"{what} at {int(mask.sum())} of {mask.size} states (worst {worst:.3g})"


def check_structure(system: AbstractSystem) -> list[str]:
    """Axes, domain, periodic axes, mode, horizon and parameters agree with each other."""
    out = []
    n = len(system.axis_names)
    dom = system.domain
    if not isinstance(dom, Box) or dom.dim != n:
        out.append(f"domain {dom!r} must be a Box with one interval per axis ({n}: "
                   f"{', '.join(system.axis_names)})")
    elif not all(a < b for a, b in zip(dom.lo, dom.hi)):
        out.append(f"domain needs lo < hi on every axis, got lo={dom.lo}, hi={dom.hi}")
    periodic = tuple(system.periodic_axes)
    if len(set(periodic)) != len(periodic) or not all(0 <= a < n for a in periodic):
        out.append(f"periodic_axes {periodic} must be distinct axis indices in 0..{n - 1}")
    for which in ("control_box", "disturbance_box"):
        if not isinstance(getattr(system, which), Box):
            out.append(f"{which} must be a Box (Box((), ()) for none)")
    if system.mode not in MODES:
        out.append(f"mode {system.mode!r} must be one of {MODES}")
    if "horizon" not in system.parameters():
        out.append("horizon must be a parameter field (param(1.0, ...)), so --horizon can set it")
    try:
        system.validate()
    except ValueError as exc:
        out.append(f"validate() refuses the defaults: {exc}")
    return out


def check_shapes(system: AbstractSystem, seed: int = 0) -> list[str]:
    """Every formula answers with one entry per axis (or input) of the batch's shape.

    Also on a sparse grid (axis ``i`` of shape ``(1, .., k, .., 1)``), which the grid
    solver passes: the results must broadcast to the full grid.
    """
    rng = np.random.default_rng(seed)
    out = []
    n, dim = 50, system.state_dim
    x = tuple(_states(system, n, rng).T)
    p = tuple(rng.normal(size=(n, dim)).T)

    def entries(name: str, value: Any, count: int) -> None:
        if not isinstance(value, tuple) or len(value) != count:
            out.append(f"{name} must return a tuple of {count} entries, got "
                       f"{type(value).__name__} of {len(value) if hasattr(value, '__len__') else '?'}")
            return
        for i, v in enumerate(value):
            one(f"{name}[{i}]", v)

    def one(name: str, value: Any, shape: tuple[int, ...] = (n,)) -> None:
        try:
            full = np.broadcast_to(np.asarray(value, dtype=float), shape)
        except ValueError:
            out.append(f"{name} has shape {np.shape(value)}, which does not broadcast to {shape}")
            return
        if not np.all(np.isfinite(full)):
            out.append(f"{name} is not finite at {int((~np.isfinite(full)).sum())} of "
                       f"{full.size} states in the domain")

    one("target(x)", system.target(x, np))
    if system.has_obstacle:
        one("obstacle(x)", system.obstacle(x, np))
    u, d = system.optimal_control(x, p, np), system.optimal_disturbance(x, p, np)
    entries("optimal_control", u, system.control_box.dim)
    entries("optimal_disturbance", d, system.disturbance_box.dim)
    if len(u) == system.control_box.dim and len(d) == system.disturbance_box.dim:
        entries("dynamics", system.dynamics(x, u, d, np), dim)
    one("hamiltonian", system.hamiltonian(x, p, np))
    alphas = system.dissipation_bounds(x, np)
    entries("dissipation_bounds", alphas, dim)
    for i, a in enumerate(alphas if isinstance(alphas, tuple) else ()):
        if np.any(np.asarray(a, dtype=float) < 0):
            out.append(f"dissipation_bounds[{i}] is negative somewhere (a bound on |dH/dp| is >= 0)")
    sizes = [3 + i % 2 for i in range(dim)]
    axes = []
    for i, k in enumerate(sizes):
        shape = [1] * dim
        shape[i] = k
        axes.append(np.linspace(system.domain.lo[i], system.domain.hi[i], k).reshape(shape))
    one("target on a broadcast grid", system.target(tuple(axes), np), tuple(sizes))
    if system.has_obstacle:
        one("obstacle on a broadcast grid", system.obstacle(tuple(axes), np), tuple(sizes))
    return out


def check_parity(system: AbstractSystem, seed: int = 0, rtol: float = 1e-12,
                 atol: float = 1e-12) -> list[str]:
    """The numpy and torch (float64) formulas agree on random states and costates."""
    import torch

    rng = np.random.default_rng(seed)
    n = 64
    x = _states(system, n, rng)
    p = rng.normal(size=(n, system.state_dim))
    xn, pn = tuple(x.T), tuple(p.T)
    xt = tuple(torch.tensor(x, dtype=torch.float64).unbind(-1))
    pt = tuple(torch.tensor(p, dtype=torch.float64).unbind(-1))
    pairs: list[tuple[str, Any, Any]] = [
        ("hamiltonian", system.hamiltonian(xn, pn, np), system.hamiltonian(xt, pt, torch)),
        ("target", system.target(xn, np), system.target(xt, torch)),
    ]
    for name in ("optimal_control", "optimal_disturbance"):
        a, b = getattr(system, name)(xn, pn, np), getattr(system, name)(xt, pt, torch)
        pairs += [(f"{name}[{i}]", u, v) for i, (u, v) in enumerate(zip(a, b))]
    pairs += [(f"dissipation_bounds[{i}]", a, b) for i, (a, b) in
              enumerate(zip(system.dissipation_bounds(xn, np), system.dissipation_bounds(xt, torch)))]
    if system.has_obstacle:
        pairs.append(("obstacle", system.obstacle(xn, np), system.obstacle(xt, torch)))
    out = []
    for name, a, b in pairs:
        b = b.detach().cpu().numpy() if isinstance(b, torch.Tensor) else b
        a, b = _full(a, n), _full(b, n)
        bad = ~np.isclose(a, b, rtol=rtol, atol=atol)
        if bad.any():
            out.append(f"parity: {name} differs between numpy and torch "
                       + _where(bad, float(np.max(np.abs(a - b))), "(|difference|)"))
    return out


def _vertices(lo: list[np.ndarray], hi: list[np.ndarray]) -> list[tuple[np.ndarray, ...]]:
    if not lo or len(lo) > MAX_VERTEX_DIM:
        return []
    return [tuple(h if c else l for c, l, h in zip(corner, lo, hi))
            for corner in itertools.product((0, 1), repeat=len(lo))]


def check_hamiltonian(system: AbstractSystem, seed: int = 1, n: int = 200,
                      draws: int = 5) -> list[str]:
    """``H = p . f(x, u*, d*)``; ``u*``, ``d*`` in their bounds; no input of the boxes beats them.

    Brute force over the input sets: each box's vertices (up to
    :data:`MAX_VERTEX_DIM` inputs) and ``draws`` uniform draws, at the state-dependent
    bounds where the system has them. Avoid: the control maximises and the disturbance
    minimises ``p . f``; reach: the reverse.
    """
    rng = np.random.default_rng(seed)
    x = tuple(_states(system, n, rng).T)
    p = tuple(rng.normal(size=(n, system.state_dim)).T)
    u = system.optimal_control(x, p, np)
    d = system.optimal_disturbance(x, p, np)
    h = _full(system.hamiltonian(x, p, np), n)

    def pf(uu, dd) -> np.ndarray:
        return _full(sum(pi * fi for pi, fi in zip(p, system.dynamics(x, uu, dd, np))), n)

    out = []
    attained = pf(u, d)
    bad = ~np.isclose(attained, h, rtol=0, atol=1e-10 * (1 + np.abs(h)))
    if bad.any():
        out.append("hamiltonian: H(x, p) != p . f(x, u*, d*) "
                   + _where(bad, float(np.max(np.abs(attained - h))), "(|difference|)"))

    def bounds(which: str, box: Box) -> list[tuple[np.ndarray, np.ndarray]]:
        own = getattr(system, f"{which}_bounds", None)
        lo, hi = own(x, np) if own is not None else (box.lo, box.hi)
        return [(_full(a, n), _full(b, n)) for a, b in zip(lo, hi)]

    players = (("control", system.control_box, u, 1.0), ("disturbance", system.disturbance_box,
                                                         d, -1.0))
    for which, box, best, role in players:
        b = bounds(which, box)
        for j, ((lo, hi), v) in enumerate(zip(b, best)):
            v = _full(v, n)
            if np.any(lo > hi):
                out.append(f"{which}_bounds: lo > hi for input {j} at some states")
            outside = (v < lo - 1e-9) | (v > hi + 1e-9)
            if outside.any():
                out.append(f"optimal_{which}[{j}] leaves its bounds "
                           + _where(outside, float(np.max(np.maximum(lo - v, v - hi))),
                                    "(distance)"))
        lo_s, hi_s = [a for a, _ in b], [c for _, c in b]
        trials = _vertices(lo_s, hi_s) + [tuple(a + (c - a) * rng.random(n) for a, c in b)
                                          for _ in range(draws if b else 0)]
        # this player maximises p . f when role * (+1 avoid, -1 reach) > 0: from the mode
        # itself, not control_sign, which a wrong system may have wrong too
        sense = role * (1.0 if system.mode == "avoid" else -1.0)
        worst = np.zeros(n, dtype=bool)
        gain = 0.0
        for alt in trials:
            value = pf(alt, d) if which == "control" else pf(u, alt)
            better = sense * (value - h)
            beaten = better > 1e-10 * (1 + np.abs(h))
            worst |= beaten
            gain = max(gain, float(better.max()))
        if worst.any():
            role_text = "maximises" if sense > 0 else "minimises"
            out.append(f"hamiltonian: an input from the {which} box beats optimal_{which} "
                       f"(the {which} {role_text} in {system.mode} mode) "
                       + _where(worst, gain, "(by)"))
    return out


def check_dissipation(system: AbstractSystem, seed: int = 2, n: int = 300,
                      eps: float = 1e-6) -> list[str]:
    """``alpha_i(x) >= |dH/dp_i|`` by central differences of ``H`` in ``p``."""
    rng = np.random.default_rng(seed)
    x = tuple(_states(system, n, rng).T)
    p = rng.normal(size=(n, system.state_dim))
    alphas = system.dissipation_bounds(x, np)
    out = []
    for i in range(system.state_dim):
        dp = np.zeros_like(p)
        dp[:, i] = eps
        slope = (system.hamiltonian(x, tuple((p + dp).T), np)
                 - system.hamiltonian(x, tuple((p - dp).T), np)) / (2 * eps)
        excess = np.abs(_full(slope, n)) - _full(alphas[i], n)
        bad = excess > 1e-6
        if bad.any():
            out.append(f"dissipation_bounds[{i}] ({system.axis_names[i]}) is below |dH/dp_{i}| "
                       + _where(bad, float(excess.max()), "(by)"))
    return out


def check_periodic(system: AbstractSystem, seed: int = 3, n: int = 100) -> list[str]:
    """Target, obstacle and Hamiltonian agree at both ends of each periodic axis."""
    rng = np.random.default_rng(seed)
    out = []
    for axis in system.periodic_axes:
        x = _states(system, n, rng)
        p = tuple(rng.normal(size=(n, system.state_dim)).T)
        lo, hi = x.copy(), x.copy()
        lo[:, axis], hi[:, axis] = system.domain.lo[axis], system.domain.hi[axis]
        fns: list[tuple[str, Callable[[tuple], Any]]] = [
            ("target", lambda s: system.target(s, np)),
            ("hamiltonian", lambda s: system.hamiltonian(s, p, np))]
        if system.has_obstacle:
            fns.append(("obstacle", lambda s: system.obstacle(s, np)))
        for name, fn in fns:
            a, b = _full(fn(tuple(lo.T)), n), _full(fn(tuple(hi.T)), n)
            bad = ~np.isclose(a, b, rtol=1e-9, atol=1e-9)
            if bad.any():
                out.append(f"periodic axis {system.axis_names[axis]}: {name} differs at its "
                           f"two ends {system.domain.lo[axis]:g} and {system.domain.hi[axis]:g} "
                           + _where(bad, float(np.max(np.abs(a - b))), "(|difference|)"))
    return out


#: Every check by name, in the order ``check-system`` runs them (structure first: the
#: others assume its shapes).
CHECKS: dict[str, Callable[[AbstractSystem], list[str]]] = {
    "structure": check_structure, "shapes": check_shapes, "parity": check_parity,
    "hamiltonian": check_hamiltonian, "dissipation": check_dissipation,
    "periodic": check_periodic,
}


def run_checks(system: AbstractSystem) -> list[tuple[str, str]]:
    """``(check, failure)`` for every failure of every check; ``[]``: the system passes.

    A check that raises (the user's formula fails on arrays, a shape mismatch) counts
    as one failure naming the exception; the later checks still run.
    """
    failures = []
    for name, check in CHECKS.items():
        try:
            failures += [(name, line) for line in check(system)]
        except Exception as exc:  # noqa: BLE001 - the user's formulas: any error is a failure
            failures.append((name, f"raised {type(exc).__name__}: {exc}"))
        if name == "structure" and failures:
            break  # the other checks index axes and boxes by these sizes
    return failures
