"""Solver settings and the accuracy presets (the same meaning as hj_reachability's)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from reachbench.core.errors import UsageError

SCHEMES = ("first", "eno2", "weno3", "weno5")
#: Ghost layers each spatial scheme reads on either side of a node.
GHOST_WIDTH = {"first": 1, "eno2": 2, "weno3": 2, "weno5": 3}
DISSIPATIONS = ("global", "local")
DTYPES = ("float64", "float32")
PROBLEMS = ("brt", "brs", "brat")
#: ``auto``: the fused kernel for control-affine systems, else the generic path;
#: ``generic``: the generic path for every system (tests, benchmarks).
KERNELS = ("auto", "generic")

#: preset -> (spatial scheme, TVD-RK order); hj_reachability's ``with_accuracy``.
ACCURACY = {
    "low": ("first", 1),
    "medium": ("eno2", 2),
    "high": ("weno3", 3),
    "very_high": ("weno5", 3),
}


@dataclass(frozen=True)
class SolverSettings:
    """How the HJI variational inequality is discretised.

    Parameters
    ----------
    scheme : {"first", "eno2", "weno3", "weno5"}
        Upwind approximation of the one-sided spatial derivatives.
    rk_order : {1, 2, 3}
        TVD Runge-Kutta order (Shu-Osher form).
    dissipation : {"global", "local"}
        Lax-Friedrichs dissipation. ``global``: ``alpha_i(x)`` bounds ``|dH/dp_i|``
        over every costate (for control-affine systems this equals
        hj_reachability's global, local and local-local variants, whose bound
        ignores the gradient box). ``local``: the bound over the node's own box of
        one-sided derivatives on every axis (Osher-Shu's LLLF): less smearing.
    cfl : float
        Time step ``dt = cfl / max_x sum_i alpha_i(x) / dx_i`` with the global
        (costate-independent) bound, so ``dt`` is fixed for the whole solve.
    dtype : {"float64", "float32"}
        Working precision.
    threads : int or None
        numba threads, which also evaluate the generic path's Hamiltonian blocks (a
        torch system's ops then run on one torch thread each); ``None``: the free
        cores (:func:`reachbench.core.threads.threads`), not numba's all cores.
    kernel : {"auto", "generic"}
        ``auto``: the fused, generated kernel for control-affine systems (whose
        methods take numpy) and the generic path (the system's own batched
        Hamiltonian, numpy or torch) otherwise; ``generic`` forces the generic path.
        Both give the same numbers to round-off.
    """

    scheme: str = "weno5"
    rk_order: int = 3
    dissipation: str = "global"
    cfl: float = 0.75
    dtype: str = "float64"
    threads: int | None = None
    kernel: str = "auto"

    def __post_init__(self) -> None:
        _check("scheme", self.scheme, SCHEMES)
        _check("rk_order", self.rk_order, (1, 2, 3))
        _check("dissipation", self.dissipation, DISSIPATIONS)
        _check("dtype", self.dtype, DTYPES)
        _check("kernel", self.kernel, KERNELS)
        if not 0 < self.cfl <= 1:
            raise UsageError(f"--cfl {self.cfl!r}: must lie in (0, 1]")
        if self.threads is not None and self.threads < 1:
            raise UsageError(f"--threads {self.threads!r}: must be a positive integer")

    @classmethod
    def with_accuracy(cls, accuracy: str, **overrides) -> "SolverSettings":
        """Preset: low (first/RK1), medium (ENO2/RK2), high (WENO3/RK3), very_high (WENO5/RK3)."""
        _check("accuracy", accuracy, tuple(ACCURACY))
        scheme, order = ACCURACY[accuracy]
        return cls(scheme=scheme, rk_order=order, **overrides)

    @property
    def ghost_width(self) -> int:
        return GHOST_WIDTH[self.scheme]

    def to_dict(self) -> dict:
        """Everything that changes the numbers (threads do not; the kernel only at round-off)."""
        d = dataclasses.asdict(self)
        d.pop("threads")
        d.pop("kernel")
        return d


def _check(name: str, value, choices) -> None:
    if value not in choices:
        flag = name.replace("_", "-")
        raise UsageError(
            f"{flag} {value!r} is not valid; choose from: {', '.join(map(str, choices))}"
        )
