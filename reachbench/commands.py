"""Commands that work on finished run folders (report, compare, check).

Each command adds its parser in :func:`add_parsers` and its handler to ``HANDLERS``.
"""

from __future__ import annotations

HANDLERS: dict = {}


def add_parsers(sub) -> None:
    """Register the run-folder commands on the ``reachbench`` sub-parser."""
