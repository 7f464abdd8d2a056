"""Two evaders and one pursuer, Dubins each: the 9-D 2E1P game (DeepReach Sec. V-C).

No grid can solve the joint game, but each *pair* of vehicles is a 3-D game in
relative coordinates, and a pair that cannot escape each other collides whatever the
third vehicle does. The union (min) of the three pairwise values is therefore an
**inner bound** of the 9-D BRT (:meth:`Collision9D.bounds`): its BRT lies inside the
true one, and the difference is the "three-way interaction" region of the paper's
Fig. 3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from reachbench.core.projection import Projection
from reachbench.core.systems.air3d import Air3D
from reachbench.core.systems.base import Box, param
from reachbench.core.systems.cooperative import Cooperative3D
from reachbench.core.systems.dubins import DubinsGame

#: Offsets of each vehicle's (x, y, heading) in the joint state.
EVADER_1, EVADER_2, PURSUER = 0, 3, 6

#: The slice of DeepReach's validation script (2E1P_valfunc_and_BRT.py), over the
#: pursuer's position: evader 1 at (-0.4, 0) heading 0, evader 2 at (0.43, 0.33) heading
#: -2.44, the pursuer heading -2.54.
VALIDATION_SLICE = {0: -0.4, 1: 0.0, 2: 0.0, 3: 0.43, 4: 0.33, 5: -2.44, 8: -2.54}


def _wrap(angle):
    return (angle + math.pi) % (2 * math.pi) - math.pi


def frame_state(x, viewer: int, other: int, xp):
    """Vehicle ``other``'s position and heading in vehicle ``viewer``'s frame.

    ``viewer`` and ``other`` are offsets (:data:`EVADER_1`, ...); the heading difference
    is wrapped to ``[-pi, pi)``, the periodic axis of the 3-D games.
    """
    dx, dy = x[other] - x[viewer], x[other + 1] - x[viewer + 1]
    c, s = xp.cos(x[viewer + 2]), xp.sin(x[viewer + 2])
    return (c * dx + s * dy, -s * dx + c * dy, _wrap(x[other + 2] - x[viewer + 2]))


@dataclass(frozen=True)
class FrameProjection(Projection):
    """A :func:`frame_state` map (vehicle ``other`` seen from ``viewer``) with its
    Jacobian in closed form.

    The generic central differences cost 18 map evaluations a query, most of the time
    of a rollout that steers with the pairwise bound.
    """

    viewer: int = EVADER_1
    other: int = PURSUER

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=np.float64)
        a, b = self.viewer, self.other
        dx, dy = x[:, b] - x[:, a], x[:, b + 1] - x[:, a + 1]
        c, s = np.cos(x[:, a + 2]), np.sin(x[:, a + 2])
        jac = np.zeros((x.shape[0], 3, x.shape[1]))
        # r = R(-theta_a) (p_b - p_a): linear in the positions; dr/dtheta_a = (r2, -r1)
        jac[:, 0, b], jac[:, 0, b + 1], jac[:, 0, a], jac[:, 0, a + 1] = c, s, -c, -s
        jac[:, 1, b], jac[:, 1, b + 1], jac[:, 1, a], jac[:, 1, a + 1] = -s, c, s, -c
        jac[:, 0, a + 2] = -s * dx + c * dy
        jac[:, 1, a + 2] = -c * dx - s * dy
        jac[:, 2, b + 2], jac[:, 2, a + 2] = 1.0, -1.0
        return jac


@dataclass(frozen=True)
class Collision9D(DubinsGame):
    """State: evader 1 ``(x1, x2, x3)``, evader 2 ``(x4, x5, x6)``, pursuer ``(x7, x8, x9)``
    (position and heading each, the paper's order).

    Controls: both evaders' turn rates ``(omega_1, omega_2)`` (maximise); disturbance:
    the pursuer's turn rate (minimises). The target is the paper's (eq. lx_func_2E1P):
    the smallest of the *three* pairwise distances minus ``beta``, so the evaders
    colliding with each other counts too -- the pursuer "tries to steer evaders to
    collide either with the pursuer or with each other".
    """

    name: ClassVar[str] = "collision9d"
    description: ClassVar[str] = ("two evaders and a pursuer, Dubins each, joint coordinates, "
                                  "9-D, avoid (2E1P)")
    axis_names: ClassVar[tuple[str, ...]] = tuple(f"x{i}" for i in range(1, 10))
    periodic_axes: ClassVar[tuple[int, ...]] = (2, 5, 8)
    plot_slice: ClassVar = VALIDATION_SLICE
    vehicles: ClassVar = {"evader 1": (0, 1), "evader 2": (3, 4), "pursuer": (6, 7)}
    mode: ClassVar[str] = "avoid"

    v_e: float = param(0.75, "speed of both evaders [m/s]")

    @property
    def domain(self) -> Box:
        e, pi = self.extent, math.pi
        return Box((-e, -e, -pi) * 3, (e, e, pi) * 3)

    @property
    def control_box(self) -> Box:
        w = self.omega_max
        return Box((-w, -w), (w, w))

    def drift(self, x, xp):
        out = []
        for base, v in ((EVADER_1, self.v_e), (EVADER_2, self.v_e), (PURSUER, self.v_p)):
            out += [v * xp.cos(x[base + 2]), v * xp.sin(x[base + 2]), 0.0]
        return tuple(out)

    def control_matrix(self, x, xp):
        rows = [(0.0, 0.0)] * 9
        rows[EVADER_1 + 2], rows[EVADER_2 + 2] = (1.0, 0.0), (0.0, 1.0)
        return tuple(rows)

    def disturbance_matrix(self, x, xp):
        rows = [(0.0,)] * 9
        rows[PURSUER + 2] = (1.0,)
        return tuple(rows)

    def pair_distances(self, x, xp):
        """``(|e1 - p|, |e2 - p|, |e1 - e2|)``."""
        def dist(a, b):
            return xp.sqrt((x[a] - x[b]) ** 2 + (x[a + 1] - x[b + 1]) ** 2)

        return dist(EVADER_1, PURSUER), dist(EVADER_2, PURSUER), dist(EVADER_1, EVADER_2)

    def target(self, x, xp):
        d1, d2, d3 = self.pair_distances(x, xp)
        return xp.minimum(xp.minimum(d1, d2), d3) - self.beta

    def target_rate_bound(self) -> float:
        """``max(2 v_e, v_e + v_p)``: each pairwise distance falls at most at the sum of
        its two vehicles' speeds (an Euler step too: a straight segment of each), and a
        minimum falls no faster than the fastest of its terms."""
        return max(2.0 * self.v_e, self.v_e + self.v_p)

    def recentre(self, x: np.ndarray) -> np.ndarray:
        """The same situation moved into the domain where it fits: ``(N, 9)`` states with
        all three vehicles translated together so that the midpoint of their positions'
        bounding box is the origin.

        The game (dynamics, target, so the value) is invariant under moving all vehicles
        together, so a value function may be queried there instead of beyond the box;
        the result lies in the domain whenever the vehicles are within ``2 * extent`` of
        each other along each axis.
        """
        x = np.array(x, dtype=np.float64)
        for axis in (0, 1):
            cols = x[:, [EVADER_1 + axis, EVADER_2 + axis, PURSUER + axis]]
            shift = 0.5 * (cols.min(axis=1) + cols.max(axis=1))
            for base in (EVADER_1, EVADER_2, PURSUER):
                x[:, base + axis] -= shift
        return x

    # -- the three pairwise games -----------------------------------------------------
    def pursuer_in_evader1(self, x, xp):
        """Air3D's state of the pair (evader 1, pursuer): the pursuer in evader 1's frame."""
        return frame_state(x, EVADER_1, PURSUER, xp)

    def pursuer_in_evader2(self, x, xp):
        """Air3D's state of the pair (evader 2, pursuer): the pursuer in evader 2's frame."""
        return frame_state(x, EVADER_2, PURSUER, xp)

    def evader2_in_evader1(self, x, xp):
        """:class:`Cooperative3D`'s state of the evaders: evader 2 in evader 1's frame."""
        return frame_state(x, EVADER_1, EVADER_2, xp)

    def pair_systems(self, extent: float | None = None) -> tuple[Air3D, Cooperative3D]:
        """The pursuit-evasion pair (Air3D) and the cooperative pair; ``extent`` bounds
        their relative positions.

        Default: ``2 * sqrt(2) * extent``, the largest relative coordinate two vehicles
        in this domain can have after the rotation into one's frame, so the pairwise
        values are never extrapolated.
        """
        reach = 2.0 * math.sqrt(2.0) * self.extent if extent is None else extent
        shared = dict(v_e=self.v_e, omega_max=self.omega_max, beta=self.beta, extent=reach,
                      horizon=self.horizon)
        return Air3D(v_p=self.v_p, **shared), Cooperative3D(v_p=self.v_e, **shared)

    def pairwise_members(self):
        """The three maps of the pairwise bound, as
        :class:`~reachbench.core.projection.Projection` objects: evader 1 - pursuer and
        evader 2 - pursuer onto Air3D, evader 1 - evader 2 onto :class:`Cooperative3D`."""
        frame = FrameProjection
        air3d, coop = self.pair_systems()
        return (
            frame("evader1-pursuer", air3d, self.pursuer_in_evader1,
                  "the pursuer in evader 1's frame (Air3D)", EVADER_1, PURSUER),
            frame("evader2-pursuer", air3d, self.pursuer_in_evader2,
                  "the pursuer in evader 2's frame (Air3D)", EVADER_2, PURSUER),
            frame("evader1-evader2", coop, self.evader2_in_evader1,
                  "evader 2 in evader 1's frame (both steer apart: cooperative3d)",
                  EVADER_1, EVADER_2),
        )

    def bounds(self) -> dict:
        """``pairwise``: the union of the three pairwise BRTs, an inner bound.

        Each pair's game is played on the whole plane in its relative coordinates:
        if the pursuer can force a collision with one evader in their 3-D game, it can
        in the 9-D one by playing that strategy and ignoring the other evader; if the
        evaders cannot stay apart even cooperating, nothing the pursuer does separates
        them. Since the 9-D target is the smallest of the pairwise distances, every
        pair's target lies inside it, so ``min_i V_i(phi_i(x)) >= V_9d(x)``.
        """
        from reachbench.core.bounds import Bound

        return {"pairwise": Bound(
            name="pairwise", side="inner", members=self.pairwise_members(),
            description="a pair that cannot escape each other collides whatever the third "
                        "vehicle does: the union of the pairwise BRTs (two Air3D games and "
                        "the cooperative evader pair) lies inside the 9-D BRT")}
