"""The narrow passage of DeepReach Sec. V-D: the road and the bicycle cars.

One car alone is :mod:`~reachbench.core.systems.car5d`, the pair
:mod:`~reachbench.core.systems.narrowpassage10d`.

The scene (``../shared/reference/systems.md``): a two-lane road between curbs at
``y = +-curb``, a car stranded at ``(0, -1.8)`` in the lower lane; car 1 drives
east in the lower lane towards ``(6, -1.4)``, car 2 west in the upper lane towards
``(-6, 1.4)``. Each car is a kinematic bicycle ``[x, y, theta, v, phi]``:
``x' = v cos theta``, ``y' = v sin theta``, ``theta' = v tan(phi) / L``, ``v' = a``,
``phi' = psi``, controls ``(a, psi)`` in ``[a_min, a_max] x [-psi_max, psi_max]``.

Distances are DeepReach's: a goal is reached at ``|p - goal| <= L``; a car touches a
curb at ``|y| >= curb - L/2``, another car at a centre distance ``<= L``. The target
is ``l = |p - goal| - L`` and the obstacle the paper's ``g = -min(distances)``
(positive inside), so both are 1-Lipschitz in the positions.

**State limits** ``v in [v_min, v_max]``, ``phi in [-phi_max, phi_max]`` are input
bounds that depend on the state (:func:`~reachbench.core.systems.input_bounds.rate_limited`):
at a limit the acceleration or steering rate that would push further is not
available, so the continuous-time dynamics never leave the limits. The domain is
the box of the limits: no trajectory leaves it through the ``v`` or ``phi`` faces,
and a grid node on a face has its inputs masked. (A forward-Euler rollout can
step past a limit by ``a_max dt`` or ``psi_max dt``, 0.005 m/s and 0.024 rad at the
rollouts' ``dt = 0.0025``; there the input stays masked and the state is held or
pushed back. DeepReach samples ``v in [-1, 7]``, ``phi in +-0.3 pi``: states
beyond the limits, which the limits exclude.)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

from reachbench.core.systems.base import ControlAffineSystem, param
from reachbench.core.systems.input_bounds import rate_limited

#: Lane centres: car 1's lower lane and car 2's upper one (the goals' ``y``).
LANE_Y = {1: -1.4, 2: 1.4}
#: The goals of DeepReach's scenario, by car.
GOALS = {1: (6.0, -1.4), 2: (-6.0, 1.4)}


@dataclass(frozen=True)
class PassageScene(ControlAffineSystem):
    """Parameters of the road and of each car, and the per-car formulas.

    A system of this scene stacks ``n_cars`` bicycles (5 axes and 2 controls each);
    it has no disturbance.
    """

    n_cars: ClassVar[int] = 1
    mode: ClassVar[str] = "reach"
    #: ``l`` is a distance minus a constant, through a max for several cars: 1-Lipschitz.
    target_lipschitz: ClassVar[float] = 1.0

    length: float = param(2.0, "car length L: wheelbase, goal radius and collision distance [m]")
    a_min: float = param(-4.0, "least acceleration [m/s^2]")
    a_max: float = param(2.0, "largest acceleration [m/s^2]")
    psi_max: float = param(3.0 * math.pi, "steering-rate bound [rad/s]")
    v_min: float = param(0.001, "speed limit below [m/s] (masks a < 0 there)")
    v_max: float = param(6.5, "speed limit above [m/s] (masks a > 0 there)")
    phi_max: float = param(0.3 * math.pi - 0.001, "steering-angle limit [rad] (masks psi beyond it)")
    curb: float = param(2.8, "curbs at y = +-curb [m]")
    stranded_x: float = param(0.0, "stranded car, x [m]")
    stranded_y: float = param(-1.8, "stranded car, y [m]")
    x_extent: float = param(8.0, "domain half-width along x [m]")
    y_extent: float = param(3.8, "domain half-width along y [m]")
    horizon: float = param(4.0, "time horizon T [s]")

    # -- one car's pieces (c: its five components) ---------------------------------
    def car_box(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """``(lo, hi)`` of one car's five axes."""
        return ((-self.x_extent, -self.y_extent, -math.pi, self.v_min, -self.phi_max),
                (self.x_extent, self.y_extent, math.pi, self.v_max, self.phi_max))

    def car_drift(self, c, xp) -> tuple:
        return (c[3] * xp.cos(c[2]), c[3] * xp.sin(c[2]), c[3] * xp.tan(c[4]) / self.length, 0.0, 0.0)

    def car_control_bounds(self, c, xp) -> tuple[tuple, tuple]:
        """``((a_lo, psi_lo), (a_hi, psi_hi))`` at the car's state: masked at the limits."""
        a_lo, a_hi = rate_limited(c[3], self.v_min, self.v_max, self.a_min, self.a_max, xp)
        p_lo, p_hi = rate_limited(c[4], -self.phi_max, self.phi_max, -self.psi_max, self.psi_max, xp)
        return (a_lo, p_lo), (a_hi, p_hi)

    def goal_distance(self, c, goal: tuple[float, float], xp) -> Any:
        return xp.sqrt((c[0] - goal[0]) ** 2 + (c[1] - goal[1]) ** 2) - self.length

    def road_clearances(self, c, xp) -> list:
        """Signed clearances of one car to both curbs and the stranded car (< 0: touching)."""
        half = 0.5 * self.length
        stranded = xp.sqrt((c[0] - self.stranded_x) ** 2 + (c[1] - self.stranded_y) ** 2) - self.length
        return [c[1] + self.curb - half, self.curb - c[1] - half, stranded]

    def reference_y(self, x, lane_y: float, xp) -> tuple[Any, Any]:
        """``(y_ref, dy_ref/dx)`` at ``x``: the lane centre, nudged round the stranded car
        where it blocks the lane (a bump 4 m wide that clears it by ``L + 0.4``)."""
        if abs(lane_y - self.stranded_y) >= self.length:
            return lane_y + 0 * x, 0 * x
        amp = self.stranded_y + self.length + 0.4 - lane_y
        z = (x - self.stranded_x) / 4.0
        bump = amp * xp.exp(-z * z)
        return lane_y + bump, -2.0 * z / 4.0 * bump

    def lane_keeping(self, c, lane_y: float, direction: float, cruise: float, xp) -> tuple:
        """A nominal ``(a, psi)``: follow :meth:`reference_y` of the lane at ``lane_y``
        heading ``direction`` (+1 east, -1 west) at speed ``cruise``, within the bounds
        at the state.

        Proportional feedback on the speed, and on a steering angle that turns the
        heading onto the path and the car back onto it. Why this one: the paper's
        nominal cars follow their lanes (car 1 nudging round the stranded car) with no
        regard for each other, which is what the filter is for.
        """
        # the path 2 m ahead: steering lags, and the nudge comes up quickly at speed
        y_ref, slope = self.reference_y(c[0] + 2.0 * direction, lane_y, xp)
        path_heading = xp.arctan2(direction * slope, direction + 0 * slope)
        err = (c[2] - path_heading + math.pi) % (2 * math.pi) - math.pi
        lateral = direction * (c[1] - y_ref)  # > 0: left of the path, seen driving
        phi_ref = _clip(-1.5 * err - 0.5 * lateral, -self.phi_max, self.phi_max, xp)
        a = 1.0 * (cruise - c[3])
        psi = 5.0 * (phi_ref - c[4])
        (a_lo, p_lo), (a_hi, p_hi) = self.car_control_bounds(c, xp)
        return _clip(a, a_lo, a_hi, xp), _clip(psi, p_lo, p_hi, xp)

    def validate(self) -> None:
        super().validate()
        for name in ("length", "a_max", "psi_max", "v_max", "phi_max", "curb", "x_extent", "y_extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
        if not self.a_min < 0:
            raise ValueError(f"a_min={self.a_min!r} must be negative (the car must be able to brake)")
        if not self.v_min < self.v_max:
            raise ValueError(f"v_min={self.v_min!r} must be below v_max={self.v_max!r}")
        if not self.phi_max < 0.45 * math.pi:
            raise ValueError(f"phi_max={self.phi_max!r} must be below 0.45 pi (tan(phi) grows without bound)")
        if not self.curb > 0.5 * self.length:
            raise ValueError(f"curb={self.curb!r} leaves no road for cars of length {self.length}")


def _clip(v, lo, hi, xp):
    """``min(max(v, lo), hi)`` for arrays or tensors against arrays, tensors or floats."""
    return xp.minimum(xp.maximum(v, lo + 0 * v), hi + 0 * v)
