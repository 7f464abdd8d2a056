"""Where a rollout asks a solver about the state: as it is (``raw``) or recentred.

``raw``: the state itself, neither moved nor clamped into the domain box -- what
DeepReach's own verification code does with its network at every Euler step. A model
that can answer beyond its box (a network: ``extrapolates``) is asked there as it is; one
that cannot (a grid's interpolant) keeps its own rule (the nearest point of its box).
``recentred``: a game invariant under moving every vehicle (``multivehicle9d``) is asked
about :meth:`recentre`'s image of the state, then clamped into the box, as reachbench has
always done (:mod:`reachbench.evaluation.rollouts.recentring`); a system that cannot
recentre is asked about the state clamped into the box.

A model not trained by reachbench (a DeepReach checkpoint or run folder, a module or a
callable handed over in Python) is queried ``raw`` unless ``--query`` says otherwise: its
controller is the one its authors deploy. The project's own networks and every other
solver keep ``recentred`` (today's numbers).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from reachbench.core.models import AbstractValueModel
from reachbench.evaluation.rollouts.recentring import recentred

#: The ``--query`` choices.
QUERIES = ("raw", "recentred")
#: The default for the project's own solvers (foreign models: ``raw``).
OWN_DEFAULT = "recentred"


class AsIs(AbstractValueModel):
    """``model`` asked about the state as it is: rollouts neither recentre nor clamp it.

    A model that ``extrapolates`` (a network) is asked with ``outside="extrapolate"``
    beyond its box; any other answers by its own rule there.
    """

    #: Read by :func:`~reachbench.evaluation.rollouts.simulation.simulate`: no clamp.
    raw = True

    def __init__(self, model) -> None:
        self.model = model
        self._kw = {"outside": "extrapolate"} if getattr(model, "extrapolates", False) else {}

    @property
    def outside(self) -> str:
        """The wrapped model's rule (its own value queries are unchanged)."""
        return self.model.outside

    def value(self, x, tau, **kw):
        return self.model.value(x, tau, **{**self._kw, **kw})

    def gradient(self, x, tau, **kw):
        return self.model.gradient(x, tau, **{**self._kw, **kw})

    def map_inner(self, fn) -> "AsIs":
        """The same raw queries around ``fn(model)`` (rollouts swap in a faster field)."""
        return AsIs(fn(self.model))


def is_foreign(options: Mapping[str, Any], name: str) -> bool:
    """Whether solver ``name`` of a run is a model reachbench did not train: the ``neural``
    solver evaluating a DeepReach checkpoint (``--checkpoint-format deepreach``, a run
    folder) or a model handed over in Python."""
    from reachbench.harness.runners import foreign_model
    from reachbench.harness.runners.neural import checkpoint_format

    ckpt = options.get("checkpoint")
    if name != "neural" or not ckpt:
        return False
    return foreign_model.is_memory(ckpt) or checkpoint_format(options) == "deepreach"


def query_mode(options: Mapping[str, Any], name: str) -> str:
    """``--query`` for solver ``name``: given, else ``raw`` for a foreign model and
    :data:`OWN_DEFAULT` for the project's own."""
    given = options.get("query")
    if given:
        return given
    return "raw" if is_foreign(options, name) else OWN_DEFAULT


def queried(system, model: Any, mode: str) -> Any:
    """``model`` wrapped so that the rollouts ask it about states as ``mode`` says.

    ``raw``: a model that ``extrapolates`` (a network) in :class:`AsIs`; any other as it is,
    unrecentred (a grid clamps to its own box, which may be wider than the domain: a
    ``--rollout-box`` field, whose box the rollouts must still see).
    """
    if mode == "raw":
        if isinstance(model, AsIs) or not getattr(model, "extrapolates", False):
            return model
        return AsIs(model)
    if mode == "recentred":
        return recentred(system, model)
    raise ValueError(f"query={mode!r}: choose from {', '.join(QUERIES)}")
