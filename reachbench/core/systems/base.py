"""The contract every reachability problem fulfils, written once for numpy and torch.

A system is a frozen dataclass whose fields are its physical parameters. States,
costates and inputs travel as *component tuples*: ``x = (x0, x1, ...)``, each entry an
array (numpy or torch, any broadcastable shape) or a plain float. Writing the
dynamics per component keeps each system close to its equations, lets the grid solver
evaluate coefficients on a sparse (broadcast) grid, and gives the neural solver
the same formulas on tensors. ``xp`` is the array module (``numpy`` or ``torch``).

Conventions (the README, "Conventions"):

* time is time-to-go ``tau``; ``V(x, 0) = l(x)``; the BRT is ``{V <= 0}``;
* ``mode == "avoid"``: the control maximises and the disturbance minimises the
  Hamiltonian ``H(x, p) = ext_u ext_d p . f(x, u, d)``; ``"reach"``: the reverse;
* an obstacle ``g`` (reach-avoid) marks the unsafe set ``{g > 0}``.

One module over 300 lines: the contract (:class:`AbstractSystem`) and the control-affine
form that fills in its Hamiltonian, optimal inputs and bounds are read side by side.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

from reachbench.core.systems.input_bounds import (Ball, Box, ball_alpha, ball_optimum, ball_term,
                                                  centre_radius, magnitude)

Components = tuple  # one entry per axis: an array, a tensor or a float

MODES = ("avoid", "reach")


def param(default: Any, help: str) -> Any:
    """A system parameter: a dataclass field with a help text for ``reachbench list``."""
    return dataclasses.field(default=default, metadata={"help": help})


def _is_const(v: Any) -> bool:
    return isinstance(v, (int, float))


def abs_(v: Any, xp: Any) -> Any:
    """``|v|`` for arrays, tensors and plain numbers."""
    return abs(v) if _is_const(v) else xp.abs(v)


def sign(v: Any, xp: Any) -> Any:
    """``sign(v)`` (0 at 0) for arrays, tensors and plain numbers."""
    if _is_const(v):
        return float((v > 0) - (v < 0))
    return xp.sign(v)


def dot(p: Sequence[Any], column: Sequence[Any]) -> Any:
    """``sum_i p_i c_i`` skipping structural zeros (plain ``0.0`` entries)."""
    total: Any = 0.0
    for p_i, c_i in zip(p, column):
        if _is_const(c_i) and c_i == 0:
            continue
        total = total + p_i * c_i
    return total


class AbstractSystem(abc.ABC):
    """A reachability problem: dynamics, input sets, roles, target and domain.

    Concrete systems are frozen dataclasses. Subclass :class:`ControlAffineSystem`
    when the dynamics are control- and disturbance-affine (every system of the
    DeepReach paper is); subclass this class directly and implement the abstract
    methods for anything else.
    """

    name: ClassVar[str]
    description: ClassVar[str] = ""
    axis_names: ClassVar[tuple[str, ...]]
    periodic_axes: ClassVar[tuple[int, ...]] = ()
    #: Values of the axes held fixed in the default 2-D figure (axis -> value).
    plot_slice: ClassVar[Mapping[int, float]] = {}
    #: Multi-vehicle systems: each vehicle's name and its (x, y) position axes; rollout
    #: figures then draw one path per vehicle in the shared plane.
    vehicles: ClassVar[Mapping[str, tuple[int, int]]] = {}
    mode: str  # "avoid" or "reach"; a ClassVar or a parameter field
    horizon: float  # default time horizon T (a parameter field)
    #: The arrays the methods accept: ``"any"`` (numpy and torch alike, through ``xp``),
    #: ``"numpy"`` or ``"torch"`` (tensors only, e.g. an adapted DeepReach class). The grid
    #: solver calls a ``"torch"`` system's methods with ``xp=torch`` on its generic path.
    array_module: ClassVar[str] = "any"

    # -- problem data -------------------------------------------------------------
    @property
    def state_dim(self) -> int:
        return len(self.axis_names)

    @property
    @abc.abstractmethod
    def domain(self) -> Box:
        """The state box; periodic axes cover one period ``[lo, hi)``."""

    @property
    @abc.abstractmethod
    def control_box(self) -> Box: ...

    @property
    @abc.abstractmethod
    def disturbance_box(self) -> Box: ...

    @abc.abstractmethod
    def target(self, x: Components, xp: Any) -> Any:
        """``l(x)``: negative inside the target set (a signed distance where possible)."""

    def obstacle(self, x: Components, xp: Any) -> Any:
        """``g(x)`` for reach-avoid problems: positive inside the obstacle."""
        raise NotImplementedError(f"system {self.name!r} has no obstacle")

    def boundary_value(self, x: Components, problem: str, xp: Any) -> Any:
        """``b(x)``, the value at ``tau = 0``: ``l``, or ``max(l, g)`` for a BRAT."""
        l = self.target(x, xp)
        return xp.maximum(l, self.obstacle(x, xp)) if problem == "brat" else l

    def projections(self) -> dict[str, Any]:
        """Exact reductions onto lower-dimensional systems, by name
        (:class:`reachbench.core.projection.Projection`); none by default."""
        return {}

    def bounds(self) -> dict[str, Any]:
        """Certain one-sided bounds from lower-dimensional systems, by name
        (:class:`reachbench.core.bounds.Bound`); none by default."""
        return {}

    #: The parameter that scales the non-periodic axes of :attr:`domain` about its centre
    #: (``None``: a fixed domain). Rollouts that leave the domain are judged against a
    #: solve on an :meth:`enlarged` box (``--rollout-box``).
    extent_parameter: ClassVar[str | None] = None

    def enlarged(self, factor: float) -> "AbstractSystem | None":
        """The same game on a domain ``factor`` times as wide (``None``: not offered)."""
        if self.extent_parameter is None:
            return None
        value = getattr(self, self.extent_parameter)
        return dataclasses.replace(self, **{self.extent_parameter: factor * value})  # type: ignore[type-var]

    #: The grid a *low* system is solved on when it serves as a projection or bound
    #: member and ``--reference-grid`` is not given (``None``: 101 nodes per axis).
    reference_grid_shape: ClassVar[tuple[int, ...] | None] = None

    @property
    def has_obstacle(self) -> bool:
        return type(self).obstacle is not AbstractSystem.obstacle

    @property
    def default_problem(self) -> str:
        """``"brat"`` when the system has an obstacle, else ``"brt"``."""
        return "brat" if self.has_obstacle else "brt"

    @property
    def control_sign(self) -> float:
        """+1 when the control maximises the Hamiltonian (avoid), -1 when it minimises."""
        return 1.0 if self.mode == "avoid" else -1.0

    # -- derived quantities (abstract here, derived in ControlAffineSystem) ---------
    @abc.abstractmethod
    def dynamics(self, x: Components, u: Components, d: Components, xp: Any) -> Components:
        """``f(x, u, d)`` per component."""

    @abc.abstractmethod
    def hamiltonian(self, x: Components, p: Components, xp: Any) -> Any:
        """``H(x, p) = ext_u ext_d p . f(x, u, d)`` with the players' roles of ``mode``."""

    @abc.abstractmethod
    def optimal_control(self, x: Components, p: Components, xp: Any) -> Components: ...

    @abc.abstractmethod
    def optimal_disturbance(self, x: Components, p: Components, xp: Any) -> Components: ...

    @abc.abstractmethod
    def dissipation_bounds(self, x: Components, xp: Any) -> Components:
        """Per-axis ``alpha_i(x) >= max_p |dH/dp_i|`` (Lax-Friedrichs, CFL)."""

    # -- parameters ---------------------------------------------------------------
    def parameters(self) -> dict[str, Any]:
        """The parameter fields and their values (what a cache key must include)."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}  # type: ignore[arg-type]

    def exact_value(self, x: Components, tau: float, problem: str, xp: Any) -> Any:
        """Closed-form value function, for the analytic systems used by the tests."""
        raise NotImplementedError(f"system {self.name!r} has no closed-form solution")

    @property
    def has_exact_value(self) -> bool:
        return type(self).exact_value is not AbstractSystem.exact_value

    # -- how fast the target function can change (rollouts stop early with it) ---------
    #: A Lipschitz constant of ``l`` over the whole state space (1 for signed distances);
    #: ``None``: unknown, and then :meth:`target_rate_bound` knows no bound.
    target_lipschitz: ClassVar[float | None] = None

    def speed_bound(self) -> float | None:
        """``sup |f(x, u, d)|`` (Euclidean) over every state and input; ``None``: unknown.

        Must hold everywhere, not only in the domain: rollouts leave the box.
        """
        return None

    def target_rate_bound(self) -> float:
        """A bound ``R`` on how fast ``l`` can fall along the dynamics, anywhere.

        ``|d l(x(t)) / dt| <= R`` for every state (inside the domain or not) and
        every input in the boxes, and the same for a forward-Euler step of any
        length ``h``: ``l(x + h f(x, u, d)) >= l(x) - R h``. A trajectory with
        ``l > R * t_left`` can then not reach the target in the time ``t_left``
        left, which lets rollouts stop early and tells which exits from the domain
        matter. The default is ``target_lipschitz * speed_bound()``, both of which
        a system may declare (``L |f| h`` bounds the change of ``l`` over an Euler
        step of length ``h``); ``inf`` (no early stop, every exit counts) when
        either is unknown. Override it where ``|f|`` is unbounded but ``dl/dt`` is
        not (Air3D: the rotation of the relative position is tangential).
        """
        lipschitz, speed = self.target_lipschitz, self.speed_bound()
        if lipschitz is None or speed is None:
            return math.inf
        return float(lipschitz) * float(speed)

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first parameter out of range."""
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            # NaN passes every "x > 0" test as False but "not x <= 0" as True: refuse
            # non-finite numbers here, once for every system, before any range check.
            if isinstance(value, (int, float)) and not isinstance(value, bool) \
                    and not math.isfinite(value):
                raise ValueError(f"{f.name}={value!r} must be a finite number")
        if self.mode not in MODES:
            raise ValueError(f"mode={self.mode!r} is not one of {MODES}")
        if not (math.isfinite(self.horizon) and self.horizon > 0):
            raise ValueError(f"horizon={self.horizon!r} must be a positive number")


