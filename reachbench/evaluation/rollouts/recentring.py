"""Query a solver at the recentred state of a game that moving every vehicle leaves unchanged.

A system with a ``recentre(x)`` method (``collision9d``: all vehicles translated so
that their centroid sits at the origin; the value, the target and every input are
invariant under that move) lets a rollout ask its solver about the same situation
inside the box the solver knows, instead of about a state outside it. Without this,
vehicles that drift out of the box *together* -- far more often than they leave each
other's reach -- would end most rollouts *unverified* (the solver answering with
extrapolated values there).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from reachbench.core.models import AbstractValueModel


class Recentred(AbstractValueModel):
    """``model`` queried at ``system.recentre(x)``: the same situation moved into its box.

    :meth:`extrapolated` tells the rollouts where even the moved state lies beyond
    what the model knows (the vehicles are then too far apart for it).
    """

    def __init__(self, model, system) -> None:
        self.model, self.system = model, system

    @property
    def outside(self) -> str:
        """The wrapped model's rule: it answers every query."""
        return self.model.outside

    def value(self, x, tau, **kw):
        return self.model.value(self.system.recentre(x), tau, **kw)

    def gradient(self, x, tau, **kw):
        return self.model.gradient(self.system.recentre(x), tau, **kw)

    def map_inner(self, fn) -> "Recentred":
        """The same recentring around ``fn(model)`` (rollouts swap in a faster field)."""
        return Recentred(fn(self.model), self.system)

    def extrapolated(self, x) -> np.ndarray:
        """Where the moved state is beyond what ``model`` knows: its own test when it has
        one (a pairwise bound: a pair image outside its pair's grid), else the domain box."""
        from reachbench.evaluation.rollouts.simulation import outside_domain

        moved = self.system.recentre(x)
        own = getattr(self.model, "extrapolated", None)
        return own(moved) if callable(own) else outside_domain(self.system, moved)


def recentred(system, model: Any) -> Any:
    """``model`` wrapped in :class:`Recentred` when ``system`` can recentre, else itself."""
    if callable(getattr(system, "recentre", None)) and not isinstance(model, Recentred):
        return Recentred(model, system)
    return model
