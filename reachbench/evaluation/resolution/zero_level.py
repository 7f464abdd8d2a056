"""Points on the zero level of a grid function, with surface weights, and values there.

The zero level is where verdicts are made (a state's side of the BRT boundary), so a
reference's error bar is checked there, at points as an analytic check samples them:

* :func:`zero_level_points`: where ``V`` changes sign along a grid edge, the crossing
  by linear interpolation (any dimension, periodic axes wrap). A crossing on an edge
  along axis ``k`` stands for the area ``prod_{j != k} h_j |n_k|`` (``n`` the unit
  normal): crossings on axis-``k`` edges have density ``|n_k| / prod_{j != k} h_j``
  per unit area, so the weights sum to the area (length in 2-D, count in 1-D) and
  weighted means are surface means, with no division by a small ``|n_k|``.
* :func:`lagrange_at`: tensor-product Lagrange interpolation (4 points per axis:
  O(h**4) where the function is smooth) at scattered points.
* :func:`zero_level_error`: the Richardson estimate of a reference's error there, from
  one or two coarser solves, with the order observed on three levels where it is
  reliable and the kinks' worst-case rate 0.5 where it is not (see its docstring).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from reachbench.core.grid import Grid


def zero_level_points(values: np.ndarray, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """Sign changes of ``values`` along the edges of ``grid``, and their area weights.

    Parameters
    ----------
    values : numpy.ndarray
        A function on the grid's nodes (grid shape).
    grid : Grid

    Returns
    -------
    points : numpy.ndarray
        ``(N, ndim)`` crossings (periodic coordinates in the grid's range).
    weights : numpy.ndarray
        ``(N,)`` surface weights (see the module docstring); empty without a crossing.
    """
    values = np.asarray(values, dtype=float)
    if values.shape != grid.shape:
        raise ValueError(f"values of shape {values.shape} on a grid of shape {grid.shape}")
    h = np.asarray(grid.spacings, dtype=float)
    slope = np.stack(_gradient(values, grid)) if grid.ndim > 1 else None
    inside = values <= 0
    points, weights = [], []
    for k in range(grid.ndim):
        other = np.roll(values, -1, axis=k)
        cross = inside != np.roll(inside, -1, axis=k)
        if not grid.periodic[k]:  # the last node has no edge beyond it
            cross[(slice(None),) * k + (-1,)] = False
        idx = np.argwhere(cross)
        a, b = values[cross], other[cross]
        frac = a / (a - b)
        x = np.asarray(grid.lo, dtype=float) + idx * h
        x[:, k] += frac * h[k]
        if grid.periodic[k]:
            span = grid.hi[k] - grid.lo[k]
            x[:, k] = grid.lo[k] + np.mod(x[:, k] - grid.lo[k], span)
        if slope is None:
            w = np.ones(len(x))
        else:  # the unit normal, linear between the edge's two nodes
            nxt = tuple(np.roll(s, -1, axis=k)[cross] for s in slope)
            g = np.stack([(1 - frac) * s[cross] + frac * t for s, t in zip(slope, nxt)], 1)
            norm = np.linalg.norm(g, axis=1)
            n_k = np.abs(g[:, k]) / np.where(norm > 0, norm, 1.0)
            w = np.prod(np.delete(h, k)) * np.where(norm > 0, n_k, 1.0)
        points.append(x)
        weights.append(w)
    return np.concatenate(points), np.concatenate(weights)


def _gradient(values: np.ndarray, grid: Grid) -> list[np.ndarray]:
    """Central differences (one-sided at a non-periodic edge, wrapped on a periodic axis)."""
    out = []
    for k, (h, per) in enumerate(zip(grid.spacings, grid.periodic)):
        if per:
            out.append((np.roll(values, -1, axis=k) - np.roll(values, 1, axis=k)) / (2 * h))
        else:
            out.append(np.gradient(values, h, axis=k))
    return out


def lagrange_at(values: np.ndarray, grid: Grid, points: np.ndarray, width: int = 4) -> np.ndarray:
    """``values`` on ``grid`` interpolated at ``points`` (``(N, ndim)``), ``width`` nodes per axis.

    Near a non-periodic edge the stencil is one-sided (never reads beyond the domain);
    points outside the domain are extrapolated from the edge stencil.

    Returns
    -------
    numpy.ndarray
        ``(N,)`` interpolated values.
    """
    values = np.asarray(values, dtype=float)
    points = np.asarray(points, dtype=float).reshape(-1, grid.ndim)
    per_axis = [_stencil(n, lo, h, per, points[:, d], width)
                for d, (n, lo, h, per) in enumerate(zip(grid.shape, grid.lo, grid.spacings,
                                                        grid.periodic))]
    out = np.zeros(len(points))
    for corner in np.ndindex(*(nodes.shape[1] for nodes, _ in per_axis)):
        idx = tuple(nodes[:, c] for (nodes, _), c in zip(per_axis, corner))
        weight = np.prod([w[:, c] for (_, w), c in zip(per_axis, corner)], axis=0)
        out += weight * values[idx]
    return out


def _stencil(n: int, lo: float, h: float, periodic: bool, targets: np.ndarray, width: int):
    """Node indices and Lagrange weights of ``width`` nodes around each target, on one axis."""
    width = min(width, n)
    t = (targets - lo) / h
    start = np.floor(t).astype(int) - (width // 2 - 1)
    if not periodic:  # one-sided at the edges: never read beyond the domain
        start = np.clip(start, 0, n - width)
    j = np.arange(width)
    nodes = start[:, None] + j  # unwrapped, so that positions are consecutive
    weights = np.ones(nodes.shape)
    for k in range(width):  # w_j = prod_{k != j} (t - x_k) / (x_j - x_k), x_j - x_k = j - k
        others = j != k
        weights[:, others] *= (t - nodes[:, k])[:, None] / (j[others] - k)
    return (nodes % n if periodic else nodes), weights


#: Lowest observed order trusted on the zero level, and the cap (WENO5's formal order).
TRUSTED_ORDER, MAX_ORDER = 2.0, 5.0
#: Weighted correlation of the two level differences needed to trust an order.
MIN_CORRELATION = 0.8
#: Order where none is trusted: the Crandall-Lions rate, the slowest at a kink; and its
#: safety factor: Roache's three-grid value, the order being the slowest already.
FALLBACK_ORDER, FALLBACK_SAFETY = 0.5, 1.25


@dataclass(frozen=True)
class ZeroLevelError:
    """The Richardson estimate at the points of a fine solution's zero level.

    Attributes
    ----------
    rms, max : float
        Estimated surface RMS and largest error of the fine solution there.
    points : int
        Crossings sampled.
    order : float
        Order used (for the RMS and the maximum).
    observed, correlation : float
        Order observed on three levels and the weighted correlation of the two level
        differences (``nan`` with one coarse level).
    reliable : bool
        Whether the observed order was used.
    method : str
        How the estimate was made, in words.
    """

    rms: float
    max: float
    points: int
    order: float
    observed: float
    correlation: float
    reliable: bool
    method: str


def zero_level_error(fine: np.ndarray, grid: Grid, coarse: Sequence[np.ndarray],
                     grids: Sequence[Grid], ratios: Sequence[float], safety: float = 1.5,
                     fallback_safety: float = FALLBACK_SAFETY) -> ZeroLevelError:
    """Estimated error of ``fine`` at the points of its own zero level.

    Every solution is interpolated (4-point Lagrange) at the crossings of
    :func:`zero_level_points`, as an analytic check samples a reference; ``d_1``
    (fine minus first coarse) and ``d_2`` (first minus second coarse) are the level
    differences there, ``RMS`` the surface-weighted root mean square.

    * Order: observed from ``RMS(d_1)`` and ``RMS(d_2)``, and used only when it is
      reliable: the differences are proportional point by point (weighted
      correlation at least ``MIN_CORRELATION``: one error term dominates) and the
      order is at least ``TRUSTED_ORDER`` (a zero level resolved beyond the kinks, as
      on advection2d, where WENO5 observes 4.3); it is capped at ``MAX_ORDER``. An
      order observed below 2 cannot be told from a mixture of a fast smooth term and
      a slow term at the kinks, which takes over under refinement: on Air3D (WENO5)
      45/68/101 nodes observe 1.36 (1.20 on 68/101/151), where the error on the
      analytic barrier falls at 0.3 to 0.6 (0.8 on the issue's sample) from 101 to
      151 nodes.
      Otherwise the order is ``FALLBACK_ORDER`` (conservative) with ``fallback_safety``,
      and the method says why:
      on integrator2d the differences are anti-correlated (-0.45, -0.62: the error
      changes erratically where kinks fall between nodes).
    * RMS ``F_s RMS(d_1) / (r**p - 1)``; maximum ``F_s max|d_1| / (r**p - 1)``.
      On Air3D (WENO5, 101^3 / 151^3) this is 1.90x / 1.23x the RMS on the analytic
      barrier sheet, 2.0x / 1.55x its maximum (``benchmarks/bench_zero_level.py``);
      with ``F_s = 1.5`` in the fallback the RMS bar was 3.1x on 101^3 against the
      sheet without its points that are not on the zero level (their ``|V_h|`` stays
      put on 101^3, 151^3 and 201^3).

    Parameters
    ----------
    fine : numpy.ndarray
        The reference's values on ``grid``.
    grid : Grid
        The reference's grid.
    coarse, grids : sequence
        One or two coarser solutions' values and grids, finest first.
    ratios : sequence of float
        Spacing ratio of each coarse grid to ``grid`` (increasing).
    safety, fallback_safety : float
        Safety factor ``F_s`` with an observed order, and with ``FALLBACK_ORDER``.

    Returns
    -------
    ZeroLevelError
        ``nan`` estimates when ``fine`` has no sign change.
    """
    points, weights = zero_level_points(fine, grid)
    if not len(points):
        return ZeroLevelError(math.nan, math.nan, 0, math.nan, math.nan, math.nan, False,
                              "no zero level on the grid")
    levels = [lagrange_at(fine, grid, points)]
    levels += [lagrange_at(v, g, points) for v, g in zip(coarse, grids)]
    diffs = [a - b for a, b in zip(levels, levels[1:])]
    sums = [float(np.sum(weights * d**2)) for d in diffs]
    rms = [math.sqrt(t / float(np.sum(weights))) for t in sums]
    observed = corr = math.nan
    if len(diffs) == 2:
        if rms[1] > rms[0]:
            observed = _observed_order(rms[0], rms[1], ratios[0], ratios[1])
        if sums[0] > 0 and sums[1] > 0:
            corr = float(np.sum(weights * diffs[0] * diffs[1])) / math.sqrt(sums[0] * sums[1])
    reliable = corr >= MIN_CORRELATION and observed >= TRUSTED_ORDER
    f = safety
    if reliable:
        p = min(observed, MAX_ORDER)
        how = (f"order {p:.3g} (observed {observed:.3g} on three levels, differences "
               f"correlated {corr:.2f}: reliable; at most {MAX_ORDER:g})")
    else:
        if len(diffs) == 1:
            why = "one coarse level"
        else:
            why = ("the differences do not shrink with refinement" if math.isnan(observed)
                   else f"observed {observed:.3g}" + (
                       f" < {TRUSTED_ORDER:g}, not told from a kink's rate"
                       if observed < TRUSTED_ORDER else ""))
            why += f", differences correlated {corr:.2f}" + (
                f" < {MIN_CORRELATION:g}" if not corr >= MIN_CORRELATION else "")
        p, f, how = FALLBACK_ORDER, fallback_safety, (
            f"order {FALLBACK_ORDER:g} assumed, the slowest rate at a kink (observed order "
            f"not reliable: {why})")
    r = ratios[0]
    factor = f / (r**p - 1.0)
    return ZeroLevelError(
        rms=factor * rms[0], max=factor * float(np.abs(diffs[0]).max()), points=len(points),
        order=float(p), observed=observed, correlation=corr, reliable=bool(reliable),
        method=(f"Richardson at {len(points)} points on the zero level: {how}, ratio {r:.3g}, "
                f"safety factor {f:g}"))


def _observed_order(d1: float, d2: float, r1: float, r2: float) -> float:
    """``p`` with ``d2 / d1 = (r2**p - r1**p) / (r1**p - 1)``, by bisection on [1e-3, 20]."""
    if d1 == 0.0:
        return float("nan")
    q, lo, hi = d2 / d1, 1e-3, 20.0
    for _ in range(100):  # the right-hand side increases with p
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if (r2**mid - r1**mid) / (r1**mid - 1.0) < q else (lo, mid)
    return 0.5 * (lo + hi)
