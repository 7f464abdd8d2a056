"""The value-model interface: what scoring, controllers and rollouts ask of any solver's V.

A value model answers ``value(x, tau)`` (shape ``x.shape[:-1]``) and ``gradient(x, tau)``
(shape ``x.shape``) at states ``x`` of shape ``(..., n)`` and time-to-go ``tau``: a grid
:class:`~reachbench.core.value.ValueFunction`, a network's
:class:`~neural.inference.NeuralValue`, a projection, a bound, a nested pair, and the
rollouts' fast fields over them.

Every implementation declares its :attr:`AbstractValueModel.outside` rule: what
``value`` answers by default at a state beyond the domain box along a non-periodic axis
-- ``"nan"`` (no value there: a grid's interpolant and a network say nothing outside what
they were given) or ``"clamp"`` (the value at the nearest point of the box: a
projection's or a bound's image of a domain state may leave its low grid's box, and the
reference must still answer there). ``gradient`` always defaults to ``"clamp"``: a
controller needs a direction wherever the state goes. A caller that cares passes
``outside=`` and says why; tests/unit/test_value_models.py checks that each class's
defaults are the rule it declares.
"""

from __future__ import annotations

import abc
import inspect
from typing import ClassVar

import numpy as np

#: The rules a value model may declare for states beyond its box.
OUTSIDE_RULES = ("nan", "clamp")


class AbstractValueModel(abc.ABC):
    """A value function ``V(x, tau)`` that answers values and gradients at states."""

    #: What :meth:`value` answers beyond the domain box by default (:data:`OUTSIDE_RULES`).
    outside: ClassVar[str]

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        rule = inspect.getattr_static(cls, "outside", None)
        # a wrapper may answer with its model's rule (a property)
        if not inspect.isabstract(cls) and not isinstance(rule, property) \
                and rule not in OUTSIDE_RULES:
            raise TypeError(f"{cls.__name__} must declare its `outside` rule, one of "
                            f"{OUTSIDE_RULES}, not {rule!r}")

    @abc.abstractmethod
    def value(self, x: np.ndarray, tau: float, *args, **kwargs) -> np.ndarray:
        """``V`` at states ``x`` (..., n) and time-to-go ``tau``; shape ``x.shape[:-1]``."""

    @abc.abstractmethod
    def gradient(self, x: np.ndarray, tau: float, *args, **kwargs) -> np.ndarray:
        """``grad_x V`` at states ``x`` (..., n); shape ``x.shape``."""
