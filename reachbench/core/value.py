"""``ValueFunction``: values on a grid at a set of times-to-go, the hand-over between
solvers, metrics, controllers and files."""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from reachbench.core.grid import Grid
from reachbench.core.io import atomic_open
from reachbench.core.models import AbstractValueModel


@dataclass(frozen=True, eq=False)
class ValueFunction(AbstractValueModel):
    """V(x, tau) sampled on ``grid`` at increasing times-to-go ``times``.

    ``values`` has shape ``(len(times), *grid.shape)``. Between saved times the
    value is interpolated linearly in time; in space multilinearly (periodic-aware).
    """

    #: No value beyond the grid's box: the solution says nothing there.
    outside: ClassVar[str] = "nan"

    values: np.ndarray
    times: np.ndarray
    grid: Grid
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        values, times = np.asarray(self.values), np.asarray(self.times, dtype=float)
        if values.shape[1:] != self.grid.shape or values.shape[0] != times.shape[0]:
            raise ValueError(
                f"values shape {values.shape} does not match times {times.shape} "
                f"and grid {self.grid.shape}"
            )
        if times.size > 1 and np.any(np.diff(times) <= 0):
            raise ValueError("times must be strictly increasing")
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "times", times)

    # -- time ----------------------------------------------------------------------
    @property
    def horizon(self) -> float:
        return float(self.times[-1])

    def _bracket(self, tau: float) -> tuple[int, int, float]:
        times = self.times
        tol = 1e-9 * max(1.0, abs(times[-1]))
        if not times[0] - tol <= tau <= times[-1] + tol:
            raise ValueError(f"tau={tau} is outside the saved times [{times[0]}, {times[-1]}]")
        if times.size == 1:
            return 0, 0, 0.0
        j = int(np.clip(np.searchsorted(times, tau), 1, times.size - 1))
        theta = float(np.clip((tau - times[j - 1]) / (times[j] - times[j - 1]), 0.0, 1.0))
        if theta < 1e-12:
            return j - 1, j - 1, 0.0
        if theta > 1 - 1e-12:
            return j, j, 0.0
        return j - 1, j, theta

    def at(self, tau: float) -> np.ndarray:
        """The value array (grid shape) at time-to-go ``tau``."""
        a, b, theta = self._bracket(tau)
        if theta == 0.0:
            return self.values[a]
        return (1.0 - theta) * self.values[a] + theta * self.values[b]

    @property
    def final(self) -> np.ndarray:
        return self.values[-1]

    def brt(self, tau: float | None = None) -> np.ndarray:
        """Boolean mask of the BRT ``{V <= 0}`` at ``tau`` (default: the horizon)."""
        return self.at(self.horizon if tau is None else tau) <= 0.0

    # -- space ---------------------------------------------------------------------
    def _apply(self, kind: str, x: np.ndarray, tau: float, clamp: bool) -> np.ndarray:
        from reachbench.core import interpolation

        fn = interpolation.value_at if kind == "value" else interpolation.gradient_at
        x = np.asarray(x, dtype=float)
        lead = x.shape[:-1]
        a, b, theta = self._bracket(tau)
        out = fn(self.values[a], self.grid, x, clamp)
        if theta:
            out = (1.0 - theta) * out + theta * fn(self.values[b], self.grid, x, clamp)
        return out.reshape(lead) if kind == "value" else out.reshape(*lead, self.grid.ndim)

    def value(self, x: np.ndarray, tau: float, outside: str = "nan") -> np.ndarray:
        """V at states ``x`` (..., ndim). ``outside``: ``"nan"`` or ``"clamp"`` to the box."""
        return self._apply("value", x, tau, _clamp(outside))

    def gradient(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        """Interpolated gradient of V at states ``x``, shape (..., ndim)."""
        return self._apply("gradient", x, tau, _clamp(outside))

    # -- files ---------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Write ``values``, ``times``, ``axis0..``, ``periodic``, ``metadata`` (npz, atomic)."""
        arrays = {f"axis{i}": a for i, a in enumerate(self.grid.axes)}
        with atomic_open(path) as fh:
            np.savez(
                fh,
                values=self.values,
                times=self.times,
                periodic=np.asarray(self.grid.periodic),
                metadata=np.asarray(json.dumps(dict(self.metadata), sort_keys=True, default=str)),
                **arrays,
            )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ValueFunction":
        with np.load(path, allow_pickle=False) as data:
            n = sum(1 for k in data.files if k.startswith("axis"))
            axes = [data[f"axis{i}"] for i in range(n)]
            periodic = data["periodic"] if "periodic" in data.files else np.zeros(n, bool)
            meta = json.loads(str(data["metadata"])) if "metadata" in data.files else {}
            return cls(data["values"], data["times"], Grid.from_axes(axes, periodic), meta)


def _clamp(outside: str) -> bool:
    if outside not in ("nan", "clamp"):
        raise ValueError(f"outside={outside!r}; choose 'nan' or 'clamp'")
    return outside == "clamp"
