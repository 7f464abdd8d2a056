"""Certain one-sided bounds on a value function, built from exact lower-dimensional ones.

A 9-D or 10-D value function has no grid reference, but it can have a *bound*: the
union of the pairwise BRTs of a three-vehicle game lies inside the joint BRT (a pair
that cannot escape each other collides whatever the third vehicle does), and the
feasible set of a two-car reach-avoid problem lies inside each car's own feasible set
(if the pair can make it, each car alone can). A :class:`Bound` states such a claim as
members -- :class:`~reachbench.core.projection.Projection` maps onto systems a grid
can solve -- and a side:

* ``inner``: ``B(x) = min_i V_i(phi_i(x))`` and ``{B <= 0}`` lies inside the true set
  ``{V <= 0}``. A solver that marks a state with ``B < -e`` safe is certainly wrong.
* ``outer``: ``B(x) = max_i V_i(phi_i(x))`` and the true ``{V <= 0}`` lies inside
  ``{B <= 0}``. A solver that marks a state with ``B > e`` inside its set is certainly
  wrong.

``e`` is the members' own error bar (their grids' error near the zero level); only
errors beyond it are certain. Between ``-e`` and ``e``, and on the far side of the
bound, a bound proves nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from reachbench.core.models import AbstractValueModel
from reachbench.core.projection import Projection

SIDES = ("inner", "outer")


@dataclass(frozen=True)
class Bound:
    """A certain one-sided bound on a system's value function (see the module docstring).

    Attributes
    ----------
    name : str
        What the reference is called on the command line: ``--reference NAME``.
    side : str
        ``"inner"`` (``{B <= 0}`` inside the true set; ``B`` the members' minimum) or
        ``"outer"`` (the true set inside ``{B <= 0}``; ``B`` the members' maximum).
    members : tuple of Projection
        Maps onto low-dimensional systems whose grid solutions make up ``B``. Members
        may share a low system (it is then solved once).
    description : str
        One line for the report: why ``B`` is a bound.
    """

    name: str
    side: str
    members: tuple[Projection, ...]
    description: str

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"Bound {self.name!r}: side {self.side!r} is not one of {SIDES}")
        if not self.members:
            raise ValueError(f"Bound {self.name!r} needs at least one member")
        names = [m.name for m in self.members]
        if len(set(names)) != len(names):
            raise ValueError(f"Bound {self.name!r}: member names repeat: {names}")


class BoundValue(AbstractValueModel):
    """The bound ``B`` as a value function: members' values combined by ``min`` or ``max``.

    Parameters
    ----------
    members : sequence
        One value function per member of the bound, on the *high* system's states
        (:class:`~reachbench.core.projection.ProjectedValue`).
    side : str
        ``"inner"`` (minimum) or ``"outer"`` (maximum).
    names : sequence of str, optional
        The members' names (for :meth:`member_values` columns).
    """

    #: Its members' rule (projections): the bound answers wherever a member's image goes.
    outside: ClassVar[str] = "clamp"

    def __init__(self, members, side: str, names=None) -> None:
        if side not in SIDES:
            raise ValueError(f"side {side!r} is not one of {SIDES}")
        self.members = list(members)
        self.side = side
        self.names = list(names) if names is not None else [str(i) for i in range(len(members))]

    def member_values(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        """Each member's value at ``x``: ``(N, k)``."""
        return np.stack([np.asarray(m.value(x, tau, outside=outside), dtype=float)
                         for m in self.members], axis=-1)

    def _active(self, values: np.ndarray) -> np.ndarray:
        return np.argmin(values, axis=-1) if self.side == "inner" else np.argmax(values, axis=-1)

    def active(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        """Index of the member that decides ``B`` at each state: ``(N,)``."""
        return self._active(self.member_values(x, tau, outside))

    def value(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        values = self.member_values(x, tau, outside)
        return values.min(axis=-1) if self.side == "inner" else values.max(axis=-1)

    def gradient(self, x: np.ndarray, tau: float, outside: str = "clamp") -> np.ndarray:
        """The deciding member's gradient (a one-sided derivative where two members tie).

        A controller that steers with this gradient plays against the pair that is
        closest to deciding the game, the "pairwise controller" of a decomposition.
        """
        x = np.asarray(x, dtype=float)
        pick = self.active(x, tau, outside)
        out = np.zeros_like(x)
        for i, member in enumerate(self.members):
            rows = np.flatnonzero(pick == i)
            if rows.size:
                out[rows] = member.gradient(x[rows], tau, outside=outside)
        return out

    def extrapolated(self, x: np.ndarray) -> np.ndarray:
        """States where some member's value rests on values outside its own grid."""
        masks = [m.extrapolated(x) for m in self.members if hasattr(m, "extrapolated")]
        if not masks:
            return np.zeros(np.asarray(x).shape[0], dtype=bool)
        return np.logical_or.reduce(masks)

    def __repr__(self) -> str:  # pragma: no cover - debugging aid
        return f"BoundValue({self.side}, members={self.names})"


def certain_errors(bound: np.ndarray, solver: np.ndarray, side: str,
                   error_bar: float) -> dict[str, Any]:
    """Counts of the errors a bound proves, at sampled states.

    Parameters
    ----------
    bound, solver : array_like
        ``B`` and the solver's value at the same states.
    side : str
        ``"inner"`` or ``"outer"``.
    error_bar : float
        ``e >= 0``: the bound's own error; only states beyond it count.

    Returns
    -------
    dict
        ``states`` (finite pairs), ``decided`` (states where the bound decides:
        ``B < -e`` inner, ``B > e`` outer), ``errors`` (decided states the solver gets
        wrong: marked safe, ``V > 0``, inner; marked inside, ``V <= 0``, outer) and
        ``marked`` (the solver's own set the errors are a share of for an outer bound:
        ``V <= 0``).
    """
    if side not in SIDES:
        raise ValueError(f"side {side!r} is not one of {SIDES}")
    if not (np.isfinite(error_bar) and error_bar >= 0):
        raise ValueError(f"error bar {error_bar!r} must be a finite number >= 0")
    b = np.asarray(bound, dtype=float)
    v = np.asarray(solver, dtype=float)
    keep = np.isfinite(b) & np.isfinite(v)
    b, v = b[keep], v[keep]
    if side == "inner":
        decided = b < -error_bar
        wrong = decided & (v > 0)
    else:
        decided = b > error_bar
        wrong = decided & (v <= 0)
    return {"states": int(keep.sum()), "decided": int(decided.sum()),
            "errors": int(wrong.sum()), "marked": int(np.sum(v <= 0))}
