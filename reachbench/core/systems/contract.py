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
  sets, and no input drawn from the declared sets (a box's vertices and uniform draws,
  a ball's axis points, uniform draws in it and on its sphere: brute force) does
  better for its player than the optimal one;
* ``dissipation``: ``alpha_i(x) >= |dH/dp_i|`` (central differences in ``p``);
* ``periodic``: target, obstacle and Hamiltonian take the same values at both ends of
  each periodic axis.

Tolerances are relative to the magnitudes involved (``rtol * scale + atol``, the
scale ``sum_i |p_i| |f_i|`` for a value of ``p . f``): a system with speeds in the
hundreds carries rounding errors far above any fixed absolute tolerance.

One module over 300 lines: the checks share their samplers and tolerances, and
``check-system`` reads them as one list.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Any

import numpy as np

from reachbench.core.systems.base import MODES, AbstractSystem, Box, ControlAffineSystem
from reachbench.core.systems.input_bounds import Ball, ball_draws

#: Vertices of an input box are enumerated up to this dimension (2**6 = 64 of them).
MAX_VERTEX_DIM = 6

#: Relative and absolute tolerance of a value of ``p . f`` (the Hamiltonian): float64
#: rounding of a sum of products is a few ulps of ``sum_i |p_i f_i|``.
RTOL, ATOL = 1e-9, 1e-10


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
    for which in ("control", "disturbance"):
        box = getattr(system, f"{which}_box")
        if not isinstance(box, Box):
            out.append(f"{which}_box must be a Box (Box((), ()) for none)")
            continue
        own = getattr(system, f"{which}_set", box)
        if isinstance(own, Ball):
            hull = own.box
            if own.dim != box.dim or any(a > b for a, b in zip(box.lo, hull.lo)) \
                    or any(a < b for a, b in zip(box.hi, hull.hi)):
                out.append(f"{which}_box {box} must contain the bounding box {hull} of "
                           f"{which}_set {own} (return self.{which}_set.box)")
            own_bounds = getattr(type(system), f"{which}_bounds", None)
            if own_bounds is not None and own_bounds is not getattr(ControlAffineSystem,
                                                                    f"{which}_bounds"):
                out.append(f"{which}_bounds is overridden, but {which}_set is a Ball, "
                           "which does not read it (a ball does not depend on the state)")
        elif not isinstance(own, Box):
            out.append(f"{which}_set must be a Box or a Ball, got {type(own).__name__}")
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
        # atol scaled by the quantity's magnitude: a Hamiltonian of large terms that
        # cancel to ~0 carries their rounding, not its own
        bad = ~np.isclose(a, b, rtol=rtol, atol=atol * (1 + float(np.max(np.abs(a)))))
        if bad.any():
            out.append(f"parity: {name} differs between numpy and torch "
                       + _where(bad, float(np.max(np.abs(a - b))), "(|difference|)"))
    return out


def _vertices(lo: list[np.ndarray], hi: list[np.ndarray]) -> list[tuple[np.ndarray, ...]]:
    if not lo or len(lo) > MAX_VERTEX_DIM:
        return []
    return [tuple(h if c else l for c, l, h in zip(corner, lo, hi))
            for corner in itertools.product((0, 1), repeat=len(lo))]


def _input_trials(own: Any, bounds: list[tuple[np.ndarray, np.ndarray]], n: int, rng,
                  draws: int) -> list[tuple[np.ndarray, ...]]:
    """Inputs drawn from one player's declared set: a box's vertices and uniform draws
    within its bounds at each state; a ball's ``c +/- r e_j``, uniform draws in it and on
    its sphere (where a maximiser of a linear function lies)."""
    if isinstance(own, Ball):
        axes = [tuple(_full(c + (sgn * own.radius if k == j else 0.0), n)
                      for k, c in enumerate(own.centre))
                for j in range(own.dim) for sgn in (-1.0, 1.0)]
        return axes + [ball_draws(own, n, rng, surface=k % 2 == 1) for k in range(2 * draws)]
    lo_s, hi_s = [a for a, _ in bounds], [c for _, c in bounds]
    return _vertices(lo_s, hi_s) + [tuple(a + (c - a) * rng.random(n) for a, c in bounds)
                                    for _ in range(draws if bounds else 0)]


def _outside(own: Any, bounds, best, n: int) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``(what, mask, distance)`` where an optimal input leaves its set."""
    if isinstance(own, Ball):
        dist = np.sqrt(sum((_full(v, n) - c) ** 2 for v, c in zip(best, own.centre))) - own.radius
        return [("", dist > 1e-9 * (1 + own.radius), dist)]
    out = []
    for j, ((lo, hi), v) in enumerate(zip(bounds, best)):
        v = _full(v, n)
        tol = 1e-9 * (1 + np.maximum(np.abs(lo), np.abs(hi)))
        out.append((f"[{j}]", (v < lo - tol) | (v > hi + tol), np.maximum(lo - v, v - hi)))
    return out


def check_hamiltonian(system: AbstractSystem, seed: int = 1, n: int = 200,
                      draws: int = 5) -> list[str]:
    """``H = p . f(x, u*, d*)``; ``u*``, ``d*`` in their sets; no input of the sets beats them.

    Brute force over the declared input sets (``control_set`` where the system has
    one, else ``control_box``; the same for the disturbance): a box's vertices (up to
    :data:`MAX_VERTEX_DIM` inputs) and ``draws`` uniform draws, at the state-dependent
    bounds where the system has them; a ball's axis points and ``draws`` uniform draws
    in it and as many on its sphere. Avoid: the control maximises and the disturbance
    minimises ``p . f``; reach: the reverse. Equalities and "beats" hold to
    ``RTOL * sum_i |p_i| |f_i| + ATOL``.
    """
    rng = np.random.default_rng(seed)
    x = tuple(_states(system, n, rng).T)
    p = tuple(rng.normal(size=(n, system.state_dim)).T)
    u = system.optimal_control(x, p, np)
    d = system.optimal_disturbance(x, p, np)
    h = _full(system.hamiltonian(x, p, np), n)

    def pf(uu, dd) -> tuple[np.ndarray, np.ndarray]:
        """``p . f(x, uu, dd)`` and its scale ``sum_i |p_i| |f_i|``."""
        f = system.dynamics(x, uu, dd, np)
        return (_full(sum(pi * fi for pi, fi in zip(p, f)), n),
                _full(sum(np.abs(pi * fi) for pi, fi in zip(p, f)), n))

    out = []
    attained, scale = pf(u, d)
    bad = ~(np.abs(attained - h) <= RTOL * (scale + np.abs(h)) + ATOL)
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
        own = getattr(system, f"{which}_set", box)
        kind = "ball" if isinstance(own, Ball) else "box"
        b = [] if kind == "ball" else bounds(which, box)
        if any(np.any(lo > hi) for lo, hi in b):
            out.append(f"{which}_bounds: lo > hi at some states")
        for what, mask, dist in _outside(own, b, best, n):
            if mask.any():
                out.append(f"optimal_{which}{what} leaves its {kind} "
                           + _where(mask, float(np.max(dist)), "(distance)"))
        # this player maximises p . f when role * (+1 avoid, -1 reach) > 0: from the mode
        # itself, not control_sign, which a wrong system may have wrong too
        sense = role * (1.0 if system.mode == "avoid" else -1.0)
        worst = np.zeros(n, dtype=bool)
        gain = 0.0
        for alt in _input_trials(own, b, n, rng, draws):
            value, alt_scale = pf(alt, d) if which == "control" else pf(u, alt)
            better = sense * (value - h)
            beaten = better > RTOL * (alt_scale + scale + np.abs(h)) + ATOL
            worst |= beaten
            gain = max(gain, float(better.max()))
        if worst.any():
            role_text = "maximises" if sense > 0 else "minimises"
            out.append(f"hamiltonian: an input from the {which} {kind} beats optimal_{which} "
                       f"(the {which} {role_text} in {system.mode} mode) "
                       + _where(worst, gain, "(by)"))
    return out


def check_dissipation(system: AbstractSystem, seed: int = 2, n: int = 300,
                      eps: float = 1e-6) -> list[str]:
    """``alpha_i(x) >= |dH/dp_i|`` by central differences of ``H`` in ``p``.

    To ``1e-6 (1 + alpha_i)`` plus the rounding of ``H`` (a few ulps of ``|H|``)
    divided by the step, ``1e-15 |H| / eps``.
    """
    rng = np.random.default_rng(seed)
    x = tuple(_states(system, n, rng).T)
    p = rng.normal(size=(n, system.state_dim))
    alphas = system.dissipation_bounds(x, np)
    out = []
    for i in range(system.state_dim):
        dp = np.zeros_like(p)
        dp[:, i] = eps
        h_plus = _full(system.hamiltonian(x, tuple((p + dp).T), np), n)
        h_minus = _full(system.hamiltonian(x, tuple((p - dp).T), np), n)
        slope = (h_plus - h_minus) / (2 * eps)
        alpha = _full(alphas[i], n)
        excess = np.abs(slope) - alpha
        # H's own rounding (a few ulps of |H|) divided by the step 2 eps
        bad = excess > 1e-6 * (1 + np.abs(alpha)) + 1e-15 * np.maximum(np.abs(h_plus),
                                                                        np.abs(h_minus)) / eps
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
            bad = ~np.isclose(a, b, rtol=1e-9, atol=1e-9 * (1 + float(np.max(np.abs(a)))))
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
