"""A user's DeepReach ``dynamics/dynamics.py``: imported as it is, its class built from the options.

``--dynamics PATH`` names a DeepReach checkout (the folder holding ``dynamics/`` and
``utils/``) or its ``dynamics/dynamics.py``. The file is imported as a module of its own,
like a ``FILE.py:CLASS`` system (its code runs: that is what the user asked for). DeepReach's
modules start with ``from utils import diff_operators``, so the checkout's root is put on
``sys.path`` for that import only, and any module already imported under the name ``utils``
(or ``utils.*``) is set aside meanwhile and restored afterwards: the user's ``utils`` never
shadows another one, nor the other way round. The class the options name
(``dynamics_class``) is then built with the constructor arguments its signature takes
(``inspect.signature``), read from the options, as DeepReach's own code does.

Every failure -- no such file, an import that raises, no such class, an argument the
options lack, a constructor that raises -- is one line (:class:`UsageError`).
"""

from __future__ import annotations

import hashlib
import inspect
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any, NamedTuple

from reachbench.core.errors import UsageError
from reachbench.core.systems.external import exec_file

#: The module names set aside while the user's file is imported (DeepReach's ``utils``).
SHADOWED = "utils"


class UserModule(NamedTuple):
    """An imported ``dynamics.py``: the module, its file and the sha256 of its source."""

    module: Any
    path: Path
    source: str


def dynamics_file(path: str | Path) -> Path:
    """The ``dynamics.py`` that ``--dynamics PATH`` names (a checkout or the file itself).

    Raises
    ------
    UsageError
        For a path that is neither a ``.py`` file nor a folder with ``dynamics/dynamics.py``.
    """
    given = Path(path).expanduser()
    if given.is_dir():
        found = given / "dynamics" / "dynamics.py"
        if not found.is_file():
            found = given / "dynamics.py"
        if not found.is_file():
            raise UsageError(f"--dynamics {path}: no dynamics/dynamics.py in that folder; give "
                             "your DeepReach checkout or its dynamics/dynamics.py")
        return found.resolve()
    if given.is_file() and given.suffix == ".py":
        return given.resolve()
    raise UsageError(f"--dynamics {path}: no such checkout or .py file; give your DeepReach "
                     "checkout or its dynamics/dynamics.py")


def checkout_root(file: Path) -> Path:
    """The folder ``from utils import ...`` is resolved in: the checkout for
    ``CHECKOUT/dynamics/dynamics.py``, else the file's own folder."""
    return file.parent.parent if file.parent.name == "dynamics" else file.parent


def _shadowed() -> dict[str, Any]:
    return {k: v for k, v in sys.modules.items()
            if k == SHADOWED or k.startswith(SHADOWED + ".")}


def import_dynamics(path: str | Path) -> UserModule:
    """Import the ``dynamics.py`` of ``path`` (once per file and source).

    Raises
    ------
    UsageError
        For a missing file, or an import that raises (naming the exception).
    """
    file = dynamics_file(path)
    data = file.read_bytes()
    source = hashlib.sha256(data).hexdigest()
    where = hashlib.sha256(str(file).encode()).hexdigest()[:8]
    name = f"reachbench_deepreach_dynamics_{source[:16]}_{where}"
    if name in sys.modules:  # the same file with the same source: the same classes
        return UserModule(sys.modules[name], file, source)
    saved_path, saved = list(sys.path), _shadowed()
    for key in saved:
        del sys.modules[key]
    sys.path.insert(0, str(checkout_root(file)))
    try:
        module = exec_file(name, file, f"--dynamics {path}")
    finally:
        sys.path[:] = saved_path
        for key in list(_shadowed()):  # the checkout's utils: not visible to anyone else
            del sys.modules[key]
        sys.modules.update(saved)
    return UserModule(module, file, source)


def classes(module: Any) -> list[str]:
    """The classes ``module`` defines itself (not those it imports)."""
    return sorted(n for n, v in vars(module).items()
                  if isinstance(v, type) and v.__module__ == module.__name__)


def constructor_arguments(cls: type, options: Mapping[str, Any], where: str) -> dict[str, Any]:
    """The keyword arguments of ``cls``'s constructor, read from ``options`` by its signature.

    Raises
    ------
    UsageError
        Naming a required argument the options lack.
    """
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError) as exc:
        raise UsageError(f"{where}: the signature of {cls.__name__} cannot be read ({exc})") \
            from None
    kwargs = {}
    for pname, p in params.items():
        if p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        if pname in options:
            kwargs[pname] = options[pname]
        elif p.default is p.empty:
            raise UsageError(f"{where}: {cls.__name__}({pname}=...) needs the option "
                             f"{pname!r}, which the run folder's orig_opt.pickle lacks; this "
                             "is not the class the run was trained with")
    return kwargs


def build_dynamics(user: UserModule, class_name: Any, options: Mapping[str, Any],
                   where: str) -> tuple[Any, dict[str, Any]]:
    """``(instance, arguments)``: the class ``class_name`` of ``user`` built from ``options``.

    Raises
    ------
    UsageError
        For a class the module does not define, a missing argument, or a constructor
        that raises.
    """
    if not isinstance(class_name, str) or not class_name.isidentifier():
        raise UsageError(f"{where}: dynamics_class {class_name!r} is not a class name")
    cls = getattr(user.module, class_name, None)
    if not isinstance(cls, type):
        raise UsageError(f"{where}: {user.path} defines no class {class_name!r} (the run "
                         f"folder's dynamics_class); its classes: "
                         f"{', '.join(classes(user.module)) or 'none'}")
    kwargs = constructor_arguments(cls, options, where)
    try:
        instance = cls(**kwargs)
    except BaseException as exc:  # noqa: BLE001 - the user's constructor
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise UsageError(f"{where}: building {class_name}({', '.join(kwargs)}) failed: "
                         f"{type(exc).__name__}: {exc} (raised by its constructor)") from None
    return instance, kwargs
