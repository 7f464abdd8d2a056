"""The 10-D narrow passage (DeepReach Sec. V-D): two cars, reach both goals, avoid all.

State ``[x1, y1, theta1, v1, phi1, x2, y2, theta2, v2, phi2]`` (car 1 then car 2, each
the bicycle of :mod:`~reachbench.core.systems.narrow_passage`), controls
``(a1, psi1, a2, psi2)``, no disturbance: both cars cooperate (reach mode). The
target is ``l = max(l1, l2)`` (both cars in their goals at once), the obstacle
``g = -min(curb and stranded-car clearances of both cars, |p1 - p2| - L)``.

No grid reaches 10-D, but a certain bound does: if the pair can make it, each car
alone can, as the other car only removes options (``l >= l_i`` and ``g >= g_i``
for either car's own ``l_i``, ``g_i`` of :class:`~reachbench.core.systems.car5d.Car5D`),
so ``V >= max(V_car1, V_car2)`` and the feasible set lies inside both cars' own
feasible sets: the ``single-car`` outer bound of :meth:`NarrowPassage10D.bounds`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from reachbench.core.systems.base import Box
from reachbench.core.systems.car5d import Car5D
from reachbench.core.systems.narrow_passage import GOALS, LANE_Y, PassageScene

_CAR_AXES = ("x", "y", "theta", "v", "phi")


def _car(x, car: int) -> tuple:
    """Car ``car``'s (1 or 2) five components of a joint state."""
    return tuple(x[5 * (car - 1): 5 * car])


@dataclass(frozen=True)
class NarrowPassage10D(PassageScene):
    """Two bicycle cars passing a stranded car on a two-lane road (a 10-D BRAT)."""

    name: ClassVar[str] = "narrowpassage10d"
    description: ClassVar[str] = ("two cars passing a stranded car, 10-D reach-avoid (BRAT), "
                                  "state limits (DeepReach Sec. V-D)")
    axis_names: ClassVar[tuple[str, ...]] = tuple(f"{a}{c}" for c in (1, 2) for a in _CAR_AXES)
    periodic_axes: ClassVar[tuple[int, ...]] = (2, 7)
    n_cars: ClassVar[int] = 2
    #: DeepReach's slice [-6, -1.4, 0, 6.5, 0, -6, 1.4, -pi, 0, 0] over car 1's position,
    #: with car 2's speed 0 raised to the limit v_min = 0.001 (0 is outside the domain).
    plot_slice: ClassVar = {2: 0.0, 3: 6.5, 4: 0.0, 5: -6.0, 6: 1.4, 7: -math.pi, 8: 0.001, 9: 0.0}
    #: Each car's (x, y) axes, for the rollout figures.
    vehicles: ClassVar = {"car 1": (0, 1), "car 2": (5, 6)}
    #: Cruise speed of the nominal controllers [m/s].
    cruise: ClassVar[float] = 4.0

    @property
    def domain(self) -> Box:
        lo, hi = self.car_box()
        return Box(lo + lo, hi + hi)

    @property
    def control_box(self) -> Box:
        lo, hi = (self.a_min, -self.psi_max), (self.a_max, self.psi_max)
        return Box(lo + lo, hi + hi)

    @property
    def disturbance_box(self) -> Box:
        return Box((), ())

    def control_bounds(self, x, xp):
        (lo1, hi1), (lo2, hi2) = (self.car_control_bounds(_car(x, c), xp) for c in (1, 2))
        return lo1 + lo2, hi1 + hi2

    def drift(self, x, xp):
        return self.car_drift(_car(x, 1), xp) + self.car_drift(_car(x, 2), xp)

    def control_matrix(self, x, xp):
        z = (0.0, 0.0, 0.0, 0.0)
        return (z, z, z, (1.0, 0.0, 0.0, 0.0), (0.0, 1.0, 0.0, 0.0),
                z, z, z, (0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0))

    def disturbance_matrix(self, x, xp):
        return ((),) * 10

    def car_targets(self, x, xp) -> tuple[Any, Any]:
        """``(l1, l2)``: each car's distance to its goal minus ``L``."""
        return tuple(self.goal_distance(_car(x, c), GOALS[c], xp) for c in (1, 2))

    def target(self, x, xp):
        l1, l2 = self.car_targets(x, xp)
        return xp.maximum(l1, l2)

    def obstacle(self, x, xp):
        c1, c2 = _car(x, 1), _car(x, 2)
        gap = xp.sqrt((c1[0] - c2[0]) ** 2 + (c1[1] - c2[1]) ** 2) - self.length
        nearest = gap
        for d in self.road_clearances(c1, xp) + self.road_clearances(c2, xp):
            nearest = xp.minimum(nearest, d)
        return -nearest

    def nominal_control(self, x, xp):
        """Each car keeps its lane towards its goal at :attr:`cruise` (the collision course
        of paper Fig. 4: car 1's lane is blocked by the stranded car)."""
        u1 = self.lane_keeping(_car(x, 1), LANE_Y[1], 1.0, self.cruise, xp)
        u2 = self.lane_keeping(_car(x, 2), LANE_Y[2], -1.0, self.cruise, xp)
        return u1 + u2

    def single_cars(self) -> tuple[Car5D, Car5D]:
        """Car 1 and car 2 alone, with this scene's road, limits and horizon."""
        return Car5D.for_car(1, self), Car5D.for_car(2, self)

    def bounds(self) -> dict:
        """``single-car``: the outer bound ``max(V_car1(x[:5]), V_car2(x[5:]))``."""
        from reachbench.core.bounds import Bound
        from reachbench.core.projection import Projection

        car1, car2 = self.single_cars()
        members = (
            Projection("car1", car1, lambda x, xp: _car(x, 1), "car 1's own five axes"),
            Projection("car2", car2, lambda x, xp: _car(x, 2), "car 2's own five axes"),
        )
        return {"single-car": Bound(
            "single-car", "outer", members,
            "each car alone must reach its goal past the curbs and the stranded car: "
            "the other car only removes options, so V >= max(V_car1, V_car2)")}
