"""Exact reductions of a system onto a lower-dimensional one, and value functions through them.

A :class:`Projection` is a map ``phi`` from a system's states to another system's
states under which the two games are the same (the 6-D two-vehicle game seen in the
evader's frame is Air3D): then ``V(x) = V_low(phi(x))`` exactly, and a grid solution
of the low system is a reference for the high one. :class:`ProjectedValue` is that
composite: ``value`` through the map, ``gradient`` by the chain rule
``J(x)^T grad V_low(phi(x))``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from reachbench.core.models import AbstractValueModel

#: Central-difference step of the map's Jacobian (the maps are smooth and cheap).
_EPS = 1e-6


@dataclass(frozen=True)
class Projection:
    """``phi``: this system's states -> ``system``'s states, an exact reduction of the game.

    Attributes
    ----------
    name : str
        What the reference is called: ``--reference NAME-projection``.
    system : AbstractSystem
        The low-dimensional system (solved on a grid).
    state_map : callable
        ``state_map(x, xp) -> components`` of the low system's state.
    description : str
        One line for the report: what the map is.
    """

    name: str
    system: Any
    state_map: Callable[..., tuple]
    description: str

    def map_states(self, x: np.ndarray) -> np.ndarray:
        """``phi`` on states ``(N, n)``: ``(N, n_low)``."""
        x = np.asarray(x, dtype=np.float64)
        low = self.state_map(tuple(x.T), np)
        return np.stack([np.broadcast_to(np.asarray(c, dtype=np.float64), x.shape[:1])
                         for c in low], axis=-1)

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """``d phi / dx`` at ``x``: ``(N, n_low, n)``, by central differences.

        Differences along the low system's periodic axes are wrapped, so a heading
        that crosses ``pi`` inside the stencil does not show a jump of ``2 pi``.
        """
        x = np.asarray(x, dtype=np.float64)
        n = x.shape[1]
        periodic = self.system.periodic_axes
        cols = []
        for j in range(n):
            step = np.zeros(n)
            step[j] = _EPS
            diff = self.map_states(x + step) - self.map_states(x - step)
            for k in periodic:
                diff[:, k] = (diff[:, k] + math.pi) % (2 * math.pi) - math.pi
            cols.append(diff / (2 * _EPS))
        return np.stack(cols, axis=-1)


class ProjectedValue(AbstractValueModel):
    """A low system's value function seen from the high system: ``V(x) = V_low(phi(x))``.

    Parameters
    ----------
    low : value function
        Anything with ``value(x, tau)`` and ``gradient(x, tau)`` on the low system's
        states (a grid :class:`~reachbench.core.value.ValueFunction`).
    projection : Projection
        The map.
    """

    #: The image of a domain state may leave the low grid's box; the reference answers there.
    outside: ClassVar[str] = "clamp"

    def __init__(self, low: Any, projection: Projection) -> None:
        self.low = low
        self.projection = projection

    def value(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        return self.low.value(self.projection.map_states(x), tau, outside=outside)

    def gradient(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        p_low = self.low.gradient(self.projection.map_states(x), tau, outside=outside)
        return np.einsum("nk,nkj->nj", p_low, self.projection.jacobian(x))

    def extrapolated(self, x: np.ndarray) -> np.ndarray:
        """States whose image leaves the low grid's box along a non-periodic axis.

        There the low value rests on extrapolated nodes: rollouts treat a verdict
        reached at such a state as unverified (:mod:`reachbench.evaluation.rollouts.outcomes`).
        """
        x = np.asarray(x, dtype=np.float64)
        out = np.zeros(x.shape[0], dtype=bool)
        grid = getattr(self.low, "grid", None)
        if grid is None:
            return out
        y = self.projection.map_states(x)
        for k, per in enumerate(grid.periodic):
            if not per:
                out |= (y[:, k] < grid.lo[k]) | (y[:, k] > grid.hi[k])
        return out
