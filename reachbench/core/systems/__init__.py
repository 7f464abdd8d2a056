"""System registry: every problem is defined once here and shared by all solvers."""

from __future__ import annotations

import dataclasses
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.systems.air3d import Air3D
from reachbench.core.systems.analytic import Advection2D, Integrator1D, Integrator2D, ReachAvoid1D
from reachbench.core.systems.base import AbstractSystem, Box, ControlAffineSystem, param
from reachbench.core.systems.collision6d import Collision6D
from reachbench.core.systems.collision9d import Collision9D
from reachbench.core.systems.cooperative import Cooperative3D
from reachbench.core.systems.dubins3d import Dubins3D
from reachbench.core.systems.multivehicle9d import MultiVehicle9D
from reachbench.core.systems.narrow_passage import Car5D
from reachbench.core.systems.narrowpassage10d import NarrowPassage10D

SYSTEMS: dict[str, type[AbstractSystem]] = {
    cls.name: cls
    for cls in (Air3D, Collision6D, Collision9D, Cooperative3D, Integrator1D, Integrator2D,
                Advection2D, ReachAvoid1D, Car5D, NarrowPassage10D, Dubins3D,
                MultiVehicle9D)
}


def parameter_table(cls: type[AbstractSystem]) -> list[tuple[str, Any, str]]:
    """``(name, default, help)`` for each parameter of a system class."""
    return [(f.name, f.default, f.metadata.get("help", "")) for f in dataclasses.fields(cls)]


def _convert(raw: str, default: Any, key: str, system: str) -> Any:
    kind = type(default)
    try:
        if kind is bool:
            if raw.lower() not in ("true", "false", "1", "0"):
                raise ValueError
            return raw.lower() in ("true", "1")
        return kind(raw)
    except ValueError:
        raise UsageError(
            f"--set {key}={raw!r}: {system}.{key} takes a {kind.__name__} (default {default!r})"
        ) from None


def make_system(name: str, overrides: dict[str, Any] | None = None) -> AbstractSystem:
    """Build a registered system, applying parameter overrides (strings are converted).

    Raises
    ------
    UsageError
        For an unknown system or parameter, or a value out of range.
    """
    if name not in SYSTEMS:
        raise UsageError(f"unknown system {name!r}; choose from: {', '.join(sorted(SYSTEMS))}")
    cls = SYSTEMS[name]
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in (overrides or {}).items():
        if key not in defaults:
            raise UsageError(
                f"--set {key}: unknown parameter {key!r} for system {name!r}; "
                f"valid: {', '.join(defaults)}"
            )
        kwargs[key] = _convert(value, defaults[key], key, name) if isinstance(value, str) else value
    try:
        system = cls(**kwargs)
        system.validate()
    except ValueError as exc:
        raise UsageError(f"--set {exc} (system {name}; see `reachbench list systems`)") from None
    return system


__all__ = [
    "SYSTEMS",
    "AbstractSystem",
    "Advection2D",
    "Air3D",
    "Box",
    "Car5D",
    "Collision6D",
    "Collision9D",
    "Cooperative3D",
    "ControlAffineSystem",
    "Dubins3D",
    "Integrator1D",
    "Integrator2D",
    "MultiVehicle9D",
    "NarrowPassage10D",
    "ReachAvoid1D",
    "make_system",
    "param",
    "parameter_table",
]
