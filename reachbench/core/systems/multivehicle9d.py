"""Three cooperating Dubins cars: the verification papers' 9-D multi-vehicle collision problem.

DeepReach's ``MultiVehicleCollision``: every car steers (all three turn rates are
controls, nothing plays against them) to keep every pair apart. The state is in
DeepReach's order -- the three positions first, then the three headings -- so a
published model reads it as trained. No grid solves the joint problem, but each pair
is :class:`~reachbench.core.systems.cooperative.Cooperative3D` in relative coordinates,
and a pair that cannot stay apart even steering together collides whatever the third
car does: the union of the three pairwise BRTs is an inner bound (:meth:`bounds`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from reachbench.core.systems.base import Box, ControlAffineSystem, param
from reachbench.core.systems.collision9d import FrameProjection, frame_state
from reachbench.core.systems.cooperative import Cooperative3D

#: Car i's (x, y, heading) axes in the joint state (DeepReach's order).
CARS = ((0, 1, 6), (2, 3, 7), (4, 5, 8))

#: Joint state -> the contiguous (x, y, heading) per car layout that
#: :func:`~reachbench.core.systems.collision9d.frame_state` reads (offsets 0, 3, 6).
_TO_BLOCKS = tuple(axis for car in CARS for axis in car)
_FROM_BLOCKS = tuple(int(i) for i in np.argsort(_TO_BLOCKS))


def _blocks(x):
    return tuple(x[axis] for axis in _TO_BLOCKS)


@dataclass(frozen=True)
class PairProjection(FrameProjection):
    """Car ``other`` in car ``viewer``'s frame, for this system's state order.

    The map and its closed-form Jacobian are :class:`FrameProjection`'s, applied to the
    state reordered into per-car blocks; the Jacobian's columns are reordered back.
    """

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        return super().jacobian(x[:, list(_TO_BLOCKS)])[:, :, list(_FROM_BLOCKS)]


@dataclass(frozen=True)
class MultiVehicle9D(ControlAffineSystem):
    """State ``(x1, y1, x2, y2, x3, y3, th1, th2, th3)``; controls the three turn rates.

    Each car drives at ``velocity`` with ``|u_i| <= omega_max``; the target is the
    smallest of the three pairwise distances minus ``collision_r``; avoid.
    """

    name: ClassVar[str] = "multivehicle9d"
    description: ClassVar[str] = ("three cooperating Dubins cars, 9-D, avoid (the verification "
                                  "papers' MultiVehicleCollision, DeepReach's state order)")
    axis_names: ClassVar[tuple[str, ...]] = ("x1", "y1", "x2", "y2", "x3", "y3",
                                             "th1", "th2", "th3")
    periodic_axes: ClassVar[tuple[int, ...]] = (6, 7, 8)
    #: Cars 1 and 2 as in the verification code's slice figures, car 3's position free.
    plot_slice: ClassVar = {0: -0.4, 1: 0.0, 2: 0.4, 3: 0.0, 6: 0.0, 7: math.pi, 8: math.pi / 2}
    vehicles: ClassVar = {"car 1": (0, 1), "car 2": (2, 3), "car 3": (4, 5)}
    extent_parameter: ClassVar[str] = "extent"
    mode: ClassVar[str] = "avoid"

    velocity: float = param(0.6, "speed of every car [m/s]")
    omega_max: float = param(1.1, "turn-rate bound of every car [rad/s]")
    collision_r: float = param(0.25, "collision distance between two cars [m]")
    extent: float = param(1.0, "half-width of the position domain [m]")
    horizon: float = param(1.0, "time horizon T [s]")

    @property
    def domain(self) -> Box:
        e, pi = self.extent, math.pi
        return Box((-e,) * 6 + (-pi,) * 3, (e,) * 6 + (pi,) * 3)

    @property
    def control_box(self) -> Box:
        w = self.omega_max
        return Box((-w,) * 3, (w,) * 3)

    @property
    def disturbance_box(self) -> Box:
        return Box((), ())

    def drift(self, x, xp):
        v = self.velocity
        out = [0.0] * 9
        for px, py, th in CARS:
            out[px], out[py] = v * xp.cos(x[th]), v * xp.sin(x[th])
        return tuple(out)

    def control_matrix(self, x, xp):
        rows = [(0.0, 0.0, 0.0)] * 9
        for i, (_, _, th) in enumerate(CARS):
            rows[th] = tuple(1.0 if j == i else 0.0 for j in range(3))
        return tuple(rows)

    def disturbance_matrix(self, x, xp):
        return ((),) * 9

    def pair_distances(self, x, xp):
        """``(|p1 - p2|, |p1 - p3|, |p2 - p3|)``."""
        def dist(a, b):
            return xp.sqrt((x[a[0]] - x[b[0]]) ** 2 + (x[a[1]] - x[b[1]]) ** 2)

        c1, c2, c3 = CARS
        return dist(c1, c2), dist(c1, c3), dist(c2, c3)

    def target(self, x, xp):
        d12, d13, d23 = self.pair_distances(x, xp)
        return xp.minimum(xp.minimum(d12, d13), d23) - self.collision_r

    def target_rate_bound(self) -> float:
        """``2 * velocity``: a pairwise distance falls at most at the sum of its cars'
        speeds (an Euler step too: a straight segment of each); a minimum no faster."""
        return 2.0 * self.velocity

    def target_fall_bound(self, x, time_left: float, xp):
        """How much ``l`` can still fall at each state (``(N,)``) in ``time_left``, pair by
        pair: the least over the pairs of ``d_ij - r - C(g_ij)`` subtracted from ``l``.

        Two cars ``v`` apart in heading by ``g`` (on the circle) move apart or together at
        most ``2 v sin(g / 2)``, and ``g`` grows by at most ``2 omega`` per second; so a
        pair closes by at most ``C(g) = int_0^t 2 v sin(min(pi, g + 2 omega s) / 2) ds``
        over the time ``t`` left. An Euler step moves each car straight, by
        ``2 v h sin(g_k / 2)`` relative to the other with ``g_k <= g + 2 omega k h``: the
        left sum of an increasing integrand, below the integral. The rule "every pair
        farther apart than it can close in the time left" with the heading gap; never more
        than ``target_rate_bound() * time_left``.
        """
        v, w, t = self.velocity, self.omega_max, float(time_left)
        fall = None
        for a, b in ((0, 1), (0, 2), (1, 2)):
            (ax, ay, ath), (bx, by, bth) = CARS[a], CARS[b]
            d = xp.sqrt((x[ax] - x[bx]) ** 2 + (x[ay] - x[by]) ** 2)
            gap = xp.abs(xp.remainder(x[ath] - x[bth] + math.pi, 2 * math.pi) - math.pi)
            turn = xp.minimum(xp.clip((math.pi - gap) / (2 * w), 0.0, None), t)  # to pi
            close = (2 * v / w) * (xp.cos(gap / 2) - xp.cos((gap + 2 * w * turn) / 2)) \
                + 2 * v * (t - turn)
            # l falls by at most l - (d - r - close) through this pair
            margin = d - self.collision_r - close
            fall = margin if fall is None else xp.minimum(fall, margin)
        return self.target(x, xp) - fall

    def recentre(self, x: np.ndarray) -> np.ndarray:
        """The same situation with all three cars moved together so that the midpoint
        of their positions' bounding box is the origin (``(N, 9)`` states).

        Moving every car by the same vector changes neither the dynamics nor the
        target, so the value is the same there (see
        :func:`reachbench.evaluation.rollouts.recentring.recentred`).
        """
        x = np.array(x, dtype=np.float64)
        for axis in (0, 1):
            cols = [car[axis] for car in CARS]
            shift = 0.5 * (x[:, cols].min(axis=1) + x[:, cols].max(axis=1))
            x[:, cols] -= shift[:, None]
        return x

    # -- the three pairwise problems --------------------------------------------------
    def pair_system(self, extent: float | None = None) -> Cooperative3D:
        """The two-car cooperative problem with these speeds and rates; ``extent``
        bounds the relative position (default ``2 sqrt(2) extent``, the largest relative
        coordinate two cars in this domain can have, so it is never extrapolated)."""
        reach = 2.0 * math.sqrt(2.0) * self.extent if extent is None else extent
        return Cooperative3D(v_e=self.velocity, v_p=self.velocity, omega_max=self.omega_max,
                             beta=self.collision_r, extent=reach, horizon=self.horizon)

    def pairwise_members(self) -> tuple[PairProjection, ...]:
        """One :class:`PairProjection` onto :class:`Cooperative3D` per pair of cars."""
        coop = self.pair_system()
        members = []
        for a, b in ((0, 1), (0, 2), (1, 2)):
            viewer, other = 3 * a, 3 * b  # offsets of the per-car blocks

            def state_map(x, xp, viewer=viewer, other=other):
                return frame_state(_blocks(x), viewer, other, xp)

            members.append(PairProjection(
                f"car{a + 1}-car{b + 1}", coop, state_map,
                f"car {b + 1} in car {a + 1}'s frame (both steer apart: cooperative3d)",
                viewer, other))
        return tuple(members)

    def bounds(self) -> dict:
        """``pairwise``: the union of the three pairwise BRTs, an inner bound.

        A pair's relative motion depends only on its own two turn rates, which the 9-D
        problem controls too; if the pair cannot stay apart steering together, no choice
        of the third car's turn rate helps. Every pair's target lies inside the 9-D
        target (the minimum of the distances), so ``min_i V_i(phi_i(x)) >= V_9d(x)``.
        """
        from reachbench.core.bounds import Bound

        return {"pairwise": Bound(
            name="pairwise", side="inner", members=self.pairwise_members(),
            description="a pair of cars that cannot stay apart even steering together "
                        "collides whatever the third does: the union of the three "
                        "cooperative3d BRTs lies inside the 9-D BRT")}

    def validate(self) -> None:
        super().validate()
        for name in ("velocity", "omega_max", "collision_r", "extent"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}={getattr(self, name)!r} must be positive")
