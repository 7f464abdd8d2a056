"""What every Dubins pursuit-evasion game of the paper shares: speeds, turn rates, radius.

Air3D (relative coordinates), the 6-D joint game and its successors take the same
parameters, input boxes (the evader's turn rate is the control, the pursuer's the
disturbance) and checks; they differ only in their states.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems.base import Box, ControlAffineSystem, param


@dataclass(frozen=True)
class DubinsGame(ControlAffineSystem):
    """Parameters and turn-rate boxes of a pursuit-evasion game between Dubins vehicles."""

    extent_parameter: ClassVar[str] = "extent"

    v_e: float = param(0.75, "evader speed [m/s]")
    v_p: float = param(0.75, "pursuer speed [m/s]")
    omega_max: float = param(3.0, "turn-rate bound of both vehicles [rad/s]")
    beta: float = param(0.25, "collision radius [m]")
    extent: float = param(1.0, "half-width of the position domain [m]")
    horizon: float = param(1.0, "time horizon T [s]")

    @property
    def control_box(self) -> Box:
        return Box((-self.omega_max,), (self.omega_max,))

    @property
    def disturbance_box(self) -> Box:
        return Box((-self.omega_max,), (self.omega_max,))

    def validate(self) -> None:
        super().validate()
        for name in ("v_e", "v_p", "omega_max", "beta", "extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
