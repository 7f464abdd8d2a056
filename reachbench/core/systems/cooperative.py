"""Two cooperating Dubins vehicles in the first one's frame: a 3-D avoid problem.

The evader-evader pair of the three-vehicle game (DeepReach Sec. V-C): the same
relative dynamics as Air3D, but the partner's turn rate is a *control* too. Both
vehicles try to stay apart; nothing plays against them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems.air3d import Air3D
from reachbench.core.systems.base import Box, param


@dataclass(frozen=True)
class Cooperative3D(Air3D):
    """State (x1, x2, x3): the partner's position and heading in the first vehicle's frame.

    Controls ``(omega_1, omega_2)``, the turn rates of the frame vehicle and of its
    partner, both maximise (avoid); there is no disturbance. The target is the
    collision disk ``||(x1, x2)|| <= beta``.

    Why a system of its own and not an option of :class:`Air3D`: the relative
    kinematics, the target, the domain and the rate bound are Air3D's (so they are
    inherited, defined once), but the input boxes differ in *dimension* (two controls,
    no disturbance). An option would make every input box and matrix of Air3D branch
    on it, and Air3D's cache keys and CLI listing would carry a switch that only the
    9-D game uses; a subclass changes exactly the two matrices and boxes that differ.
    ``v_p`` is the partner's speed here (the second evader's, ``v_e`` of the 9-D game).

    Its BRT lies inside Air3D's with the same speeds: a cooperating partner is easier
    to avoid than a pursuer (every pursuer strategy is one the partner could play).
    """

    name: ClassVar[str] = "cooperative3d"
    description: ClassVar[str] = ("two cooperating Dubins vehicles in the first one's frame, "
                                  "3-D, avoid (the evader-evader pair of the 9-D game)")

    v_p: float = param(0.75, "partner speed (the second evader) [m/s]")

    @property
    def control_box(self) -> Box:
        return Box((-self.omega_max, -self.omega_max), (self.omega_max, self.omega_max))

    @property
    def disturbance_box(self) -> Box:
        return Box((), ())

    def control_matrix(self, x, xp):
        # the frame vehicle's turn rate rotates the relative position and the heading
        # difference (Air3D's column); the partner's turns only its own heading
        return ((x[1], 0.0), (-x[0], 0.0), (-1.0, 1.0))

    def disturbance_matrix(self, x, xp):
        return ((), (), ())

    def swapped_state(self, x, xp):
        """The frame vehicle seen from its partner: ``(-R(-x3) (x1, x2), -x3)``.

        The game is the same from either vehicle when both have the same speed
        (``v_e == v_p``), so then ``V(x) = V(swapped_state(x))``: what permuting the
        two evaders of the 9-D game does to this pair.
        """
        c, s = xp.cos(x[2]), xp.sin(x[2])
        heading = (-x[2] + math.pi) % (2 * math.pi) - math.pi
        return (-(c * x[0] + s * x[1]), -(-s * x[0] + c * x[1]), heading)
