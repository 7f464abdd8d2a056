"""The one check that a loaded model is evaluated on the system it was trained for."""

from __future__ import annotations

from collections.abc import Mapping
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
