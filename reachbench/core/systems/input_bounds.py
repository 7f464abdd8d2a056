"""Input bounds that depend on the state: the arithmetic every consumer shares.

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
"""

from __future__ import annotations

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