class ControlAffineSystem(AbstractSystem):
    """``f(x, u, d) = f0(x) + G_u(x) u + G_d(x) d`` with box or ball inputs.

    Implement :meth:`drift`, :meth:`control_matrix` and :meth:`disturbance_matrix`
    (rows per state axis, one entry per input; plain ``0.0`` marks a structural zero);
    the Hamiltonian, optimal inputs and dissipation bounds follow. A player whose
    inputs lie in a disc or ball declares it as :attr:`control_set` (or
    :attr:`disturbance_set`) and its bounding box as ``control_box``.
    """

    @abc.abstractmethod
    def drift(self, x: Components, xp: Any) -> Components:
        """``f0(x)``, one entry per state axis."""

    @abc.abstractmethod
    def control_matrix(self, x: Components, xp: Any) -> tuple[Components, ...]:
        """``G_u(x)`` as rows (state axes) of entries (controls)."""

    @abc.abstractmethod
    def disturbance_matrix(self, x: Components, xp: Any) -> tuple[Components, ...]:
        """``G_d(x)`` as rows (state axes) of entries (disturbances)."""

    # -- input sets: boxes (possibly depending on the state) or balls -----------------
    @property
    def control_set(self) -> "Box | Ball":
        """The control's set: :attr:`control_box` unless overridden with a :class:`Ball`.

        A ball player ignores :meth:`control_bounds`; its ``control_box`` must be the
        ball's bounding box (``self.control_set.box``), the hull the speed bound and
        the samplers read.
        """
        return self.control_box

    @property
    def disturbance_set(self) -> "Box | Ball":
        """The disturbance's set; see :attr:`control_set`."""
        return self.disturbance_box

    @property
    def has_box_inputs(self) -> bool:
        """Whether both players' sets are boxes (what the compiled grid kernel takes)."""
        return not isinstance(self.control_set, Ball) and not isinstance(self.disturbance_set, Ball)

    def control_bounds(self, x: Components, xp: Any) -> tuple[Components, Components]:
        """``(lo, hi)``: the control's bounds at ``x``, one entry per control.

        Default: the constant :attr:`control_box` (plain floats). Override to make
        them depend on the state (a state limit enforced through its rate input:
        :func:`~reachbench.core.systems.input_bounds.rate_limited`); they must lie
        inside :attr:`control_box` at every state, inside the domain or not, as the
        box is then their hull (:meth:`speed_bound` and samplers use it). Return a
        plain float for a bound that does not depend on the state: the grid kernels
        keep those as runtime scalars.
        """
        return self.control_box.lo, self.control_box.hi

    def disturbance_bounds(self, x: Components, xp: Any) -> tuple[Components, Components]:
        """``(lo, hi)`` of the disturbance at ``x``; see :meth:`control_bounds`."""
        return self.disturbance_box.lo, self.disturbance_box.hi

    @property
    def has_state_bounds(self) -> bool:
        """Whether :meth:`control_bounds` or :meth:`disturbance_bounds` is overridden."""
        cls = type(self)
        return (cls.control_bounds is not ControlAffineSystem.control_bounds
                or cls.disturbance_bounds is not ControlAffineSystem.disturbance_bounds)

    def _player(self, which: int, x, xp):
        """``(centres, radii, matrix, sign, ball)`` of the control (0) or the disturbance (1).

        ``ball`` is the player's :class:`Ball` (``None`` for a box; then the centres and
        radii are those of its bounds at ``x``).
        """
        if which == 0:
            own, matrix, s = self.control_set, self.control_matrix(x, xp), self.control_sign
        else:
            own, matrix, s = self.disturbance_set, self.disturbance_matrix(x, xp), -self.control_sign
        if isinstance(own, Ball):
            return list(own.centre), [], matrix, s, own
        lo, hi = self.control_bounds(x, xp) if which == 0 else self.disturbance_bounds(x, xp)
        pairs = [centre_radius(a, b) for a, b in zip(lo, hi)]
        return [c for c, _ in pairs], [r for _, r in pairs], matrix, s, None

    # The switching function of input j is s_j = (G^T p)_j; a maximiser plays
    # center + radius * sign(s_j) (the box centre where s_j == 0, as DeepReach does).
    def _switching(self, matrix: tuple[Components, ...], p: Components, m: int) -> list[Any]:
        return [dot(p, [row[j] for row in matrix]) for j in range(m)]

    def dynamics(self, x, u, d, xp):
        f0 = self.drift(x, xp)
        gu = self.control_matrix(x, xp)
        gd = self.disturbance_matrix(x, xp)
        out = []
        for i in range(self.state_dim):
            out.append(f0[i] + dot(u, gu[i]) + dot(d, gd[i]))
        return tuple(out)

    def hamiltonian(self, x, p, xp):
        h = dot(p, self.drift(x, xp))
        for which in (0, 1):
            centres, radii, matrix, s, ball = self._player(which, x, xp)
            switching = self._switching(matrix, p, len(centres))
            if ball is not None:
                h = h + ball_term(switching, ball, s, xp)
                continue
            for sw, c, r in zip(switching, centres, radii):
                h = h + sw * c + s * r * abs_(sw, xp)
        return h

    def _optimal(self, player: int, x, p, xp) -> Components:
        centres, radii, matrix, s, ball = self._player(player, x, xp)
        sw = self._switching(matrix, p, len(centres))
        if ball is not None:
            return ball_optimum(sw, ball, s, xp)
        return tuple(c + s * r * sign(w, xp) for w, c, r in zip(sw, centres, radii))

    def optimal_control(self, x, p, xp):
        return self._optimal(0, x, p, xp)

    def optimal_disturbance(self, x, p, xp):
        return self._optimal(1, x, p, xp)

    def speed_bound(self) -> float | None:
        """``sqrt(sum_i alpha_i^2)`` when the dissipation bounds do not depend on the state.

        ``alpha_i = |f0_i| + sum_j |G_ij| max|u_j| + ...`` bounds ``|f_i|`` at a state
        (:meth:`dissipation_bounds`). Evaluated on probe arrays: an entry that comes
        back as a plain number does not depend on the state (the convention of
        these formulas), so the bound holds everywhere; anything else (an array,
        an error) means "unknown" (``None``). With state-dependent input bounds the
        constant boxes, their hull, stand in for them (a bound at every state).
        """
        import numpy as np

        probe = tuple(np.zeros(2) for _ in range(self.state_dim))
        try:
            with np.errstate(all="ignore"):
                if self.has_state_bounds:
                    alphas = self._alphas(probe, np, self._magnitudes(0, probe, np, True),
                                          self._magnitudes(1, probe, np, True))
                else:
                    alphas = self.dissipation_bounds(probe, np)
        except (TypeError, ValueError):  # a formula branching on the state: not constant
            return None
        if not all(_is_const(a) for a in alphas):
            return None
        return math.sqrt(sum(float(a) ** 2 for a in alphas))

    def dissipation_bounds(self, x, xp):
        return self._alphas(x, xp, self._magnitudes(0, x, xp), self._magnitudes(1, x, xp))

    def _magnitudes(self, which: int, x, xp, hull: bool = False):
        """``max |u_j|`` per input of a box player (at its bounds at ``x``, or its
        constant box with ``hull``); a ball player's :class:`Ball` itself."""
        own = self.control_set if which == 0 else self.disturbance_set
        if isinstance(own, Ball):
            return own
        if hull:
            return own.magnitude
        bounds = self.control_bounds(x, xp) if which == 0 else self.disturbance_bounds(x, xp)
        return [magnitude(a, b, xp) for a, b in zip(*bounds)]

    def _alphas(self, x, xp, um, dm):
        """``|f0_i| + sum_j |G_ij| max|u_j| + ...`` (box players, ``um``/``dm`` the
        magnitudes) or ``+ ball_alpha`` (a :class:`Ball` player): bounds on ``|f_i|``."""
        f0 = self.drift(x, xp)
        gu = self.control_matrix(x, xp)
        gd = self.disturbance_matrix(x, xp)
        alphas = []
        for i in range(self.state_dim):
            a = abs_(f0[i], xp)
            for row, mags in ((gu[i], um), (gd[i], dm)):
                if isinstance(mags, Ball):
                    a = a + ball_alpha(row, mags, xp)
                    continue
                for g, mag in zip(row, mags):
                    a = a + abs_(g, xp) * mag
            alphas.append(a)
        return tuple(alphas)
