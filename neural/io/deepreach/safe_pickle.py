"""Read DeepReach's ``orig_opt.pickle`` without running anything it asks for.

A pickle is a program: ``GLOBAL``/``STACK_GLOBAL`` name any importable callable and
``REDUCE``/``NEWOBJ``/``BUILD`` call it, so ``pickle.load`` on a file from the internet
can run ``os.system``. DeepReach's options file needs one global, ``argparse.Namespace``
(built with ``NEWOBJ`` and filled by ``BUILD``; protocols 0 and 1 build it with
``copy_reg._reconstructor(Namespace, object, None)``, admitted for exactly that);
everything in it is plain values, whose opcodes need no global. The unpickler below
resolves those names and refuses every other in one line, before the object it names
could be called: nothing in the file runs.
"""

from __future__ import annotations

import argparse
import io
import os
import pickle
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError

def _reconstruct_namespace(cls: Any, base: Any, state: Any) -> argparse.Namespace:
    """``copyreg._reconstructor`` for an empty Namespace only: pickle protocols 0 and 1
    build a Namespace with ``_reconstructor(Namespace, object, None)``, then fill it."""
    if cls is not argparse.Namespace or base is not object or state is not None:
        raise pickle.UnpicklingError("copyreg._reconstructor is admitted for "
                                     "argparse.Namespace only")
    return argparse.Namespace()


#: The only globals an options pickle may name (``object`` only as the base of
#: :func:`_reconstruct_namespace`; calling it makes a bare object, which holds nothing),
#: under their Python 3 names and the Python 2 ones protocols 0 and 1 write.
ALLOWED = {("argparse", "Namespace"): argparse.Namespace,
           **{(mod, "_reconstructor"): _reconstruct_namespace for mod in ("copyreg", "copy_reg")},
           **{(mod, "object"): object for mod in ("builtins", "__builtin__")}}

#: Larger than any options file: a bigger one is not an options file.
MAX_BYTES = 1 << 20


class _Restricted(pickle.Unpickler):
    """An unpickler whose ``find_class`` admits only :data:`ALLOWED`."""

    def __init__(self, data: bytes, where: str) -> None:
        super().__init__(io.BytesIO(data))
        self.where = where

    def find_class(self, module: str, name: str) -> Any:
        found = ALLOWED.get((module, name))
        if found is None:
            raise UsageError(f"{self.where}: refused to load the global {module}.{name}; an "
                             "options pickle may hold only argparse.Namespace and plain values "
                             "(nothing in the file was run)")
        return found

    def persistent_load(self, pid: Any) -> Any:
        raise UsageError(f"{self.where}: refused a persistent reference ({pid!r:.40}); an "
                         "options pickle holds only plain values")


def load_namespace(path: str | os.PathLike, where: str | None = None) -> dict[str, Any]:
    """The training options in ``path``, an ``argparse.Namespace`` pickle, as a dict.

    Parameters
    ----------
    path : path
        DeepReach's ``orig_opt.pickle``.
    where : str, optional
        How messages name the file (default its path).

    Returns
    -------
    dict
        ``vars(namespace)``: option name -> plain value.

    Raises
    ------
    UsageError
        One line naming the file and the problem: missing, too large, a global other
        than ``argparse.Namespace`` (named; nothing is called), a truncated or corrupt
        pickle, or an object that is not a Namespace.
    """
    path = Path(path)
    where = where or str(path)
    try:
        size = path.stat().st_size
        if size > MAX_BYTES:
            raise UsageError(f"{where}: {size} bytes is not an options pickle (at most "
                             f"{MAX_BYTES})")
        data = path.read_bytes()
    except OSError as exc:
        raise UsageError(f"{where}: cannot read it ({exc.strerror or exc})") from None
    try:
        obj = _Restricted(data, where).load()
    except UsageError:
        raise
    except Exception as exc:  # noqa: BLE001 - any malformed pickle: say so in one line
        # EOFError (truncated), UnpicklingError, and the TypeError/ValueError/IndexError an
        # opcode stream out of order raises: all mean "not a readable options pickle"
        raise UsageError(f"{where}: not a readable options pickle ({type(exc).__name__}: "
                         f"{str(exc)[:80] or 'truncated'}); copy orig_opt.pickle again from "
                         "the run folder") from None
    if not isinstance(obj, argparse.Namespace):
        raise UsageError(f"{where}: holds a {type(obj).__name__}, not the argparse.Namespace "
                         "of DeepReach's training options")
    return dict(vars(obj))
