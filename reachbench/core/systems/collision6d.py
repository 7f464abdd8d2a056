"""Two Dubins vehicles in joint coordinates: the 6-D 1E1P game (DeepReach Sec. V-B)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems.air3d import Air3D
from reachbench.core.systems.base import Box
from reachbench.core.systems.dubins import DubinsGame


@dataclass(frozen=True)
class Collision6D(DubinsGame):
    """State (x1, x2, x3) the pursuer's position and heading, (x4, x5, x6) the evader's.

    The evader's turn rate is the control (maximises), the pursuer's the disturbance
    (minimises); the target is the collision disk ``||p_pursuer - p_evader|| <= beta``.
    The game only depends on the pursuer's pose in the evader's frame, so
    :meth:`relative_state` maps it onto :class:`~reachbench.core.systems.air3d.Air3D`
    exactly: ``V_6d(x) = V_air3d(relative_state(x))``.
    """

    name: ClassVar[str] = "collision6d"
    description: ClassVar[str] = "two Dubins vehicles in joint coordinates, 6-D, avoid (1E1P)"
    axis_names: ClassVar[tuple[str, ...]] = ("x1", "x2", "x3", "x4", "x5", "x6")
    periodic_axes: ClassVar[tuple[int, ...]] = (2, 5)
    #: Pursuer at the origin heading up-left, evader heading along x4 (a slice over the
    #: evader's position).
    plot_slice: ClassVar = {0: 0.0, 1: 0.0, 2: math.pi / 2, 5: 0.0}
    mode: ClassVar[str] = "avoid"
    vehicles: ClassVar = {"pursuer": (0, 1), "evader": (3, 4)}

    @property
    def domain(self) -> Box:
        e, pi = self.extent, math.pi
        return Box((-e, -e, -pi, -e, -e, -pi), (e, e, pi, e, e, pi))

    def drift(self, x, xp):
        return (self.v_p * xp.cos(x[2]), self.v_p * xp.sin(x[2]), 0.0,
                self.v_e * xp.cos(x[5]), self.v_e * xp.sin(x[5]), 0.0)

    def control_matrix(self, x, xp):
        return ((0.0,), (0.0,), (0.0,), (0.0,), (0.0,), (1.0,))

    def disturbance_matrix(self, x, xp):
        return ((0.0,), (0.0,), (1.0,), (0.0,), (0.0,), (0.0,))

    def target(self, x, xp):
        return xp.sqrt((x[0] - x[3]) ** 2 + (x[1] - x[4]) ** 2) - self.beta

    def target_rate_bound(self) -> float:
        """``v_e + v_p``: each vehicle moves the distance between them by at most its speed
        (an Euler step too: a straight segment of each)."""
        return self.v_e + self.v_p

    # -- the exact reduction to Air3D --------------------------------------------------
    def relative_state(self, x, xp):
        """The pursuer's position and heading in the evader's frame (Air3D's state).

        Heading differences are wrapped to ``[-pi, pi)``, Air3D's periodic axis.
        """
        dx, dy = x[0] - x[3], x[1] - x[4]
        c, s = xp.cos(x[5]), xp.sin(x[5])
        heading = (x[2] - x[5] + math.pi) % (2 * math.pi) - math.pi
        return (c * dx + s * dy, -s * dx + c * dy, heading)

    def relative_system(self, extent: float | None = None) -> Air3D:
        """The Air3D game this one reduces to; ``extent`` bounds its relative positions.

        Default: ``2 * sqrt(2) * extent``, the largest relative coordinate two vehicles in
        this domain can have after the rotation into the evader's frame, so the reduced
        value is never extrapolated.
        """
        reach = 2.0 * math.sqrt(2.0) * self.extent if extent is None else extent
        return Air3D(v_e=self.v_e, v_p=self.v_p, omega_max=self.omega_max, beta=self.beta,
                     extent=reach, horizon=self.horizon)

    def projections(self) -> dict:
        """The exact reductions of this game: ``air3d`` (the evader's frame)."""
        from reachbench.core.projection import Projection

        return {"air3d": Projection(
            "air3d", self.relative_system(), self.relative_state,
            "the pursuer's position and heading in the evader's frame (rotate and translate)")}
