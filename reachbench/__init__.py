"""reachbench: verify and benchmark Hamilton-Jacobi reachability solvers.

The public surface is small and light to import (no torch, no numba):

* :func:`make_system` and :data:`SYSTEMS` - the shared problem definitions;
* :class:`Grid` and :class:`ValueFunction` - the hand-over between solvers and metrics;
* :func:`verify` - ``reachbench run``'s verification of a model from Python
  (:mod:`reachbench.api`; imported on first use).

Solvers live in :mod:`gridsolver` (numba) and :mod:`neural` (PyTorch) and are
imported only when used.
"""

from reachbench.core.grid import Grid
from reachbench.core.systems import SYSTEMS, AbstractSystem, ControlAffineSystem, make_system
from reachbench.core.value import ValueFunction

__version__ = "0.1.0"

__all__ = ["SYSTEMS", "AbstractSystem", "ControlAffineSystem", "Grid", "ValueFunction",
           "__version__", "make_system", "verify"]


def __getattr__(name: str):
    # reachbench.verify imports the harness and pandas: only when it is first used
    if name == "verify":
        from reachbench.api import verify

        return verify
    raise AttributeError(f"module 'reachbench' has no attribute {name!r}")
