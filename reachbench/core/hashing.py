"""Content hashes: of specifications (cache keys), of source files, of a system's definition.

Canonical JSON (sorted keys, no spaces) makes equal specifications hash equal; the
source hashes make an edit to a solver or a system invalidate what it computed.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any


def canonical_json(obj: Any) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def digest(obj: Any) -> str:
    return hashlib.sha256(canonical_json(obj).encode()).hexdigest()


def file_sha256(path: str | os.PathLike) -> str:
    """The sha256 of the file at ``path`` (hex), read in chunks."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def source_hash(paths: Iterable[str | os.PathLike]) -> str:
    """sha256 over the contents of source files (sorted by name)."""
    h = hashlib.sha256()
    for p in sorted(Path(p) for p in paths):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def system_source_hash(system: Any) -> str:
    """Hash of every module that defines a class ``system`` is built from (and of the base).

    The whole class hierarchy counts: an edit to a shared parent (say the parameters of
    the Dubins games) changes every system derived from it. A system from outside the
    package (a user's file or package) counts its own modules the same way: an edit
    to the user's file changes the key.

    Raises
    ------
    UsageError
        For a class without a source file (defined in a notebook cell or ``exec``):
        nothing would notice an edit of it.
    """
    from reachbench.core.errors import UsageError
    from reachbench.core.systems import base

    files = set()
    for cls in type(system).__mro__:
        if cls.__module__ in ("builtins", "abc"):
            continue
        try:
            files.add(inspect.getsourcefile(cls))
        except (TypeError, OSError):
            files.add(None)
        if None in files:
            raise UsageError(f"system {cls.__qualname__} has no source file to key cached "
                             "results by; define it in a .py file, or run without the cache")
    return source_hash(files | {inspect.getsourcefile(base)})
