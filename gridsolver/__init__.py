"""A numba Lax-Friedrichs solver of the HJI variational inequality: the ground truth."""

from . import _numba_tuning

_numba_tuning.apply()  # before any numba compilation; see the module's docstring


from .memory import estimate_bytes
from .settings import ACCURACY, SolverSettings
from .solver import SOLVER_VERSION, SolverDiverged, solve, warmup

__all__ = ["ACCURACY", "SOLVER_VERSION", "SolverDiverged", "SolverSettings", "estimate_bytes",
           "solve", "warmup"]
