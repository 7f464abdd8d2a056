"""A user's DeepReach dynamics class as a reachbench system, its own torch code doing the work.

:class:`DeepReachSystem` wraps an instance of a class written to DeepReach's ``Dynamics``
interface (``../shared/reference/deepreach-models.md``) and answers the system contract
(:class:`~reachbench.core.systems.base.AbstractSystem`) by calling it: states arrive as
component tuples (numpy or torch, broadcast grids included), are stacked into the
``(N, n)`` batch the class takes (float64 for numpy) and its answers are split back.

From the class:

* ``state_test_range()`` -> the domain; ``set_mode`` -> avoid/reach;
* ``equivalent_wrapped_state`` -> the periodic axes, found by probing: an axis is periodic
  when shifting it by the width of its test range wraps back to the same state;
* ``boundary_fn`` -> the target; ``dsdt`` -> the dynamics; a reach-avoid class
  (``loss_type = 'brat_hjivi'``, :mod:`.reach_avoid`) -> a BRAT in reach mode, target
  ``reach_fn`` and obstacle ``-avoid_fn``;
* ``optimal_control`` / ``optimal_disturbance`` -> the optimal inputs; the input boxes are
  the hull of the optimal inputs at the unit and random costates over a sample of the
  domain (DeepReach classes declare no input set; bang-bang inputs give the box exactly).
  A player of two or more inputs whose optima at ``+-p`` (random ``p``) lie on one sphere
  about one centre ``c = (u*(p) + u*(-p)) / 2`` at every state, not only on the corners
  of their hull, is a disc player: its set is that :class:`Ball` (its box, the ball's);
* ``hamiltonian``; one that raises ``NotImplementedError`` (as the published classes do)
  is replaced by ``H = p . dsdt(x, u*(p), d*(p))``;
* Lax-Friedrichs bounds: the class's own ``dissipation_bounds(state)`` (an ``(N, n)``
  tensor) where it has one, else estimated at each state: ``alpha_i(x)`` =
  ``dissipation_factor`` (:data:`SAFETY` by default) x the largest ``|dsdt_i(x, u, d)|``
  over every pairing of the optimal control and disturbance of the ``+-`` unit costates
  (``check-system`` holds it against ``|dsdt|`` at random inputs of the boxes).

The class's code runs on its first calls here (the probes), so a class that raises
fails in one line before any solve. The system's parameters (what every cache key
holds) include the sha256 of the user's ``dynamics.py``.

About 385 lines: the system and the probes that fill it in (input sets included) are read
together.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch

from reachbench.core.errors import UsageError
from reachbench.core.systems.base import MODES, AbstractSystem, Box, param
from reachbench.core.systems.input_bounds import Ball

from .reach_avoid import reach_avoid_probe
from .user_module import build_dynamics, import_dynamics

#: The factor on the estimated Lax-Friedrichs bounds (the run notes and the description say so).
SAFETY = 1.5
PROBE_STATES = 2048
_BUILT: dict[tuple, dict[str, Any]] = {}


@dataclass(frozen=True)
class DeepReachSystem(AbstractSystem):
    """A user's DeepReach dynamics class (``class_name`` in ``dynamics_file``) as a system."""

    name: ClassVar[str] = "deepreach-class"
    dynamics_file: str = param("", "the user's dynamics/dynamics.py")
    class_name: str = param("", "the class (orig_opt.pickle's dynamics_class)")
    arguments: tuple = param((), "its constructor arguments, from orig_opt.pickle")
    source: str = param("", "sha256 of dynamics.py (every cache key holds it)")
    dissipation_factor: float = param(SAFETY, "factor on the estimated Lax-Friedrichs bounds")
    horizon: float = param(1.0, "time horizon T [s]")

    def __post_init__(self) -> None:
        key = (self.dynamics_file, self.source, self.class_name, self.arguments,
               self.dissipation_factor)
        if key not in _BUILT:
            _BUILT[key] = _probe(self)
        for attr, value in _BUILT[key].items():  # per instance: they follow the class's code
            object.__setattr__(self, attr, value)

    # -- the contract -----------------------------------------------------------------
    @property
    def domain(self) -> Box:
        return self._domain

    @property
    def control_box(self) -> Box:
        return self._boxes[0]

    @property
    def disturbance_box(self) -> Box:
        return self._boxes[1]

    @property
    def control_set(self) -> Box | Ball:
        return self._sets[0]

    @property
    def disturbance_set(self) -> Box | Ball:
        return self._sets[1]

    @property
    def has_obstacle(self) -> bool:
        """A reach-avoid class has one (``-avoid_fn``); the class decides, not the type."""
        return self._reach_avoid

    def target(self, x, xp):
        state, back = _batch(x, xp)
        return back((self.dyn.reach_fn if self._reach_avoid else self.dyn.boundary_fn)(state))

    def obstacle(self, x, xp):
        if not self._reach_avoid:
            raise NotImplementedError(f"{self.class_name} is no reach-avoid class: no obstacle")
        state, back = _batch(x, xp)
        return back(-self.dyn.avoid_fn(state))

    def dynamics(self, x, u, d, xp):
        state, back = _batch(x, xp)
        f = self.dyn.dsdt(state, self._inputs(u, state, 0), self._inputs(d, state, 1))
        return tuple(back(f[:, i]) for i in range(self.state_dim))

    def hamiltonian(self, x, p, xp):
        state, back = _batch(x, xp)
        dvds, _ = _batch(p, xp, like=state)
        return back(self._ham(state, dvds))

    def optimal_control(self, x, p, xp):
        return self._optimal(x, p, xp, 0)

    def optimal_disturbance(self, x, p, xp):
        return self._optimal(x, p, xp, 1)

    def dissipation_bounds(self, x, xp):
        state, back = _batch(x, xp)
        a = _estimated(self, state) if self._estimated else self.dyn.dissipation_bounds(state)
        return tuple(back(a[:, i]) for i in range(self.state_dim))

    # -- in torch, on (N, n) batches -----------------------------------------------------
    def _ham(self, state, dvds):
        if self._own_hamiltonian:
            return self.dyn.hamiltonian(state, dvds)
        u, d = self._optimal_t(state, dvds, 0), self._optimal_t(state, dvds, 1)
        return (dvds * self.dyn.dsdt(state, u, d)).sum(-1)

    def _optimal_t(self, state, dvds, which: int):
        if self._boxes[which].dim == 0:
            return state.new_zeros(state.shape[0], 0)
        fn = self.dyn.optimal_control if which == 0 else self.dyn.optimal_disturbance
        return _columns(fn(state, dvds), state.shape[0], self._boxes[which].dim, state)

    def _optimal(self, x, p, xp, which: int):
        if self._boxes[which].dim == 0:
            return ()
        state, back = _batch(x, xp)
        dvds, _ = _batch(p, xp, like=state)
        u = self._optimal_t(state, dvds, which)
        return tuple(back(u[:, j]) for j in range(u.shape[1]))

    def _inputs(self, u, state, which: int):
        if self._boxes[which].dim == 0:
            return state.new_zeros(state.shape[0], 0)
        cols = [torch.as_tensor(np.array(c, float) if not isinstance(c, torch.Tensor) else c,
                                dtype=state.dtype).reshape(-1) for c in u]
        cols = torch.broadcast_tensors(*cols, state[:, 0])[:-1]
        return torch.stack(cols, -1)

    def parameters(self) -> dict[str, Any]:
        out = super().parameters()
        out["arguments"] = [list(a) for a in self.arguments]
        return out

    def spec(self) -> dict[str, Any]:
        """The fields that re-create this system in another process (:func:`from_spec`)."""
        return {f: getattr(self, f) for f in SPEC_FIELDS}

    def __reduce__(self):
        # pickled as its spec, never the user's objects (another process has not imported
        # their module): unpickling imports dynamics.py again and probes the class; a
        # subclass (which from_spec would not rebuild) pickles as dataclasses do
        if type(self) is not DeepReachSystem:
            return super().__reduce__()
        return (from_spec, (self.spec(),))

    def validate(self) -> None:
        super().validate()
        if not (self.dissipation_factor >= 1.0):
            raise ValueError(f"dissipation_factor={self.dissipation_factor!r} must be >= 1 (a "
                             "bound below the estimate is no bound)")


