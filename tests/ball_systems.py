"""Ball (disc) input systems written as a user's file, shared by the tests.

``SOURCE`` is the text of such a file (``reachbench run FILE.py:Rocket`` loads it): a
6-D planar ``Rocket`` whose thrust lies in a disc of radius 250, wrong variants of it,
and ``x' = u`` with ``u`` in a disc (``DiscReach``, ``DiscEvade``). ``write_source``
writes it. Importable from every test folder (``tests/`` is on the path: its conftest).
"""

from pathlib import Path
import textwrap

SOURCE = '''
import math
from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems import Ball, Box, ControlAffineSystem, param


@dataclass(frozen=True)
class Rocket(ControlAffineSystem):
    """Planar rocket: thrust (along, across the body) in a disc, a gust on vx."""
    name: ClassVar[str] = "rocket"
    axis_names: ClassVar[tuple] = ("x", "y", "vx", "vy", "theta", "omega")
    periodic_axes: ClassVar[tuple] = (4,)
    mode: ClassVar[str] = "reach"
    thrust: float = param(250.0, "thrust disc radius [m/s^2]")
    gust: float = param(5.0, "gust bound on vx [m/s^2]")
    arm: float = param(0.3, "torque per unit lateral thrust [1/m]")
    gravity: float = param(9.81, "gravity [m/s^2]")
    horizon: float = param(1.0, "time horizon [s]")

    @property
    def domain(self):
        return Box((-150, 0, -200, -200, -math.pi, -10), (150, 200, 200, 200, math.pi, 10))

    @property
    def control_set(self):
        return Ball((0.0, 0.0), self.thrust)

    @property
    def control_box(self):
        return self.control_set.box

    @property
    def disturbance_box(self):
        return Box((-self.gust,), (self.gust,))

    def drift(self, x, xp):
        return (x[2], x[3], 0.0, -self.gravity, x[5], 0.0)

    def control_matrix(self, x, xp):
        c, s = xp.cos(x[4]), xp.sin(x[4])
        return ((0.0, 0.0), (0.0, 0.0), (c, -s), (s, c), (0.0, 0.0), (0.0, self.arm))

    def disturbance_matrix(self, x, xp):
        return ((0.0,), (0.0,), (1.0,), (0.0,), (0.0,), (0.0,))

    def target(self, x, xp):
        return xp.maximum(xp.abs(x[0]) - 20.0, x[1] - 20.0)


@dataclass(frozen=True)
class BoxCornerRocket(Rocket):
    """Wrong: plays the corner of the disc's bounding box."""
    name: ClassVar[str] = "box_corner_rocket"

    def optimal_control(self, x, p, xp):
        sw = self._switching(self.control_matrix(x, xp), p, 2)
        return tuple(-self.thrust * xp.sign(s) for s in sw)


@dataclass(frozen=True)
class BackwardsRocket(Rocket):
    """Wrong but consistent (H = p . f(u*)): the control maximises although mode is reach."""
    name: ClassVar[str] = "backwards_rocket"

    @property
    def control_sign(self):
        return 1.0


@dataclass(frozen=True)
class BoxOnlyRocket(Rocket):
    """What a rocket file had to be before balls: a box set, the disc's H by hand."""
    name: ClassVar[str] = "box_only_rocket"

    @property
    def control_set(self):
        return self.control_box

    @property
    def control_box(self):
        return Box((-self.thrust,) * 2, (self.thrust,) * 2)

    def hamiltonian(self, x, p, xp):
        return Rocket(**self.parameters()).hamiltonian(x, p, xp)

    def optimal_control(self, x, p, xp):
        return Rocket(**self.parameters()).optimal_control(x, p, xp)


@dataclass(frozen=True)
class DiscReach(ControlAffineSystem):
    """x' = u, |u| <= speed: reach the disc |x| <= radius; BRT |x| <= radius + speed T.

    ``V(x, tau) = max(|x| - speed tau, 0) - radius``."""
    name: ClassVar[str] = "disc_reach"
    axis_names: ClassVar[tuple] = ("x", "y")
    mode: ClassVar[str] = "reach"
    speed: float = param(1.0, "disc radius of the control")
    radius: float = param(0.5, "target radius")
    horizon: float = param(0.5, "time horizon")

    @property
    def domain(self):
        return Box((-2.0, -2.0), (2.0, 2.0))

    @property
    def control_set(self):
        return Ball((0.0, 0.0), self.speed)

    @property
    def control_box(self):
        return self.control_set.box

    @property
    def disturbance_box(self):
        return Box((), ())

    def drift(self, x, xp):
        return (0.0, 0.0)

    def control_matrix(self, x, xp):
        return ((1.0, 0.0), (0.0, 1.0))

    def disturbance_matrix(self, x, xp):
        return ((), ())

    def target(self, x, xp):
        return xp.sqrt(x[0] ** 2 + x[1] ** 2) - self.radius

    def exact_value(self, x, tau, problem, xp):
        # min of l over the disc of radius speed * tau about x (Hopf-Lax)
        return xp.maximum(xp.sqrt(x[0] ** 2 + x[1] ** 2) - self.speed * tau, 0.0) - self.radius


@dataclass(frozen=True)
class DiscEvade(DiscReach):
    """A disturbance ball off centre through a sheared matrix (avoid: it minimises)."""
    name: ClassVar[str] = "disc_evade"
    mode: ClassVar[str] = "avoid"
    exact_value = ControlAffineSystem.exact_value  # DiscReach's closed form is not this one's

    @property
    def control_set(self):
        return Box((), ())

    @property
    def control_box(self):
        return Box((), ())

    @property
    def disturbance_set(self):
        return Ball((0.2, -0.1), self.speed)

    @property
    def disturbance_box(self):
        return self.disturbance_set.box

    def control_matrix(self, x, xp):
        return ((), ())

    def disturbance_matrix(self, x, xp):
        return ((1.0, 0.0), (0.5, 1.0))
'''


def write_source(folder: Path, name: str = "ball_systems.py") -> Path:
    """``SOURCE`` written to ``folder / name``; returns the path."""
    path = Path(folder) / name
    path.write_text(textwrap.dedent(SOURCE))
    return path
