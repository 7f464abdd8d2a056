"""Systems defined outside reachbench: a file, a module or an installed package.

A *system spec* names a class the user wrote (:func:`reachbench.core.systems.make_system`
accepts one wherever it accepts a built-in name):

* ``path/to/my_system.py:MySystem`` -- the file is imported as a module of its own
  (its code runs: that is what the user asked for; its folder is not put on ``sys.path``);
* ``my_package.module:MySystem`` -- imported like any module;
* ``NAME`` -- an entry point of the group ``reachbench.systems`` that an installed
  distribution declares (``[project.entry-points."reachbench.systems"]``).

Nothing is imported until a spec is resolved: listing the entry points reads only
the distributions' metadata. The class must be a frozen dataclass subclass of
:class:`~reachbench.core.systems.base.AbstractSystem` that defines ``name`` and
``axis_names``; anything else is refused in one line naming the spec.

A class loaded here remembers its spec (:func:`spec_of`), with a file's path made
absolute: the manifest and the model configs keep it, so that a run folder re-creates
its system from another working directory too.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import importlib.metadata
import importlib.util
import inspect
import os
import sys
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.systems.base import AbstractSystem

ENTRY_POINT_GROUP = "reachbench.systems"
#: The spec each loaded class was resolved from (the last one, if several name it).
_SPECS: dict[type, str] = {}


def is_spec(text: str) -> bool:
    """Whether ``text`` names a class by ``FILE.py:CLASS`` or ``MODULE:CLASS``."""
    return ":" in text


def _is_file(target: str) -> bool:
    return target.endswith(".py") or "/" in target or os.sep in target


def _fix(spec: str) -> str:
    return (f"give a system as FILE.py:CLASS or MODULE:CLASS (e.g. my_system.py:MySystem), "
            f"or an installed entry point of group {ENTRY_POINT_GROUP!r}")


def load_class(spec: str) -> type[AbstractSystem]:
    """The system class ``spec`` (``FILE.py:CLASS`` or ``MODULE:CLASS``) names.

    Raises
    ------
    UsageError
        For a missing file, a module that does not import, a missing name, or a class
        that is not a frozen :class:`AbstractSystem` dataclass.
    """
    target, _, attr = spec.rpartition(":")
    if not target or not attr.isidentifier():
        raise UsageError(f"system {spec!r}: expected FILE.py:CLASS or MODULE:CLASS; {_fix(spec)}")
    if _is_file(target):
        path = Path(target).expanduser().resolve()
        module = _import_file(path, spec)
        canonical = f"{path}:{attr}"
    else:
        module = _import_module(target, spec)
        canonical = spec
    if not hasattr(module, attr):
        raise UsageError(f"system {spec!r}: {target} defines no {attr!r}; "
                         f"its classes: {', '.join(_classes(module)) or 'none'}")
    cls = getattr(module, attr)
    check_class(cls, spec)
    _SPECS[cls] = canonical
    return cls


def _classes(module: Any) -> list[str]:
    """The classes ``module`` defines (not those it imports), systems or not."""
    return sorted(n for n, v in vars(module).items()
                  if isinstance(v, type) and v.__module__ == module.__name__)


def _import_file(path: Path, spec: str) -> Any:
    if not path.is_file():
        raise UsageError(f"system {spec!r}: no such file {path}; {_fix(spec)}")
    # One module per file (keyed by its absolute path): importing it twice in a process
    # gives the same class, and dataclasses find the module in sys.modules.
    name = f"reachbench_user_system_{path.stem}_{hashlib.sha256(str(path).encode()).hexdigest()[:10]}"
    return exec_file(name, path, f"system {spec!r}")


def exec_file(name: str, path: Path, what: str) -> Any:
    """Import the file ``path`` as the module ``name`` (once: a second call returns it).

    Its code runs (the user named it). ``what`` starts the messages.

    Raises
    ------
    UsageError
        For a file that is no Python module, or an import that raises (naming the exception).
    """
    if name in sys.modules:
        return sys.modules[name]
    module_spec = importlib.util.spec_from_file_location(name, path)
    if module_spec is None or module_spec.loader is None:
        raise UsageError(f"{what}: {path} is not a Python file")
    module = importlib.util.module_from_spec(module_spec)
    sys.modules[name] = module
    try:
        module_spec.loader.exec_module(module)
    except BaseException as exc:  # noqa: BLE001 - the user's code: any failure is theirs
        del sys.modules[name]
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise UsageError(f"{what}: importing {path} failed: "
                         f"{type(exc).__name__}: {exc}") from None
    return module


def _import_module(target: str, spec: str) -> Any:
    try:
        return importlib.import_module(target)
    except ModuleNotFoundError as exc:
        if exc.name and target.startswith(exc.name):
            raise UsageError(f"system {spec!r}: no module named {exc.name!r} (is it installed "
                             f"or on PYTHONPATH?); {_fix(spec)}") from None
        raise UsageError(f"system {spec!r}: importing {target} failed: {exc}") from None
    except BaseException as exc:  # noqa: BLE001 - the user's code: any failure is theirs
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise UsageError(f"system {spec!r}: importing {target} failed: "
                         f"{type(exc).__name__}: {exc}") from None


def check_class(cls: Any, spec: str) -> None:
    """Refuse anything but a concrete, frozen :class:`AbstractSystem` dataclass.

    Raises
    ------
    UsageError
        Naming what is missing.
    """
    what = f"system {spec!r}"
    if not (isinstance(cls, type) and issubclass(cls, AbstractSystem)):
        raise UsageError(f"{what}: {cls!r} is not a subclass of reachbench.core.systems."
                         "AbstractSystem (subclass ControlAffineSystem for control-affine "
                         "dynamics)")
    if not (dataclasses.is_dataclass(cls) and cls.__dataclass_params__.frozen):  # type: ignore[attr-defined]
        raise UsageError(f"{what}: {cls.__name__} must be a frozen dataclass "
                         "(decorate it with @dataclass(frozen=True); its fields are its parameters)")
    if inspect.isabstract(cls):
        missing = ", ".join(sorted(cls.__abstractmethods__))
        raise UsageError(f"{what}: {cls.__name__} leaves abstract methods unimplemented: {missing}")
    for attr, kind in (("name", str), ("axis_names", tuple)):
        if not isinstance(getattr(cls, attr, None), kind):
            raise UsageError(f"{what}: {cls.__name__} must define the class attribute "
                             f"{attr!r} (a {kind.__name__})")


# -- entry points --------------------------------------------------------------------------
def entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    """The installed ``reachbench.systems`` entry points by name (nothing is imported)."""
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def load_entry_point(name: str) -> type[AbstractSystem] | None:
    """The class of the entry point ``name`` (``None``: no such entry point).

    Raises
    ------
    UsageError
        When it does not import or is not a system class.
    """
    ep = entry_points().get(name)
    if ep is None:
        return None
    try:
        cls = ep.load()
    except BaseException as exc:  # noqa: BLE001 - the package's code
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise UsageError(f"system {name!r} (entry point {ep.value}): loading failed: "
                         f"{type(exc).__name__}: {exc}") from None
    check_class(cls, f"{name} = {ep.value}")
    _SPECS[cls] = name
    return cls


def spec_of(cls: type) -> str | None:
    """The spec ``cls`` was loaded from (``None``: not loaded here)."""
    return _SPECS.get(cls)


def module_source(cls: type) -> str | None:
    """The source file of the module defining ``cls`` (``None``: it has none, e.g. a notebook)."""
    try:
        return inspect.getsourcefile(cls)
    except (TypeError, OSError):
        return None