def _batch(x, xp, like=None):
    """``(state (N, n) tensor, back)``: components stacked; ``back`` reshapes a result."""
    if xp is torch:
        dtype = like.dtype if like is not None else next(
            (c.dtype for c in x if isinstance(c, torch.Tensor)), torch.float64)
        comps = torch.broadcast_tensors(*[torch.as_tensor(c, dtype=dtype) for c in x])
        shape = comps[0].shape
        state = torch.stack([c.reshape(-1) for c in comps], -1)
        return state, lambda v: torch.as_tensor(v, dtype=dtype).reshape(-1).expand(
            state.shape[0]).reshape(shape)
    comps = np.broadcast_arrays(*[np.asarray(c, dtype=float) for c in x])
    shape = comps[0].shape
    state = torch.from_numpy(np.stack([c.reshape(-1) for c in comps], -1))

    def back(v):
        if isinstance(v, torch.Tensor):
            v = v.detach().cpu().double().numpy()
        return np.broadcast_to(np.asarray(v, dtype=float).reshape(-1),
                               (state.shape[0],)).reshape(shape)

    return state, back


def _columns(u, n: int, m: int, state) -> torch.Tensor:
    """An optimal input as ``(n, m)`` (a class may return ``(n,)``, ``(n, m)`` or a number)."""
    u = torch.as_tensor(u, dtype=state.dtype)
    if u.ndim <= 1 and u.numel() in (1, n) and m == 1 or u.ndim == 0:
        u = u.reshape(-1, 1).expand(n, m)
    return u.reshape(n, m)


