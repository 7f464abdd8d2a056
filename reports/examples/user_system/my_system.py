"""An example of a system defined outside reachbench: a double integrator keeping off a wall.

Run it, check it and list it like a built-in system (the README, "Your own system")::

    reachbench check-system reports/examples/user_system/my_system.py:DoubleIntegrator
    reachbench run reports/examples/user_system/my_system.py:DoubleIntegrator \\
        --solvers grid --grid 101 --set u_max=0.8

The state is a position ``p`` and a velocity ``v``; the control is an acceleration
``|u| <= u_max``, the disturbance a force ``|d| <= d_max`` on the same axis::

    p' = v,        v' = u + d.

The unsafe set (the *target* of an avoid problem) is the slab ``|p| <= half_width``
around a wall at the origin: ``l(x) = |p| - half_width`` is negative inside it. The
control maximises the Hamiltonian (it avoids), the disturbance minimises it. The BRT
holds every state that the disturbance can push into the wall within the horizon, whatever
the control does: states moving towards the wall too fast to brake.

What a system needs (:class:`reachbench.core.systems.AbstractSystem`):

* a frozen dataclass whose fields (``param(default, help)``) are its parameters
  (``--set NAME=VALUE`` sets them; ``horizon`` is one of them);
* ``name``, ``axis_names``, ``mode`` (a class attribute or a field) and the boxes
  ``domain``, ``control_box``, ``disturbance_box``;
* ``target(x, xp)``, written once for numpy and torch: ``x`` is a tuple of
  components (arrays or tensors of any broadcastable shape) and ``xp`` is ``numpy``
  or ``torch``;
* for control-affine dynamics (subclass :class:`ControlAffineSystem`):
  ``drift``, ``control_matrix`` and ``disturbance_matrix``, one row per state axis,
  with a plain ``0.0`` for an entry that is always zero. The Hamiltonian, optimal
  inputs and dissipation bounds follow from them. A player whose inputs lie in a disc
  or ball (a thrust vector) returns ``Ball(centre, radius)`` from ``control_set`` (or
  ``disturbance_set``) and that ball's bounding box, ``self.control_set.box``, from
  ``control_box``.

The cache key of a run includes this file's contents: editing it recomputes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems import Box, ControlAffineSystem, param


@dataclass(frozen=True)
class DoubleIntegrator(ControlAffineSystem):
    """A cart on a rail that must stay out of the slab ``|p| <= half_width``."""

    name: ClassVar[str] = "double_integrator_wall"
    description: ClassVar[str] = "double integrator keeping off a wall, 2-D, avoid (example)"
    axis_names: ClassVar[tuple[str, ...]] = ("p", "v")
    mode: ClassVar[str] = "avoid"
    #: Rollouts that leave the domain are judged on a solve over a box this parameter
    #: widens (``--rollout-box``): fast states leave [-extent, extent]^2 within T.
    extent_parameter: ClassVar[str] = "extent"
    #: ``l = |p| - half_width`` changes at most as fast as ``p``: 1-Lipschitz.
    target_lipschitz: ClassVar[float] = 1.0

    u_max: float = param(1.0, "acceleration bound of the control [m/s^2]")
    d_max: float = param(0.3, "force bound of the disturbance [m/s^2]")
    half_width: float = param(0.25, "half-width of the wall [m]")
    extent: float = param(2.0, "half-width of the domain on both axes")
    horizon: float = param(1.0, "time horizon T [s]")

    @property
    def domain(self) -> Box:
        return Box((-self.extent, -self.extent), (self.extent, self.extent))

    @property
    def control_box(self) -> Box:
        return Box((-self.u_max,), (self.u_max,))

    @property
    def disturbance_box(self) -> Box:
        return Box((-self.d_max,), (self.d_max,))

    def drift(self, x, xp):
        return (x[1], 0.0)

    def control_matrix(self, x, xp):
        return ((0.0,), (1.0,))

    def disturbance_matrix(self, x, xp):
        return ((0.0,), (1.0,))

    def target(self, x, xp):
        return xp.abs(x[0]) - self.half_width

    def validate(self) -> None:
        super().validate()  # finite numbers, mode, horizon
        for name in ("u_max", "d_max", "half_width", "extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
        if self.half_width >= self.extent:
            raise ValueError(f"half_width={self.half_width!r} must be below extent={self.extent!r}")
