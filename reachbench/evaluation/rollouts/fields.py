"""The gradient fields a rollout queries at every Euler step: a grid value function's by a
fused two-slice kernel (also nested, under a projection, a bound or recentring).

:func:`gradient_field` picks the fast source for a model, the same numbers as the model's own
``gradient(x, tau, outside="clamp")``; :func:`~reachbench.evaluation.rollouts.simulation.simulate`
asks it for both players' fields.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from reachbench.core.models import AbstractValueModel


class GridGradient(AbstractValueModel):
    """``gradient(x, tau)`` of a :class:`~reachbench.core.value.ValueFunction` for rollouts.

    Same numbers as ``vf.gradient(x, tau, outside="clamp")``, computed with the
    fused two-slice kernel of :mod:`reachbench.evaluation.rollouts.kernels`.
    """

    #: The kernels clamp to the grid's box, value and gradient alike.
    outside: ClassVar[str] = "clamp"

    def __init__(self, vf) -> None:
        from reachbench.evaluation.rollouts import kernels as rollout_kernels

        self._kernels = (rollout_kernels.gradient_between_serial,
                         rollout_kernels.gradient_between)
        self._value_kernels = (rollout_kernels.value_between_serial,
                               rollout_kernels.value_between)
        self._parallel_min = rollout_kernels.PARALLEL_MIN
        self._args = rollout_kernels.grid_args(vf.grid)
        self._slices = [np.ascontiguousarray(v, dtype=np.float64).ravel() for v in vf.values]
        self.vf = vf

    def gradient(self, x: np.ndarray, tau: float) -> np.ndarray:
        a, b, theta = self.vf._bracket(tau)
        xs = np.ascontiguousarray(x, dtype=np.float64)
        out = np.empty_like(xs)
        kernel = self._kernels[xs.shape[0] >= self._parallel_min]
        kernel(self._slices[a], self._slices[b], float(theta), *self._args, xs, out)
        return out

    def value(self, x: np.ndarray, tau: float) -> np.ndarray:
        """``vf.value(x, tau, outside="clamp")`` (the same numbers), shape ``x.shape[:-1]``."""
        x = np.asarray(x, dtype=np.float64)
        lead = x.shape[:-1]
        a, b, theta = self.vf._bracket(tau)
        xs = np.ascontiguousarray(x.reshape(-1, x.shape[-1]))
        out = np.empty(xs.shape[0])
        kernel = self._value_kernels[xs.shape[0] >= self._parallel_min]
        kernel(self._slices[a], self._slices[b], float(theta), *self._args, xs, out)
        return out.reshape(lead)


class NestedGradient(AbstractValueModel):
    """:class:`~reachbench.core.nested.NestedValue` with the fused kernel on both grids."""

    outside: ClassVar[str] = "clamp"  # the nested pair's own

    def __init__(self, nested) -> None:
        self.nested = nested
        self.inner, self.outer = GridGradient(nested.inner), GridGradient(nested.outer)
        self.vf = nested.vf
        self.extrapolated = nested.extrapolated

    def gradient(self, x: np.ndarray, tau: float, inner=None) -> np.ndarray:
        """``inner``: the inner grid's gradient at ``x`` if the caller has it already (the
        grid's own controller: inside the inner box its query is ``x`` itself)."""
        x = np.asarray(x, dtype=np.float64)
        inside = self.nested.use_inner(x)
        out = np.empty_like(x)
        if inner is not None:
            out[inside] = inner[inside]
        elif inside.any():
            out[inside] = self.inner.gradient(x[inside], tau)
        if not inside.all():
            out[~inside] = self.outer.gradient(x[~inside], tau)
        return out

    def value(self, x: np.ndarray, tau: float) -> np.ndarray:
        return self.nested.value(x, tau)


class _FastLow(AbstractValueModel):
    """A low grid solution under a projection, its clamped gradients from the fused kernel."""

    outside: ClassVar[str] = "clamp"  # the projection's, which asks for it

    def __init__(self, vf) -> None:
        self.vf, self.grid, self.times = vf, vf.grid, vf.times
        self.fast = GridGradient(vf)

    def value(self, x, tau, outside: str = "clamp"):
        if outside == "clamp":  # a bound's members, at every step of its controller
            return self.fast.value(x, tau)
        return self.vf.value(x, tau, outside=outside)

    def gradient(self, x, tau, outside: str = "clamp"):
        if outside == "clamp":
            return self.fast.gradient(x, tau)
        return self.vf.gradient(x, tau, outside=outside)


def gradient_field(model: Any) -> Any:
    """A fast gradient source for ``model``: the fused kernel for grid value functions
    (:class:`GridGradient`, :class:`NestedGradient`), also under a projection, a bound
    or recentring (the same numbers); else the model itself."""
    from reachbench.core.bounds import BoundValue
    from reachbench.core.nested import NestedValue
    from reachbench.core.projection import ProjectedValue
    from reachbench.core.value import ValueFunction

    if isinstance(model, ValueFunction):
        return GridGradient(model)
    if isinstance(model, NestedValue):
        return NestedGradient(model)
    if isinstance(model, ProjectedValue) and isinstance(model.low, ValueFunction):
        return ProjectedValue(_FastLow(model.low), model.projection)
    if isinstance(model, BoundValue):
        return BoundValue([gradient_field(m) for m in model.members], model.side, model.names)
    inner = getattr(model, "map_inner", None)  # a wrapper (recentring): speed up what it wraps
    return inner(gradient_field) if callable(inner) else model