# -- the probes: what the class is, found by calling it ---------------------------------------
def _call(system, method: str, *args):
    try:
        return getattr(system.dyn, method)(*args)
    except NotImplementedError:
        raise
    except BaseException as exc:  # noqa: BLE001 - the user's code
        if isinstance(exc, KeyboardInterrupt):
            raise
        raise UsageError(f"--dynamics: {system.class_name}.{method} raised "
                         f"{type(exc).__name__}: {exc} at its first call (on states of its "
                         "state_test_range); fix the class") from None


def _probe(system) -> dict[str, Any]:
    where = f"--dynamics {system.dynamics_file}"
    user = import_dynamics(system.dynamics_file)
    if user.source != system.source:
        raise UsageError(f"{where}: the file changed since the run loaded it; run again")
    dyn, _ = build_dynamics(user, system.class_name, dict(system.arguments), where)
    out: dict[str, Any] = {"dyn": dyn}
    object.__setattr__(system, "dyn", dyn)
    n = getattr(dyn, "state_dim", None)
    try:
        ranges = [tuple(float(v) for v in r) for r in dyn.state_test_range()]
    except Exception as exc:  # noqa: BLE001 - the user's code
        raise UsageError(f"{where}: {system.class_name}.state_test_range() failed: "
                         f"{type(exc).__name__}: {exc}") from None
    if not isinstance(n, int) or len(ranges) != n or any(len(r) != 2 or not r[0] < r[1]
                                                           for r in ranges):
        raise UsageError(f"{where}: {system.class_name}.state_test_range() gives {ranges!r}, "
                         f"not one [lo, hi] per axis of its state_dim {n!r}")
    mode = getattr(dyn, "set_mode", None)
    if mode not in MODES:
        raise UsageError(f"{where}: {system.class_name}.set_mode is {mode!r}; reachbench "
                         f"verifies {' and '.join(MODES)} classes")
    lo, hi = np.array([r[0] for r in ranges]), np.array([r[1] for r in ranges])
    out.update(_domain=Box(tuple(lo), tuple(hi)), mode=mode, name=system.class_name,
               axis_names=tuple(getattr(dyn, "state_labels", None) or
                                (f"x{i + 1}" for i in range(n))),
               description=f"{system.class_name} of {system.dynamics_file} (the user's "
                           "DeepReach class, adapted; Lax-Friedrichs bounds "
                           + (f"estimated x {system.dissipation_factor:g})"
                              if not callable(getattr(dyn, "dissipation_bounds", None))
                              else "the class's own)"))
    object.__setattr__(system, "axis_names", out["axis_names"])
    rng = np.random.default_rng(0)
    x = torch.from_numpy(lo + (hi - lo) * rng.random((PROBE_STATES, n)))
    out["periodic_axes"] = _periodic(system, x, hi - lo)
    units = torch.cat([torch.eye(n), -torch.eye(n)]).double()
    costates = [units[k].expand(x.shape[0], n) for k in range(2 * n)]
    costates.append(torch.from_numpy(rng.normal(size=(x.shape[0], n))))
    costates.append(-costates[-1])  # the pair +-p finds a ball's centre
    boxes, sets, played = [], [], []
    for which, method, dim_attr in ((0, "optimal_control", "control_dim"),
                                    (1, "optimal_disturbance", "disturbance_dim")):
        m = int(getattr(dyn, dim_attr, 0) or 0)
        if m == 0:
            boxes.append(Box((), ()))
            sets.append(boxes[-1])
            played.append([x.new_zeros(x.shape[0], 0)] * len(costates))
            continue
        inputs = [_columns(_call(system, method, x, p), x.shape[0], m, x) for p in costates]
        allu = torch.cat(inputs)
        ball = _ball_of(inputs[-2], inputs[-1])
        sets.append(ball or Box(tuple(allu.min(0).values.tolist()),
                                tuple(allu.max(0).values.tolist())))
        boxes.append(ball.box if ball else sets[-1])
        played.append(inputs)
    out["_boxes"], out["_sets"] = tuple(boxes), tuple(sets)
    # before the dsdt/boundary_fn probe: a boundary_fn calling a missing avoid_fn is named so
    out["_reach_avoid"] = reach_avoid_probe(system, x, _call, where)
    if out["_reach_avoid"]:
        out["description"] += "; reach-avoid: target reach_fn, obstacle -avoid_fn"
    f = _call(system, "dsdt", x, played[0][-1], played[1][-1])
    l = _call(system, "boundary_fn", x)
    if tuple(getattr(f, "shape", ())) != (x.shape[0], n) or \
            tuple(getattr(l, "shape", ())) != (x.shape[0],):
        raise UsageError(f"{where}: {system.class_name}.dsdt/boundary_fn return shapes "
                         f"{tuple(getattr(f, 'shape', ()))}/{tuple(getattr(l, 'shape', ()))} for "
                         f"{x.shape[0]} states; expected ({x.shape[0]}, {n}) and ({x.shape[0]},)")
    try:
        _call(system, "hamiltonian", x, costates[-1])
        out["_own_hamiltonian"] = True
    except NotImplementedError:
        out["_own_hamiltonian"] = False
    out["_estimated"] = not callable(getattr(dyn, "dissipation_bounds", None))
    object.__setattr__(system, "_boxes", out["_boxes"])
    a = _estimated(system, x) if out["_estimated"] else _call(system, "dissipation_bounds", x)
    if tuple(getattr(a, "shape", ())) != (x.shape[0], n):
        raise UsageError(f"{where}: {system.class_name}.dissipation_bounds returns shape "
                         f"{tuple(getattr(a, 'shape', ()))} for {x.shape[0]} states; expected "
                         f"({x.shape[0]}, {n})")
    out["alpha_max"] = tuple(float(v) for v in a.abs().max(0).values)  # what the notes show
    return out


