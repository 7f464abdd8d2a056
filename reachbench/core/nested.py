"""A fine value function on the domain, nested in a coarser one on a larger box.

A rollout leaves the domain box; from there the worst-case disturbance needs a value
function that still knows the game. :class:`NestedValue` answers with the fine
(reference) solution well inside its box and with a solve on a larger box elsewhere,
so that a trajectory is only *unverified* when it leaves the larger box too
(:mod:`reachbench.evaluation.rollouts.outcomes`).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np

from reachbench.core.models import AbstractValueModel

#: Cells of the fine grid next to its box's edge that defer to the outer solve: the fine
#: solution's edge nodes rest on extrapolated boundary values, the outer one's do not.
EDGE_CELLS = 3


class NestedValue(AbstractValueModel):
    """``inner`` where a state is inside its box (less :data:`EDGE_CELLS` cells), else ``outer``.

    Parameters
    ----------
    inner, outer : ValueFunction
        Grid solutions of the same game (same axes); ``outer``'s box holds ``inner``'s.
    """

    #: Beyond the outer box a rollout is unverified anyway; the field still answers there.
    outside: ClassVar[str] = "clamp"

    def __init__(self, inner, outer) -> None:
        gi, go = inner.grid, outer.grid
        for k, per in enumerate(gi.periodic):
            if not per and not (go.lo[k] <= gi.lo[k] and gi.hi[k] <= go.hi[k]):
                raise ValueError(f"the outer box [{go.lo}, {go.hi}] does not hold the inner "
                                 f"one [{gi.lo}, {gi.hi}] on axis {k}")
        self.inner, self.outer = inner, outer
        self.vf = outer  # the box the rollouts trust (outcomes.field_box)
        margin = [EDGE_CELLS * h for h in gi.spacings]
        axes = [k for k, per in enumerate(gi.periodic) if not per]
        self._lo = np.array([gi.lo[k] + margin[k] for k in axes])
        self._hi = np.array([gi.hi[k] - margin[k] for k in axes])
        self._axes = axes

    def use_inner(self, x: np.ndarray) -> np.ndarray:
        """Rows of ``x`` the inner (fine) solution answers."""
        y = x[:, self._axes]
        return np.all((y >= self._lo) & (y <= self._hi), axis=1)

    def _pick(self, method: str, x, tau, outside):
        x = np.asarray(x, dtype=float)
        inside = self.use_inner(x)
        first = getattr(self.outer, method)(x[:1], tau, outside=outside)
        out = np.empty((x.shape[0],) + first.shape[1:], dtype=float)
        for mask, vf in ((inside, self.inner), (~inside, self.outer)):
            if mask.any():
                out[mask] = getattr(vf, method)(x[mask], tau, outside=outside)
        return out

    def value(self, x, tau: float, outside: str = "clamp") -> np.ndarray:
        return self._pick("value", x, tau, outside)

    def gradient(self, x, tau: float, outside: str = "clamp") -> np.ndarray:
        return self._pick("gradient", x, tau, outside)

    def extrapolated(self, x) -> np.ndarray:
        """States outside the outer box along a non-periodic axis."""
        x = np.asarray(x, dtype=float)
        go = self.outer.grid
        out = np.zeros(x.shape[0], dtype=bool)
        for k, per in enumerate(go.periodic):
            if not per:
                out |= (x[:, k] < go.lo[k]) | (x[:, k] > go.hi[k])
        return out
