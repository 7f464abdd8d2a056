"""System registry: every problem is defined once here and shared by all solvers."""

from __future__ import annotations

import dataclasses
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.systems.air3d import Air3D
from reachbench.core.systems.analytic import Advection2D, Integrator1D, Integrator2D, ReachAvoid1D
from reachbench.core.systems.base import AbstractSystem, Box, ControlAffineSystem, param
from reachbench.core.systems.input_bounds import Ball
from reachbench.core.systems.collision6d import Collision6D
from reachbench.core.systems.collision9d import Collision9D
from reachbench.core.systems.cooperative import Cooperative3D
from reachbench.core.systems import external
from reachbench.core.systems.dubins3d import Dubins3D
from reachbench.core.systems.multivehicle9d import MultiVehicle9D
from reachbench.core.systems.car5d import Car5D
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


def system_class(name: str) -> type[AbstractSystem]:
    """The class of a built-in name, a ``FILE.py:CLASS`` / ``MODULE:CLASS`` spec or an
    installed ``reachbench.systems`` entry point (:mod:`~reachbench.core.systems.external`).

    Raises
    ------
    UsageError
        For an unknown name or a spec that does not give a system class.
    """
    if name in SYSTEMS:
        return SYSTEMS[name]
    if external.is_spec(name):
        return external.load_class(name)
    cls = external.load_entry_point(name)
    if cls is None:
        known = sorted(SYSTEMS) + sorted(set(external.entry_points()) - set(SYSTEMS))
        raise UsageError(f"unknown system {name!r}; choose from: {', '.join(known)}, "
                         "or give your own as FILE.py:CLASS or MODULE:CLASS")
    return cls


def system_spec(system: AbstractSystem | type[AbstractSystem]) -> str | None:
    """The name that :func:`make_system` re-creates ``system`` (or its class) from.

    A built-in's name; the spec an outside system was loaded from (a file's path
    absolute); ``None`` for a class that came by neither (an instance handed over in
    Python, say).
    """
    cls = system if isinstance(system, type) else type(system)
    if SYSTEMS.get(getattr(cls, "name", None)) is cls:  # type: ignore[arg-type]
        return cls.name
    return external.spec_of(cls)


def spec_entry(system: AbstractSystem) -> dict[str, str | None]:
    """``{"spec": ...}`` for a system from outside the package, ``{}`` for a built-in.

    What manifests and model configs add beside the system's ``name`` so that the
    system can be re-created (:func:`system_spec`); a built-in's records stay as they were.
    """
    spec = system_spec(system)
    return {} if spec == system.name else {"spec": spec}


def make_system(name: str, overrides: dict[str, Any] | None = None) -> AbstractSystem:
    """Build a system by name or spec (:func:`system_class`), applying parameter overrides
    (strings are converted).

    Raises
    ------
    UsageError
        For an unknown system or parameter, or a value out of range.
    """
    cls = system_class(name)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in (overrides or {}).items():
        if key not in defaults:
            raise UsageError(
                f"--set {key}: unknown parameter {key!r} for system {name!r}; "
                f"valid: {', '.join(defaults)}"
            )
        kwargs[key] = _convert(value, defaults[key], key, name) if isinstance(value, str) else value
    builtin = SYSTEMS.get(name) is cls
    try:
        system = cls(**kwargs)
        system.validate()
    except ValueError as exc:  # a parameter out of range: the value given, or a built-in's default
        if builtin or kwargs:
            raise UsageError(f"--set {exc} (system {name}; see `reachbench list systems`)") from None
        raise UsageError(_build_failed(name, cls, exc)) from None
    except Exception as exc:  # noqa: BLE001 - the user's constructor: any failure is theirs
        if builtin:  # a built-in's own bug: keep its traceback
            raise
        raise UsageError(_build_failed(name, cls, exc)) from None
    return system


def _build_failed(name: str, cls: type, exc: Exception) -> str:
    return (f"system {name!r}: building {cls.__name__} failed: {type(exc).__name__}: {exc} "
            "(raised by its constructor, __post_init__ or validate; fix the class)")


__all__ = [
    "SYSTEMS",
    "AbstractSystem",
    "Advection2D",
    "Air3D",
    "Ball",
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
    "spec_entry",
    "system_class",
    "system_spec",
    "parameter_table",
]
