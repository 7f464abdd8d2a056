"""Small systems whose value functions are known in closed form (for the tests).

* ``integrator1d``: x' = u + d, |u| <= u_max, |d| <= d_max, target |x| <= r.
* ``integrator2d``: the same on each of two axes (box inputs), disk target.
* ``advection2d``: x' = c on the periodic torus [-pi, pi)^2, smooth target:
  the BRS is ``l(x + c tau)`` exactly (convergence order, periodic wrap-around).

Whoever wins the 1-D race sets the speed ``c`` at which the guaranteed distance
to the centre shrinks: ``c = u_max - d_max`` when the control reaches, ``d_max -
u_max`` when the disturbance pursues an avoiding control.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from reachbench.core.systems.base import Box, ControlAffineSystem, param


def _shrink(a: Any, amount: float, xp: Any) -> Any:
    """``max(|a| - amount, 0)``: the distance left after closing in by ``amount``."""
    return xp.maximum(xp.abs(a) - amount, 0.0 * a)


@dataclass(frozen=True)
class _Integrator(ControlAffineSystem):
    """Shared parameters and the closed form of the box-input integrators."""

    extent_parameter: ClassVar[str] = "extent"

    #: ``l = |x| - radius`` is a distance: 1-Lipschitz (for the target rate bound).
    target_lipschitz: ClassVar[float] = 1.0

    u_max: float = param(1.0, "control bound per axis")
    d_max: float = param(0.5, "disturbance bound per axis")
    radius: float = param(0.5, "target radius")
    extent: float = param(2.0, "half-width of the domain")
    mode: str = param("reach", "players' roles: reach (control minimises) or avoid")
    horizon: float = param(1.0, "time horizon T")

    @property
    def closing_speed(self) -> float:
        """Speed at which the worst-case distance to the centre shrinks (may be < 0)."""
        diff = self.u_max - self.d_max
        return diff if self.mode == "reach" else -diff

    @property
    def domain(self) -> Box:
        n = self.state_dim
        return Box((-self.extent,) * n, (self.extent,) * n)

    @property
    def control_box(self) -> Box:
        n = self.state_dim
        return Box((-self.u_max,) * n, (self.u_max,) * n)

    @property
    def disturbance_box(self) -> Box:
        n = self.state_dim
        return Box((-self.d_max,) * n, (self.d_max,) * n)

    def drift(self, x, xp):
        return (0.0,) * self.state_dim

    def _identity(self) -> tuple:
        n = self.state_dim
        return tuple(tuple(1.0 if i == j else 0.0 for j in range(n)) for i in range(n))

    def control_matrix(self, x, xp):
        return self._identity()

    def disturbance_matrix(self, x, xp):
        return self._identity()

    def target(self, x, xp):
        return xp.sqrt(sum(c**2 for c in x)) - self.radius

    def exact_value(self, x, tau, problem, xp):
        c = self.closing_speed
        if c > 0:  # the set grows; BRS and BRT coincide
            return xp.sqrt(sum(_shrink(a, c * tau, xp) ** 2 for a in x)) - self.radius
        if problem == "brt":  # the distance never shrinks: the tube is the target
            return self.target(x, xp)
        if problem == "brs" and self.state_dim == 1:
            return xp.abs(x[0]) - c * tau - self.radius
        raise NotImplementedError(f"no closed form for {self.name} problem={problem} with c <= 0")

    def validate(self) -> None:
        super().validate()
        for name in ("u_max", "d_max", "radius", "extent"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be non-negative")
        if not self.radius < self.extent:
            raise ValueError(f"radius={self.radius} must be smaller than extent={self.extent}")


@dataclass(frozen=True)
class Integrator1D(_Integrator):
    name: ClassVar[str] = "integrator1d"
    description: ClassVar[str] = "1-D integrator x' = u + d, interval target (closed form)"
    axis_names: ClassVar[tuple[str, ...]] = ("x",)


@dataclass(frozen=True)
class Integrator2D(_Integrator):
    name: ClassVar[str] = "integrator2d"
    description: ClassVar[str] = "2-D integrator x' = u + d with box inputs, disk target (closed form)"
    axis_names: ClassVar[tuple[str, ...]] = ("x1", "x2")

    def bounds(self) -> dict:
        """``slabs``: an outer bound from the two 1-D problems of reaching ``|x_i| <= r``.

        The disk lies inside each slab ``|x_i| <= radius`` and a reachable set only grows
        with its target, so the disk's set (reach or avoid-BRT) lies inside each slab's;
        with box inputs the axes are decoupled and the slab problem on axis ``i`` *is*
        :class:`Integrator1D` on ``x_i``. A certain bound with a closed form: the
        square ``max_i |x_i| <= r + c tau`` around the disk's set.
        """
        from reachbench.core.bounds import Bound
        from reachbench.core.projection import Projection

        low = Integrator1D(u_max=self.u_max, d_max=self.d_max, radius=self.radius,
                           extent=self.extent, mode=self.mode, horizon=self.horizon)
        members = tuple(
            Projection(f"x{i + 1}", low, (lambda x, xp, i=i: (x[i],)), f"x -> x{i + 1}")
            for i in range(2))
        return {"slabs": Bound("slabs", "outer", members,
                               "from the slabs |x_i| <= r that contain the disk target")}


@dataclass(frozen=True)
class Advection2D(ControlAffineSystem):
    """Constant drift on the torus: a smooth, exactly solvable BRS."""

    name: ClassVar[str] = "advection2d"
    description: ClassVar[str] = "2-D constant drift on a periodic torus, smooth target (closed-form BRS)"
    axis_names: ClassVar[tuple[str, ...]] = ("x1", "x2")
    periodic_axes: ClassVar[tuple[int, ...]] = (0, 1)
    mode: ClassVar[str] = "avoid"
    #: ``|grad l| = |(cos x1, -sin x2)| <= sqrt(2)`` (for the target rate bound).
    target_lipschitz: ClassVar[float] = math.sqrt(2.0)

    c1: float = param(1.0, "drift along x1")
    c2: float = param(0.5, "drift along x2")
    offset: float = param(0.5, "target level: l = sin(x1) + cos(x2) - offset")
    horizon: float = param(1.0, "time horizon T")

    @property
    def domain(self) -> Box:
        return Box((-math.pi, -math.pi), (math.pi, math.pi))

    @property
    def control_box(self) -> Box:
        return Box((), ())

    @property
    def disturbance_box(self) -> Box:
        return Box((), ())

    def drift(self, x, xp):
        return (self.c1, self.c2)

    def control_matrix(self, x, xp):
        return ((), ())

    def disturbance_matrix(self, x, xp):
        return ((), ())

    def target(self, x, xp):
        return xp.sin(x[0]) + xp.cos(x[1]) - self.offset

    def exact_value(self, x, tau, problem, xp):
        if problem != "brs":
            raise NotImplementedError("advection2d has a closed form for the BRS only")
        return self.target((x[0] + self.c1 * tau, x[1] + self.c2 * tau), xp)


@dataclass(frozen=True)
class ReachAvoid1D(_Integrator):
    """1-D reach-avoid: reach the interval |x| <= radius without entering an obstacle.

    The obstacle ``[obstacle_lo, obstacle_hi]`` (``g > 0`` inside) sits to the right
    of the target, so it blocks the states beyond it: in 1-D a path cannot go round.
    """

    name: ClassVar[str] = "reachavoid1d"
    description: ClassVar[str] = "1-D reach-avoid: interval target, obstacle interval beside it (BRAT)"
    axis_names: ClassVar[tuple[str, ...]] = ("x",)

    obstacle_lo: float = param(1.0, "left end of the obstacle interval")
    obstacle_hi: float = param(1.5, "right end of the obstacle interval")
    horizon: float = param(2.0, "time horizon T")

    def obstacle(self, x, xp):
        centre = 0.5 * (self.obstacle_lo + self.obstacle_hi)
        return 0.5 * (self.obstacle_hi - self.obstacle_lo) - xp.abs(x[0] - centre)

    def exact_value(self, x, tau, problem, xp):
        """``min_y max(l(y), max_{z between x and y} g(z))`` over reachable ``y``.

        With closing speed ``c > 0`` the controller can reach (and hold) any ``y``
        within ``c tau``; in 1-D the path from ``x`` to ``y`` is the segment between
        them. Evaluated by dense enumeration of ``y`` (numpy only).
        """
        import numpy as np

        if problem != "brat" or self.closing_speed <= 0:
            raise NotImplementedError("reachavoid1d has a reference solution for the BRAT with c > 0")
        x0 = np.asarray(x[0], dtype=float)
        s = np.linspace(-1.0, 1.0, 4001) * self.closing_speed * tau
        ys = x0[..., None] + s  # candidate end points, sorted along the last axis
        g_path = np.empty_like(ys)
        centre = ys.shape[-1] // 2  # s == 0: the start itself
        g = self.obstacle((ys,), np)
        # running max of g from the start outwards in both directions
        g_path[..., centre:] = np.maximum.accumulate(g[..., centre:], axis=-1)
        g_path[..., :centre + 1] = np.maximum.accumulate(g[..., centre::-1], axis=-1)[..., ::-1]
        values = np.maximum(self.target((ys,), np), g_path)
        return values.min(axis=-1)

    def validate(self) -> None:
        super().validate()
        if not self.radius < self.obstacle_lo < self.obstacle_hi < self.extent:
            raise ValueError(
                f"need radius < obstacle_lo < obstacle_hi < extent, got {self.radius}, "
                f"{self.obstacle_lo}, {self.obstacle_hi}, {self.extent}"
            )
