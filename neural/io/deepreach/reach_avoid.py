"""A user's reach-avoid DeepReach class (``loss_type = 'brat_hjivi'``) as a reachbench BRAT.

DeepReach writes a reach-avoid problem as a class whose ``loss_type`` is ``brat_hjivi``,
with ``reach_fn(state)`` (negative inside the goal), ``avoid_fn(state)`` (positive away
from the obstacles) and ``boundary_fn = max(reach_fn, -avoid_fn)``; its loss is the
BRAT variational inequality ``min(max(dV/dt - H, V - reach_fn), V + avoid_fn) = 0``
(``../shared/reference/deepreach.md``). reachbench's BRAT is the same inequality with a
target ``l`` and an obstacle ``g`` (positive inside it), so the class maps onto

    l = reach_fn,   g = -avoid_fn,   b = max(l, g) = boundary_fn,

in reach mode: the control minimises the Hamiltonian, the disturbance maximises it
(``set_mode = 'reach'``, which every published reach-avoid class sets). A class whose
``reach_fn`` is rescaled piecewise (the published rocket's is) keeps that scale: it is
what the loss trained with.

:func:`reach_avoid_probe` tells a reach-avoid class from the others and refuses, in one
line before any solve, a class that is inconsistent: another ``brat_*`` loss, a missing
``reach_fn``/``avoid_fn``, a ``set_mode`` other than ``'reach'``, or a ``boundary_fn``
that is not ``max(reach_fn, -avoid_fn)`` on states of its ``state_test_range``.
A class with ``reach_fn``/``avoid_fn`` but the ``brt_hjivi`` loss (DeepReach's
``avoid_only`` variant) is a BRT of its ``boundary_fn``, as DeepReach trains it.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from reachbench.core.errors import UsageError

#: DeepReach's reach-avoid loss, the one this module maps.
BRAT_LOSS = "brat_hjivi"
#: How close ``boundary_fn`` must be to ``max(reach_fn, -avoid_fn)`` (relative, float32 code).
RTOL = 1e-6


def is_reach_avoid(dyn) -> bool:
    """Whether the class says it is reach-avoid: a ``loss_type`` of DeepReach's ``brat_*``."""
    loss = getattr(dyn, "loss_type", None)
    return isinstance(loss, str) and loss.startswith("brat")


def reach_avoid_probe(system, x: torch.Tensor, call: Callable, where: str) -> bool:
    """``True`` for a consistent reach-avoid class, ``False`` for a BRT class.

    Parameters
    ----------
    system : DeepReachSystem
        Being probed (``system.dyn`` is the user's instance).
    x : tensor (N, n)
        States of the class's ``state_test_range``.
    call : callable
        ``call(system, method, *args)``: the user's method, a raise turned into one line.
    where : str
        The option the messages name.

    Raises
    ------
    UsageError
        One line for an inconsistent reach-avoid class (see the module docstring).
    """
    dyn, name = system.dyn, system.class_name
    if not is_reach_avoid(dyn):
        return False
    loss = dyn.loss_type
    if loss != BRAT_LOSS:
        raise UsageError(f"{where}: {name}.loss_type is {loss!r}; reachbench verifies "
                         f"brt_hjivi (BRT) and {BRAT_LOSS} (reach-avoid) classes")
    missing = [m for m in ("reach_fn", "avoid_fn") if not callable(getattr(dyn, m, None))]
    if missing:
        raise UsageError(f"{where}: {name}.loss_type is {BRAT_LOSS!r} (reach-avoid) but the "
                         f"class has no {' and no '.join(missing)}; the {BRAT_LOSS} loss "
                         "trains with reach_fn (the goal) and avoid_fn (the obstacles): add them")
    if dyn.set_mode != "reach":
        raise UsageError(f"{where}: {name} is a reach-avoid class ({BRAT_LOSS}) with set_mode "
                         f"{dyn.set_mode!r}; a BRAT reaches the goal of reach_fn while keeping "
                         "avoid_fn > 0, so its control minimises: set_mode 'reach'")
    n = x.shape[0]
    values = {}
    for method in ("reach_fn", "avoid_fn", "boundary_fn"):
        v = call(system, method, x)
        if tuple(getattr(v, "shape", ())) != (n,):
            raise UsageError(f"{where}: {name}.{method} returns shape "
                             f"{tuple(getattr(v, 'shape', ()))} for {n} states; expected ({n},)")
        values[method] = torch.as_tensor(v, dtype=torch.float64)
        if not bool(torch.isfinite(values[method]).all()):
            raise UsageError(f"{where}: {name}.{method} is not finite at "
                             f"{int((~torch.isfinite(values[method])).sum())} of {n} states of "
                             "its state_test_range")
    expected = torch.maximum(values["reach_fn"], -values["avoid_fn"])
    gap = (values["boundary_fn"] - expected).abs()
    bad = gap > RTOL * (1.0 + expected.abs())
    if bad.any():
        raise UsageError(f"{where}: {name}.boundary_fn differs from max(reach_fn, -avoid_fn) "
                         f"at {int(bad.sum())} of {n} states of its state_test_range (worst "
                         f"{float(gap.max()):.3g}); its {BRAT_LOSS} loss holds V to reach_fn and "
                         "-avoid_fn, so the boundary must be their maximum (reachbench's BRAT "
                         "starts there): make boundary_fn that maximum")
    return True


def check_min_with(options, where: str) -> None:
    """Refuse a reach-avoid run trained without ``minWith='target'``.

    ``brat_hjivi`` applies its obstacle term only under ``minWith='target'``; with
    ``'none'`` or ``'zero'`` the network solved no BRAT.

    Raises
    ------
    UsageError
        Naming the option and its value.
    """
    min_with = options.get("minWith", "target")
    if min_with != "target":
        raise UsageError(f"{where}: a reach-avoid class ({BRAT_LOSS}) trained with "
                         f"minWith={min_with!r}: the loss's obstacle term applies with "
                         "minWith='target' only, so this network solved no BRAT; reachbench "
                         "verifies reach-avoid tubes (minWith='target')")
