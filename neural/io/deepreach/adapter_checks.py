"""A user's DeepReach class held against itself (``reachbench check-system RUN_DIR --dynamics``).

Beside the contract every system passes (:mod:`reachbench.core.systems.contract`, run on
the adapted system), these checks compare the class's own methods with each other,
at random costates and at the gradients of the run's network:

* ``class-hamiltonian``: ``hamiltonian(x, p) = p . dsdt(x, u*, d*)`` (where the class has
  its own ``hamiltonian``);
* ``class-inputs``: no input drawn from the input sets (boxes, or balls) does better for its player than
  ``optimal_control`` / ``optimal_disturbance`` (avoid: the control maximises
  ``p . dsdt``, the disturbance minimises it; reach: the reverse);
* ``class-boundary``: ``io_to_value(coord_to_input(t = 0, x))`` against ``boundary_fn(x)``
  (an error above ``GROSS`` of the range of ``l`` is a failure);
* ``class-dissipation``: the Lax-Friedrichs bounds (the class's or the estimate) against
  ``|dsdt_i|`` at random inputs of the sets (boxes, or balls).

Each returns its failures, one line each, relative to the magnitudes involved.
"""

from __future__ import annotations

import numpy as np
import torch

from reachbench.core.systems.input_bounds import Ball, ball_draws

#: The relative tolerance of the comparisons (float32 networks, float64 dynamics).
RTOL = 1e-6
DRAWS = 20


def _states(system, n: int, rng) -> torch.Tensor:
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    return torch.from_numpy(lo + (hi - lo) * rng.random((n, system.state_dim)))


def _draw(system, which: int, n: int, rng) -> torch.Tensor:
    """``n`` inputs of player ``which`` drawn from its set: uniform in its box or ball."""
    own = system._sets[which]
    if isinstance(own, Ball):
        return torch.from_numpy(np.stack(ball_draws(own, n, rng), -1))
    lo, hi = np.array(own.lo), np.array(own.hi)
    return torch.from_numpy(lo + (hi - lo) * rng.random((n, own.dim)))


def _share(mask: torch.Tensor, what: str, worst: float) -> str:
    return f"{what} at {int(mask.sum())} of {mask.numel()} states (worst {worst:.3g})"


def costates(system, model, x: torch.Tensor, rng) -> list[tuple[str, torch.Tensor]]:
    """Random normal costates, and the network's gradients at ``x`` when there is a model."""
    out = [("random costates", torch.from_numpy(rng.normal(size=tuple(x.shape))))]
    if model is not None:
        tau = torch.from_numpy(system.horizon * rng.random(x.shape[0])).float()
        _, _, g = model.derivatives(x.float(), tau)
        out.append(("the network's gradients", g.double()))
    return out


def check_hamiltonian(system, model=None, seed: int = 0, n: int = 256) -> list[str]:
    if not system._own_hamiltonian:
        return []
    rng = np.random.default_rng(seed)
    x = _states(system, n, rng)
    out = []
    for label, p in costates(system, model, x, rng):
        u, d = system._optimal_t(x, p, 0), system._optimal_t(x, p, 1)
        terms = p * system.dyn.dsdt(x, u, d)
        h = torch.as_tensor(system.dyn.hamiltonian(x, p), dtype=x.dtype).reshape(-1)
        gap = (h - terms.sum(-1)).abs()
        bad = gap > RTOL * (1 + terms.abs().sum(-1))
        if bad.any():
            out.append(f"{system.class_name}.hamiltonian != dvds . dsdt(x, u*, d*) with "
                       + _share(bad, label, float(gap.max())))
    return out


def check_inputs(system, model=None, seed: int = 1, n: int = 256) -> list[str]:
    rng = np.random.default_rng(seed)
    x = _states(system, n, rng)
    out = []
    for label, p in costates(system, model, x, rng):
        u, d = system._optimal_t(x, p, 0), system._optimal_t(x, p, 1)
        best = (p * system.dyn.dsdt(x, u, d)).sum(-1)
        scale = RTOL * (1 + best.abs())
        for which, role in ((0, 1.0), (1, -1.0)):
            if system._boxes[which].dim == 0:
                continue
            sense = role * (1.0 if system.mode == "avoid" else -1.0)
            beaten, gain = torch.zeros(n, dtype=torch.bool), 0.0
            for _ in range(DRAWS):
                alt = _draw(system, which, n, rng)
                f = system.dyn.dsdt(x, alt, d) if which == 0 else system.dyn.dsdt(x, u, alt)
                better = sense * ((p * f).sum(-1) - best)
                beaten |= better > scale
                gain = max(gain, float(better.max()))
            if beaten.any():
                name = "optimal_control" if which == 0 else "optimal_disturbance"
                verb = "maximise" if sense > 0 else "minimise"
                out.append(f"{system.class_name}.{name}: an input drawn from its "
                           f"{'ball' if isinstance(system._sets[which], Ball) else 'box'} does "
                           f"better (it must {verb} dvds . dsdt in {system.mode} mode) with "
                           + _share(beaten, label, gain))
    return out


def check_boundary(system, model, seed: int = 2, n: int = 1024) -> list[str]:
    from ...boundary_check import GROSS

    if model is None:
        return []
    rng = np.random.default_rng(seed)
    x = _states(system, n, rng).float()
    with torch.no_grad():
        v = model(x, torch.zeros(n)).double()
    l = torch.as_tensor(system.dyn.boundary_fn(x.double()), dtype=torch.float64).reshape(-1)
    err = (v - l).abs()
    span = float(l.max() - l.min())
    if not bool(torch.isfinite(v).all()) or float(err.max()) > GROSS * span:
        return [f"io_to_value(coord_to_input(t = 0, x)) differs from boundary_fn(x) by up to "
                f"{float(err.max()):.3g}, over {GROSS:.0%} of the range of l ({span:.3g}) on "
                f"{n} states: the network or the class's normalisation is not the training's"]
    return []


def check_dissipation(system, model=None, seed: int = 3, n: int = 512) -> list[str]:
    rng = np.random.default_rng(seed)
    x = _states(system, n, rng)
    alphas = system.dissipation_bounds(tuple(x.T.numpy()), np)
    alphas = torch.stack([torch.as_tensor(np.broadcast_to(a, (n,)).copy()) for a in alphas], -1)
    worst = torch.zeros_like(x)
    for _ in range(DRAWS):
        u, d = (_draw(system, k, n, rng) for k in (0, 1))
        worst = torch.maximum(worst, system.dyn.dsdt(x, u, d).abs().double())
    out = []
    for i in range(system.state_dim):
        excess = worst[:, i] - alphas[:, i]
        bad = excess > RTOL * (1 + worst[:, i])
        if bad.any():
            out.append(f"dissipation bound of axis {i} ({system.axis_names[i]}) is below "
                       f"|dsdt_{i}| at inputs drawn from the input sets "
                       + _share(bad, "", float(excess.max())).replace("  ", " "))
    return out


CHECKS = {"class-hamiltonian": check_hamiltonian, "class-inputs": check_inputs,
          "class-boundary": check_boundary, "class-dissipation": check_dissipation}


def run_class_checks(system, model=None) -> list[tuple[str, str]]:
    """``(check, failure)`` for every failure; a check that raises is one failure."""
    failures = []
    for name, check in CHECKS.items():
        try:
            failures += [(name, line) for line in check(system, model)]
        except Exception as exc:  # noqa: BLE001 - the user's code
            failures.append((name, f"raised {type(exc).__name__}: {exc}"))
    return failures
