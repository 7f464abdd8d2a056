"""The checks that a loaded model is evaluated on the system and the domain it was trained for."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from reachbench.core.errors import UsageError


def check_same_system(system, name: str, parameters: Mapping[str, Any], where: str, *,
                      label: str | None = None, names: Mapping[str, str] | None = None,
                      origin: str = "", fix: str = "") -> None:
    """Refuse a ``system`` other than the trained one, naming both values.

    Parameters
    ----------
    system : AbstractSystem
        The system the run evaluates on.
    name : str
        The reachbench system the model was trained for.
    parameters : mapping
        The trained parameters that must agree; ``horizon`` may be shorter.
    where : str
        How messages start (``--checkpoint PATH``).
    label, names, origin, fix : str
        How messages name the trained system (default ``name``) and each parameter in the
        model's own files (default the parameter), where those values come from, and what
        else a wrong system can do.

    Raises
    ------
    UsageError
        For another system, a parameter of another value or a longer horizon.
    """
    if system.name != name:
        raise UsageError(f"{where}: trained for {label or name}, not {system.name}{fix}")
    mine = system.parameters()
    for key, value in parameters.items():
        if key == "horizon":
            if mine[key] > value + 1e-9:
                raise UsageError(f"{where}: trained up to horizon {value:g}; pass --horizon <= "
                                 f"{value:g}")
        elif mine.get(key) != value:
            shown = (names or {}).get(key, key)
            raise UsageError(f"{where}: trained with {shown}={value!r}{origin}, but the run has "
                             f"{key}={mine.get(key)!r}; pass --set {key}={value} or drop the "
                             "--set")


def check_trained_domain(system, trained: Sequence[tuple[float, float]],
                         parameters: Mapping[str, Any], where: str, origin: str) -> None:
    """Refuse a ``system`` whose domain is not the box the model was trained on.

    A network says nothing outside the states it was trained on, and a smaller box is
    another problem at its edges, so any other domain is refused. Periodic axes are
    not compared: the model sees headings wrapped to one period, whatever range its
    training sampled.

    Parameters
    ----------
    system : AbstractSystem
        The system the run evaluates on.
    trained : sequence of (float, float)
        The trained ``(lo, hi)`` per state axis.
    parameters : mapping
        The parameters of the model's own system: those the run sets otherwise (but the
        horizon) are the ``--set`` values a message names.
    where, origin : str
        How messages start without a ``--set``, and where the trained box comes from.

    Raises
    ------
    UsageError
        One line naming the ``--set``, the trained range and the run's, for an axis
        whose bounds differ.
    """
    box = system.domain
    changed = {k: v for k, v in system.parameters().items()
               if k != "horizon" and parameters.get(k) != v}
    off = [i for i, (lo, hi) in enumerate(trained) if i not in system.periodic_axes
           and not (_close(box.lo[i], lo) and _close(box.hi[i], hi))]
    if not off:
        return
    more = f" and {len(off) - 2} more axes" if len(off) > 2 else ""
    learnt = _ranges(system, off[:2], [lo for lo, _ in trained], [hi for _, hi in trained])
    head = ("--set " + " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in changed.items())) if changed else where
    fix = f": drop --set {', '.join(changed)}" if changed else ""
    raise UsageError(f"{head}: the model was trained on {learnt}{more} ({origin}), but the run's "
                     f"domain has {_ranges(system, off[:2], box.lo, box.hi)}; a different domain "
                     f"is outside what it learnt{fix}")


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12)


def _ranges(system, axes: Sequence[int], lo: Sequence[float], hi: Sequence[float]) -> str:
    return ", ".join(f"{system.axis_names[i]} in [{lo[i]:g}, {hi[i]:g}]" for i in axes)
