"""numba kernels for rollouts: a grid value function's gradient (and value) between two saved times.

The rollout loop queries ``grad V(x, tau)`` once per Euler step at every state.
:meth:`reachbench.core.value.ValueFunction.gradient` does that with two interpolations
(one per bracketing time slice) and a blend; this kernel does both slices in
one pass over the same cell, which halves the index arithmetic. It reproduces
``ValueFunction.gradient(x, tau, outside="clamp")``: the multilinear blend of
nodal central differences (one-sided at non-periodic edges), linear in time.

Imported lazily by :mod:`reachbench.evaluation.rollouts.simulation`, so ``import reachbench`` stays free of numba.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from reachbench.core.interpolation import _strides


@nb.njit(cache=True, inline="always")
def _cell(xq, lo, h, n, periodic):
    """Lower node index and weight of ``xq`` on one axis (clamped to the box)."""
    t = (xq - lo) / h
    if periodic:
        t = t - np.floor(t / n) * n
        i0 = int(np.floor(t))
        if i0 >= n:  # rounding at the seam
            i0 = n - 1
        return i0, t - i0
    t = min(max(t, 0.0), n - 1.0)
    i0 = min(int(np.floor(t)), n - 2)
    return i0, t - i0


@nb.njit(cache=True, inline="always")
def _diff(va, vb, theta, base, i, n, s, h, periodic):
    """Central difference of ``(1 - theta) va + theta vb`` at flat ``base`` along one axis."""
    if periodic:
        up = base + ((1 - n) * s if i == n - 1 else s)
        dn = base + ((n - 1) * s if i == 0 else -s)
        scale = 0.5 / h
    elif i == 0:
        up, dn, scale = base + s, base, 1.0 / h
    elif i == n - 1:
        up, dn, scale = base, base - s, 1.0 / h
    else:
        up, dn, scale = base + s, base - s, 0.5 / h
    da = va[up] - va[dn]
    if theta == 0.0:
        return da * scale
    return ((1.0 - theta) * da + theta * (vb[up] - vb[dn])) * scale


@nb.njit(cache=True)
def _gradient_at(k, va, vb, theta, shape, strides, lo, h, periodic, xs, out, i0, w):
    """The gradient at state ``xs[k]`` into ``out[k]``; ``i0[k]``, ``w[k]`` are scratch rows
    (allocated once per call: a per-point allocation would cost more than the arithmetic)."""
    nd = shape.shape[0]
    for d in range(nd):
        i0[k, d], w[k, d] = _cell(xs[k, d], lo[d], h[d], shape[d], periodic[d])
    for a in range(nd):
        out[k, a] = 0.0
    for corner in range(1 << nd):
        weight = 1.0
        base = 0
        for d in range(nd):
            up = (corner >> d) & 1
            j = i0[k, d] + up
            if j >= shape[d]:
                j = 0  # periodic wrap
            base += j * strides[d]
            weight *= w[k, d] if up else 1.0 - w[k, d]
        if weight == 0.0:
            continue
        for a in range(nd):
            j = i0[k, a] + ((corner >> a) & 1)
            if j >= shape[a]:
                j = 0
            out[k, a] += weight * _diff(va, vb, theta, base, j, shape[a], strides[a], h[a],
                                        periodic[a])


@nb.njit(cache=True, parallel=True, error_model="numpy")
def gradient_between(va, vb, theta, shape, lo, h, periodic, xs, out):
    """``out[k] = grad((1 - theta) Va + theta Vb)(xs[k])`` for flat C-order slices ``va``, ``vb``."""
    strides = _strides(shape)
    i0 = np.empty(xs.shape, np.int64)
    w = np.empty(xs.shape)
    for k in nb.prange(xs.shape[0]):
        _gradient_at(k, va, vb, theta, shape, strides, lo, h, periodic, xs, out, i0, w)


@nb.njit(cache=True, error_model="numpy")
def gradient_between_serial(va, vb, theta, shape, lo, h, periodic, xs, out):
    """:func:`gradient_between` on one thread: small batches, where waking threads costs more."""
    strides = _strides(shape)
    i0 = np.empty(xs.shape, np.int64)
    w = np.empty(xs.shape)
    for k in range(xs.shape[0]):
        _gradient_at(k, va, vb, theta, shape, strides, lo, h, periodic, xs, out, i0, w)


@nb.njit(cache=True)
def _value_at(k, va, vb, theta, shape, strides, lo, h, periodic, xs, out, i0, w):
    """``(1 - theta) Va + theta Vb`` at state ``xs[k]`` into ``out[k]`` (scratch rows as
    :func:`_gradient_at`): the corners and products of
    :func:`reachbench.core.interpolation.interp_value`, in its order, on both slices."""
    nd = shape.shape[0]
    for d in range(nd):
        i0[k, d], w[k, d] = _cell(xs[k, d], lo[d], h[d], shape[d], periodic[d])
    acc_a = 0.0
    acc_b = 0.0
    for corner in range(1 << nd):
        weight = 1.0
        base = 0
        for d in range(nd):
            up = (corner >> d) & 1
            j = i0[k, d] + up
            if j >= shape[d]:
                j = 0  # periodic wrap
            base += j * strides[d]
            weight *= w[k, d] if up else 1.0 - w[k, d]
        acc_a += weight * va[base]
        if theta != 0.0:
            acc_b += weight * vb[base]
    out[k] = acc_a if theta == 0.0 else (1.0 - theta) * acc_a + theta * acc_b


@nb.njit(cache=True, parallel=True, error_model="numpy")
def value_between(va, vb, theta, shape, lo, h, periodic, xs, out):
    """``out[k] = ((1 - theta) Va + theta Vb)(xs[k])``, the state clamped to the box: the
    numbers of ``ValueFunction.value(x, tau, outside="clamp")``, without its per-point
    allocations (a bound's controller asks every member's value at every step)."""
    strides = _strides(shape)
    i0 = np.empty(xs.shape, np.int64)
    w = np.empty(xs.shape)
    for k in nb.prange(xs.shape[0]):
        _value_at(k, va, vb, theta, shape, strides, lo, h, periodic, xs, out, i0, w)


@nb.njit(cache=True, error_model="numpy")
def value_between_serial(va, vb, theta, shape, lo, h, periodic, xs, out):
    """:func:`value_between` on one thread (small batches)."""
    strides = _strides(shape)
    i0 = np.empty(xs.shape, np.int64)
    w = np.empty(xs.shape)
    for k in range(xs.shape[0]):
        _value_at(k, va, vb, theta, shape, strides, lo, h, periodic, xs, out, i0, w)


#: Below this many states a step runs on one thread.
PARALLEL_MIN = 20_000


def grid_args(grid):
    """The grid description the kernel takes: shape, lo, spacings, periodic flags."""
    return (np.asarray(grid.shape, np.int64), np.asarray(grid.lo, np.float64),
            np.asarray(grid.spacings, np.float64), np.asarray(grid.periodic, np.bool_))