def _ball_of(plus: torch.Tensor, minus: torch.Tensor) -> Ball | None:
    """The :class:`Ball` the optimal inputs ``plus = u*(p)``, ``minus = u*(-p)`` (``(N, m)``)
    lie on, or ``None``.

    A ball's optimum is ``c -+ r s / |s|`` (``s = B^T p``): the midpoint of the pair is the
    centre and each lies at ``r`` from it. Bang-bang inputs of a box lie at one distance
    from its centre too, but on its corners: a set whose every input sits on a corner is
    left a box; so are a centre or radius that change with the state.
    """
    if plus.shape[1] < 2 or not (torch.isfinite(plus).all() and torch.isfinite(minus).all()):
        return None
    centre = 0.5 * (plus + minus)
    c = centre.mean(0)
    dev = (plus - c).abs()
    radius = (plus - c).norm(dim=1)
    r = float(radius.max())
    tol = 1e-7 * (1.0 + r + float(c.abs().max()))
    if r <= tol or float((centre - c).abs().max()) > tol or float(radius.min()) < r - tol:
        return None
    if bool(((dev - dev.max(0).values).abs() <= tol).all()):  # every input on a corner
        return None
    return Ball(tuple(c.tolist()), r)


def _periodic(system, x: torch.Tensor, widths: np.ndarray) -> tuple[int, ...]:
    """The axes on which the class's ``equivalent_wrapped_state`` undoes a shift by the width."""
    base = _call(system, "equivalent_wrapped_state", x.clone())
    found = []
    for i, w in enumerate(widths):
        shifted = x.clone()
        shifted[:, i] += float(w)
        back = _call(system, "equivalent_wrapped_state", shifted)
        if torch.allclose(back, base, rtol=0, atol=1e-9 * (1 + float(w))):
            found.append(i)
    return tuple(found)


