"""One car of the narrow passage alone (DeepReach Sec. V-D): a 5-D reach-avoid problem.

The road, the car's dynamics and its state limits are those of
:class:`~reachbench.core.systems.narrow_passage.PassageScene`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems.base import Box, param
from reachbench.core.systems.narrow_passage import GOALS, PassageScene


@dataclass(frozen=True)
class Car5D(PassageScene):
    """One car of the narrow passage alone: reach its goal, avoid the curbs and the
    stranded car (a BRAT). The single-car bound of the 10-D problem solves it twice."""

    name: ClassVar[str] = "car5d"
    description: ClassVar[str] = "one bicycle car of the narrow passage, 5-D reach-avoid (BRAT), state limits"
    axis_names: ClassVar[tuple[str, ...]] = ("x", "y", "theta", "v", "phi")
    periodic_axes: ClassVar[tuple[int, ...]] = (2,)
    #: Position free; heading along the lane, cruising, wheels straight.
    plot_slice: ClassVar = {2: 0.0, 3: 4.0, 4: 0.0}
    #: Measured (2 threads, float32 WENO5, T = 4): 1.6 M nodes, 484 steps, 26 MB;
    #: 566 s wall on a machine loaded 10 deep, 304 s CPU (so at most ~2.5 min on 2 idle
    #: cores; the issue's calibration without the masking: 48 s), its coarser check
    #: (21x10x14x11x8) 163 s wall, 66 s CPU.
    #: Error bar at tau = 4 (Richardson, the run's estimator): band RMS 0.39, band
    #: max 5.0 (median fine-coarse difference on the band 0.02), sign uncertain on
    #: 12.9 % of the domain; feasible 30.1 %. Finer grids cost ~h^-6 (nodes and steps).
    reference_grid_shape: ClassVar[tuple[int, ...] | None] = (31, 15, 21, 15, 11)

    side: int = param(1, "which car: 1 (lower lane, drives east) or 2 (upper lane, drives west)")
    goal_x: float = param(6.0, "goal centre x [m] (car 1: 6, car 2: -6)")
    goal_y: float = param(-1.4, "goal centre y [m] (car 1: -1.4, car 2: 1.4)")

    @classmethod
    def for_car(cls, car: int, scene: PassageScene | None = None) -> "Car5D":
        """Car ``car`` (1 or 2) of DeepReach's scenario, with ``scene``'s road and limits."""
        shared = {} if scene is None else {k: getattr(scene, k) for k in _SCENE_FIELDS}
        gx, gy = GOALS[car]
        return cls(side=car, goal_x=gx, goal_y=gy, **shared)

    @property
    def domain(self) -> Box:
        return Box(*self.car_box())

    @property
    def control_box(self) -> Box:
        return Box((self.a_min, -self.psi_max), (self.a_max, self.psi_max))

    @property
    def disturbance_box(self) -> Box:
        return Box((), ())

    def control_bounds(self, x, xp):
        return self.car_control_bounds(x, xp)

    def drift(self, x, xp):
        return self.car_drift(x, xp)

    def control_matrix(self, x, xp):
        return ((0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (1.0, 0.0), (0.0, 1.0))

    def disturbance_matrix(self, x, xp):
        return ((),) * 5

    def target(self, x, xp):
        return self.goal_distance(x, (self.goal_x, self.goal_y), xp)

    def obstacle(self, x, xp):
        curb_lo, curb_hi, stranded = self.road_clearances(x, xp)
        return -xp.minimum(xp.minimum(curb_lo, curb_hi), stranded)

    def nominal_control(self, x, xp):
        """Lane keeping towards the goal at 4 m/s (:meth:`PassageScene.lane_keeping`)."""
        direction = 1.0 if self.side == 1 else -1.0
        return self.lane_keeping(x, self.goal_y, direction, 4.0, xp)

    def validate(self) -> None:
        super().validate()
        if self.side not in (1, 2):
            raise ValueError(f"side={self.side!r} must be 1 or 2")


_SCENE_FIELDS = ("length", "a_min", "a_max", "psi_max", "v_min", "v_max", "phi_max", "curb",
                 "stranded_x", "stranded_y", "x_extent", "y_extent", "horizon")
