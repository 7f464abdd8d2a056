"""Input sets: state-dependent box bounds and balls, the arithmetic every consumer shares.

A control-affine system's inputs lie in a box ``[lo(x), hi(x)]`` that may change
with the state (:meth:`~reachbench.core.systems.base.ControlAffineSystem.control_bounds`).
The typical case is a *state limit* enforced through the input that drives it: a
speed ``v`` limited to ``[v_min, v_max]`` with ``dv/dt = a`` cannot be pushed
further at a limit, so at ``v >= v_max`` the acceleration's upper bound drops to
``min(hi, 0)`` and at ``v <= v_min`` its lower bound rises to ``max(lo, 0)``
(:func:`rate_limited`). Inside the limits the box is the constant one.

The Hamiltonian, the optimal inputs, the dissipation bounds, the grid kernels and
the rollouts all read the same ``(centre, radius)`` pair of each input at each
state (:func:`centre_radius`); a bound that does not depend on the state stays a
plain float, so constant boxes cost nothing extra anywhere.

A player may instead draw its input from a :class:`Ball` ``{u : ||u - c|| <= r}`` (a
thrust disc): :func:`ball_term`, :func:`ball_optimum` and :func:`ball_alpha` give its
share of the Hamiltonian, its optimal input and its dissipation bound in closed form.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any


def _is_const(v: Any) -> bool:
    return isinstance(v, (int, float))


def rate_limited(value: Any, low: float, high: float, lo: float, hi: float, xp: Any) -> tuple[Any, Any]:
    """Bounds ``(lo', hi')`` of the input that is the rate of a state component limited
    to ``[low, high]``.

    At ``value <= low`` the input may not be negative (``lo' = max(lo, 0)``), at
    ``value >= high`` not positive (``hi' = min(hi, 0)``); elsewhere ``(lo, hi)``.
    The comparisons include the limits themselves, so a grid node placed on a limit
    is masked, and a state an Euler step carried beyond it is pushed back or held.

    Parameters
    ----------
    value : array, tensor or float
        The limited state component.
    low, high : float
        The limits, ``low < high``.
    lo, hi : float
        The input's constant bounds, ``lo <= hi``.
    xp : module
        ``numpy`` or ``torch`` (anything with ``where`` and ``zeros_like``).

    Returns
    -------
    tuple
        ``(lo', hi')``, arrays shaped like ``value`` (plain floats for a float).
    """
    low_lo, high_hi = max(lo, 0.0), min(hi, 0.0)
    if _is_const(value):
        return (low_lo if value <= low else lo), (high_hi if value >= high else hi)
    # zeros_like keeps the dtype and device: a bare float in torch.where would come
    # back in torch's default (float32) precision
    zero = xp.zeros_like(value)
    return (xp.where(value <= low, zero + low_lo, zero + lo),
            xp.where(value >= high, zero + high_hi, zero + hi))


def centre_radius(lo: Any, hi: Any) -> tuple[Any, Any]:
    """``((lo + hi) / 2, (hi - lo) / 2)``: the box's centre and half-width.

    A maximiser of ``s * u`` over ``[lo, hi]`` plays ``centre + radius * sign(s)`` and
    earns ``s * centre + radius * |s|``.
    """
    return 0.5 * (lo + hi), 0.5 * (hi - lo)


def magnitude(lo: Any, hi: Any, xp: Any) -> Any:
    """``max(|lo|, |hi|)``, the largest ``|u|`` in the box (for dissipation bounds).

    Written as ``|centre| + radius`` for arrays (equal for ``lo <= hi``), which needs
    only ``abs``: ``xp.maximum`` of a tensor and a float is not defined in torch.
    """
    if _is_const(lo) and _is_const(hi):
        return max(abs(lo), abs(hi))
    c, r = centre_radius(lo, hi)
    return (abs(c) if _is_const(c) else xp.abs(c)) + r


@dataclass(frozen=True)
class Box:
    """An axis-aligned box ``[lo, hi]``; zero-dimensional boxes mean "no input"."""

    lo: tuple[float, ...]
    hi: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, "lo", tuple(float(v) for v in self.lo))
        object.__setattr__(self, "hi", tuple(float(v) for v in self.hi))
        if len(self.lo) != len(self.hi):
            raise ValueError(f"Box bounds differ in length: lo={self.lo}, hi={self.hi}")
        for a, b in zip(self.lo, self.hi):
            if not a <= b:
                raise ValueError(f"Box needs lo <= hi, got lo={self.lo}, hi={self.hi}")

    @property
    def dim(self) -> int:
        return len(self.lo)

    @property
    def center(self) -> tuple[float, ...]:
        return tuple(0.5 * (a + b) for a, b in zip(self.lo, self.hi))

    @property
    def radius(self) -> tuple[float, ...]:
        return tuple(0.5 * (b - a) for a, b in zip(self.lo, self.hi))

    @property
    def magnitude(self) -> tuple[float, ...]:
        """Largest absolute value per axis, ``max(|lo|, |hi|)``."""
        return tuple(max(abs(a), abs(b)) for a, b in zip(self.lo, self.hi))


@dataclass(frozen=True)
class Ball:
    """The Euclidean ball ``{u : ||u - centre|| <= radius}`` of one player's inputs.

    A system declares it as its ``control_set`` (or ``disturbance_set``) and its
    bounding box (:attr:`box`) as its ``control_box``, the hull that speed bounds and
    samplers read.
    """

    centre: tuple[float, ...]
    radius: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "centre", tuple(float(v) for v in self.centre))
        object.__setattr__(self, "radius", float(self.radius))
        if not self.centre:
            raise ValueError("Ball needs at least one input (a centre of length >= 1)")
        if not (math.isfinite(self.radius) and self.radius >= 0):
            raise ValueError(f"Ball needs a finite radius >= 0, got {self.radius!r}")
        if not all(math.isfinite(c) for c in self.centre):
            raise ValueError(f"Ball needs a finite centre, got {self.centre}")

    @property
    def dim(self) -> int:
        return len(self.centre)

    @property
    def box(self) -> Box:
        """The bounding box ``centre +/- radius`` per axis."""
        return Box(tuple(c - self.radius for c in self.centre),
                   tuple(c + self.radius for c in self.centre))


def _norm(values: Sequence[Any], xp: Any) -> Any:
    """``sqrt(sum v_j^2)``, with a finite gradient at 0 in torch (0 there, not NaN).

    ``sqrt`` has an infinite slope at 0, and autograd multiplies it by the zero
    slope of the square: NaN. Taking the root of 1 where the sum is 0 keeps every
    branch finite, and the selected value is 0 there.
    """
    sq: Any = 0.0
    for v in values:
        sq = sq + v * v
    if _is_const(sq):
        return math.sqrt(sq)
    positive = sq > 0
    return xp.where(positive, xp.sqrt(xp.where(positive, sq, sq * 0 + 1)), sq * 0)


def ball_term(switching: Sequence[Any], ball: Ball, sign: float, xp: Any) -> Any:
    """``ext_{u in ball} s . u = s . c + sign * r * ||s||`` (``sign`` +1: a maximiser).

    ``s = G^T p`` is the player's switching vector (one entry per input).
    """
    total: Any = 0.0
    for s_j, c_j in zip(switching, ball.centre):
        if c_j != 0:
            total = total + s_j * c_j
    return total + sign * ball.radius * _norm(switching, xp)


def ball_optimum(switching: Sequence[Any], ball: Ball, sign: float, xp: Any) -> tuple:
    """``c + sign * r * s / ||s||``, the point of the sphere that attains :func:`ball_term`.

    Where ``s = 0`` every input of the ball does equally well; the centre is played
    there (as a box player plays its box's centre at a zero switching value).
    """
    n = _norm(switching, xp)
    if _is_const(n):
        scale = 0.0 if n == 0 else sign * ball.radius / n
    else:
        scale = xp.where(n > 0, sign * ball.radius / xp.where(n > 0, n, n * 0 + 1), n * 0)
    return tuple(c_j + scale * s_j for s_j, c_j in zip(switching, ball.centre))


def ball_alpha(row: Sequence[Any], ball: Ball, xp: Any) -> Any:
    """``sum_j |G_ij| |c_j| + r ||G_i||``: a bound on this player's share of ``|dH/dp_i|``.

    The share is ``(G c)_i + sign * r * G_i . s / ||s||`` (``s = G^T p``, ``G_i`` the
    ``i``-th row); ``|G_i . s / ||s||| <= ||G_i||`` by Cauchy-Schwarz, for every ``p``.
    Where ``s = 0`` the Hamiltonian has a kink, and its generalised gradient is a
    convex combination of these limits, so the same bound holds there.
    """
    a: Any = 0.0
    for g, c in zip(row, ball.centre):
        if c != 0:
            a = a + (abs(g) if _is_const(g) else xp.abs(g)) * abs(c)
    return a + ball.radius * _norm(row, xp)


def ball_draws(ball: Ball, n: int, rng: Any, surface: bool = False) -> tuple:
    """``n`` points uniform in ``ball`` (on its sphere with ``surface``), one array per input.

    A normal vector's direction is uniform on the sphere; a radius ``r * U^(1/m)``
    makes the point uniform in the ``m``-ball (the volume inside radius ``s`` grows as
    ``s^m``).
    """
    import numpy as np

    z = rng.normal(size=(ball.dim, n))
    z /= np.maximum(np.linalg.norm(z, axis=0), 1e-300)
    scale = ball.radius if surface else ball.radius * rng.random(n) ** (1.0 / ball.dim)
    return tuple(c + scale * z_j for c, z_j in zip(ball.centre, z))
