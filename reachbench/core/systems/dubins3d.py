"""One Dubins car and a disc at the origin: the verification papers' 3-D case study.

The car drives at a fixed speed and steers with a bounded turn rate; nothing plays
against it. ``set_mode`` (DeepReach's option of the same name) says whether it wants
to keep out of the disc (``avoid``: the control maximises) or get into it (``reach``:
the control minimises), so one definition serves both published models
(``dubins3dexpertavoidtube`` and ``dubins3dexpertreachtube``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems.base import Box, ControlAffineSystem, param


@dataclass(frozen=True)
class Dubins3D(ControlAffineSystem):
    """State (x, y, theta): position and heading; control the turn rate.

    ``x' = v cos(theta)``, ``y' = v sin(theta)``, ``theta' = u`` with ``|u| <= omega_max``;
    the target is the disc ``||(x, y)|| <= goal_r``.
    """

    name: ClassVar[str] = "dubins3d"
    description: ClassVar[str] = ("one Dubins car and a disc at the origin, 3-D, avoid or reach "
                                  "(set_mode; the verification papers' Dubins3D)")
    axis_names: ClassVar[tuple[str, ...]] = ("x", "y", "theta")
    periodic_axes: ClassVar[tuple[int, ...]] = (2,)
    plot_slice: ClassVar = {2: 0.0}
    extent_parameter: ClassVar[str] = "extent"
    #: ``l`` is the distance to the disc: 1-Lipschitz.
    target_lipschitz: ClassVar[float] = 1.0

    velocity: float = param(0.6, "speed of the car [m/s]")
    omega_max: float = param(1.1, "turn-rate bound [rad/s]")
    goal_r: float = param(0.25, "radius of the target disc at the origin [m]")
    set_mode: str = param("avoid", "avoid (keep out of the disc: the control maximises) "
                                   "or reach (get into it: the control minimises)")
    extent: float = param(1.0, "half-width of the position domain [m]")
    horizon: float = param(1.0, "time horizon T [s]")

    @property
    def mode(self) -> str:  # type: ignore[override]
        """The players' roles follow the parameter: base.py reads ``mode`` per instance."""
        return self.set_mode

    @property
    def domain(self) -> Box:
        e = self.extent
        return Box((-e, -e, -math.pi), (e, e, math.pi))

    @property
    def control_box(self) -> Box:
        return Box((-self.omega_max,), (self.omega_max,))

    @property
    def disturbance_box(self) -> Box:
        return Box((), ())

    def drift(self, x, xp):
        return (self.velocity * xp.cos(x[2]), self.velocity * xp.sin(x[2]), 0.0)

    def control_matrix(self, x, xp):
        return ((0.0,), (0.0,), (1.0,))

    def disturbance_matrix(self, x, xp):
        return ((), (), ())

    def target(self, x, xp):
        return xp.sqrt(x[0] ** 2 + x[1] ** 2) - self.goal_r

    def target_rate_bound(self) -> float:
        """``velocity``: only the position enters ``l``, and it moves at that speed (an
        Euler step moves it by ``h * velocity``); the turn rate does not change ``l``."""
        return self.velocity

    def validate(self) -> None:
        if self.set_mode not in ("avoid", "reach"):
            raise ValueError(f"set_mode={self.set_mode!r} is not one of ('avoid', 'reach')")
        super().validate()
        for name in ("velocity", "omega_max", "goal_r", "extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