def _estimated(system, state: torch.Tensor) -> torch.Tensor:
    """``factor x max |dsdt_i(x, u, d)|`` per state, over every pairing of the optimal control
    and disturbance of the ``+-`` unit costates (``(N, n)``)."""
    n = state.shape[1]
    units = torch.cat([torch.eye(n), -torch.eye(n)]).to(state.dtype)
    probes = [units[k].expand(state.shape[0], n) for k in range(2 * n)]
    us = [system._optimal_t(state, p, 0) for p in probes]
    ds = [system._optimal_t(state, p, 1) for p in probes] if system._boxes[1].dim else us[:1]
    best = torch.zeros_like(state)
    for u, d in itertools.product(us, ds):
        if not system._boxes[1].dim:
            d = state.new_zeros(state.shape[0], 0)
        best = torch.maximum(best, system.dyn.dsdt(state, u, d).abs())
    return system.dissipation_factor * best


def adapted_system(dynamics: str, class_name: str, arguments: dict[str, Any],
                   horizon: float, dissipation_factor: float = SAFETY) -> DeepReachSystem:
    """The :class:`DeepReachSystem` of ``class_name`` in ``dynamics`` (a checkout or a file).

    Raises
    ------
    UsageError
        One line for anything the class or its file gets wrong (see the module docstring).
    """
    user = import_dynamics(dynamics)
    plain = tuple(sorted((k, _plain(v)) for k, v in arguments.items()))
    system = DeepReachSystem(str(user.path), class_name, plain, user.source,
                             float(dissipation_factor), float(horizon))
    try:
        system.validate()
    except ValueError as exc:
        raise UsageError(f"--dynamics: {exc}") from None
    if not math.isfinite(horizon):
        raise UsageError(f"--horizon {horizon}: must be finite")
    return system


#: The fields :meth:`DeepReachSystem.spec` holds (what a dask worker re-creates it from).
SPEC_FIELDS = ("dynamics_file", "class_name", "arguments", "source", "dissipation_factor",
               "horizon")


def from_spec(spec: dict[str, Any]) -> DeepReachSystem:
    """The :class:`DeepReachSystem` of :meth:`~DeepReachSystem.spec` (lists back to tuples).

    The user's ``dynamics.py`` is imported here as in the process that loaded it
    (:func:`~.user_module.import_dynamics`, the checkout's root importable during the
    import only) and must have the same source.

    Raises
    ------
    UsageError
        One line: the file is not at that path here, its source differs, or the class fails.
    """
    fields = dict(spec)
    fields["arguments"] = tuple((str(k), _plain(v)) for k, v in fields["arguments"])
    return DeepReachSystem(**fields)


def _plain(value: Any) -> Any:
    return tuple(value) if isinstance(value, list) else value
