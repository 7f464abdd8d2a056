"""The error bar of a grid reference: its own error, estimated from coarser solves.

One or two coarser solutions of the reference's problem (spacing ``r h``) give a
Richardson estimate of the fine solution's error, ``e_f = F_s |V_f - V_c| / (r**p - 1)``.

* Where: at the coarse nodes, the fine solution interpolated there (4-point Lagrange,
  O(h**4)), so that only the more accurate solution carries an interpolation error. At
  the fine nodes the coarse solution's interpolation error (O(h_c**2) if multilinear)
  would exceed a high-order scheme's error and pass for the reference's.
* Order: ``p = 1`` with one coarse grid (monotone schemes are first order, high-order
  ones fall to first order at the kinks that the zero level of a BRT typically holds).
  With two, the order observed on three levels from the RMS differences, clamped to
  ``[0.5, 1]``: it may lower ``p``, never raise it. On kinked problems observed orders
  above 1 come from errors that change erratically with ``h`` (where a kink falls
  between nodes): integrator1d/ENO2 at 201 nodes observes 1.87 where the error fell at
  rate 0.57 between the two finest grids, and would report a quarter of its error.
  Below 0.5 the levels are not asymptotic and ``1 / (r**p - 1)`` explodes.
* Maxima use ``p = 0.5``, the Crandall-Lions max-norm rate of monotone schemes: the
  maximum sits at a kink, where the error falls that slowly (integrator1d: 0.5).
* Safety factor ``F_s = 1.5`` (Roache's grid convergence index uses 1.25 to 3),
  calibrated on the closed forms: in 2-D the largest factor needed was 1.30
  (integrator2d, WENO3, 41 nodes); Air3D against a 3x finer grid needed at most 0.52.
* Ratio ``r``: the smallest per-axis spacing ratio, the conservative choice.
* BRT volume uncertainty: the volume of the fine nodes whose sign the reference cannot
  certify, ``|V_f| <= e_f`` (``e_f`` interpolated linearly). A node on the wrong side
  has ``|V_f| <= |V_f - V|``, so while ``e_f`` bounds the error this bounds the BRT
  error (both sides of the volume split). The net volume change scaled by Richardson
  would not: opposite errors cancel in it (on Air3D: a quarter to a half of the truth).
* Zero level (``zero_level_rms`` / ``_max``): the same Richardson estimate at points
  of the fine solution's zero level, where verdicts are made, with its own order rule
  (:func:`~reachbench.evaluation.resolution.zero_level.zero_level_error`: the observed order
  where reliable, else 0.5). The band averages above are dominated by the smooth
  parts; against the analytic Air3D barrier (101^3 WENO5) the band RMS was 0.74x the
  truth, the zero-level RMS is 1.9x (``benchmarks/bench_zero_level.py``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from reachbench.core.grid import Grid
from reachbench.evaluation.resolution.zero_level import _observed_order, _stencil, zero_level_error

#: Range of the observed order that is used (see the module docstring).
ORDER_RANGE = (0.5, 1.0)
#: Order assumed with a single coarse grid: first order, as at the kinks.
ASSUMED_ORDER = 1.0
#: Order of the maxima: the Crandall-Lions max-norm rate.
MAX_ORDER = 0.5
#: Safety factor on the Richardson estimate.
SAFETY = 1.5
#: Points per axis of the Lagrange interpolation of the fine solution.
STENCIL = 4


@dataclass(frozen=True, eq=False)
class ReferenceUncertainty:
    """Estimated error of a fine grid reference at one time-to-go.

    Attributes
    ----------
    tau : float
        Time-to-go of the estimate.
    value_rms, value_mae, value_max : float
        RMS, mean and largest estimated ``|V_f - V|`` over the domain.
    band_width : float
        Half-width of the band ``|V_f| <= band_width`` around the zero level.
    band_rms, band_mae, band_max, band_points : float, float, float, int
        The same on the band (``nan`` without a node in it), and its coarse nodes.
    brt_volume_pct : float
        The reference's BRT volume (percent of the domain, on its own nodes).
    volume_uncertainty_pct : float
        Volume of its nodes whose sign is uncertain: a bound on its BRT volume error.
    order, max_order : float
        Orders of the RMS, mean and volume estimates, and of the maxima.
    observed_order : float
        Order observed on three levels before clamping (``nan`` with one coarse grid
        or when the fine and coarse solutions agree exactly).
    ratio, safety : float
        Refinement ratio to the first coarse grid; safety factor.
    method : str
        How the estimate was made, in words.
    levels : int
        Coarse solutions used (1 or 2).
    local_error, grid : numpy.ndarray, Grid
        ``e_f`` on the first coarse grid's nodes, and that grid.
    zero_level_rms, zero_level_max : float
        Surface RMS and largest estimated error at the fine solution's zero level
        (``nan`` without one), see :func:`zero_level_error`.
    zero_level_points : int
        Crossings the zero level was sampled at.
    zero_level_order : float
        Order of the zero-level estimates.
    zero_level_observed, zero_level_correlation : float
        Order observed on three levels at the zero level and the correlation of the two
        level differences there (``nan`` with one coarse level).
    zero_level_method : str
        How the zero-level estimate was made, in words.
    """

    tau: float
    value_rms: float
    value_mae: float
    value_max: float
    band_width: float
    band_rms: float
    band_mae: float
    band_max: float
    band_points: int
    brt_volume_pct: float
    volume_uncertainty_pct: float
    order: float
    max_order: float
    observed_order: float
    ratio: float
    safety: float
    method: str
    levels: int
    local_error: np.ndarray
    grid: Grid
    zero_level_rms: float = math.nan
    zero_level_max: float = math.nan
    zero_level_points: int = 0
    zero_level_order: float = math.nan
    zero_level_observed: float = math.nan
    zero_level_correlation: float = math.nan
    zero_level_method: str = "not estimated"

    @property
    def near_zero_rms(self) -> float:
        """The larger of the band and zero-level RMS estimates: what a verdict near the
        zero level can rest on (the band average is dominated by the smooth parts, the
        error concentrates at the zero level's kinks; issue 21)."""
        return _larger(self.band_rms, self.zero_level_rms)

    @property
    def near_zero_max(self) -> float:
        """The larger of the band and zero-level maxima (see :attr:`near_zero_rms`)."""
        return _larger(self.band_max, self.zero_level_max)

    def metrics(self) -> dict[str, tuple[float, str]]:
        """``{metric name: (value, unit)}`` of the reference, for metric rows."""
        return {
            "reference_value_rms": (self.value_rms, ""),
            "reference_value_max": (self.value_max, ""),
            "reference_band_rms": (self.band_rms, ""),
            "reference_band_max": (self.band_max, ""),
            "reference_volume_uncertainty_pct": (self.volume_uncertainty_pct, "%"),
            "reference_order": (self.order, ""),
            "reference_zero_level_rms": (self.zero_level_rms, ""),
            "reference_zero_level_max": (self.zero_level_max, ""),
            "reference_zero_level_order": (self.zero_level_order, ""),
        }


def estimate_reference_error(fine, coarse: Sequence, *, tau: float | None = None,
                             band_width: float = 0.05, safety: float = SAFETY
                             ) -> ReferenceUncertainty:
    """Estimate the error of the fine solution ``fine`` from coarser solves of its problem.

    Parameters
    ----------
    fine : ValueFunction
        The reference.
    coarse : sequence of ValueFunction
        One or two solutions of the same problem on the same domain with fewer nodes
        on every axis, finest first (as
        :func:`reachbench.harness.runners.grid.coarse_solutions` returns them).
    tau : float, optional
        Time-to-go (default: the reference's horizon); every solution must cover it.
    band_width : float
        Half-width of the band ``|V_f| <= band_width`` (value units).
    safety : float
        Safety factor ``F_s`` (see the module docstring).

    Returns
    -------
    ReferenceUncertainty

    Raises
    ------
    ValueError
        For other than one or two coarse solutions, a different domain, an axis that
        is not coarser, or non-finite values.
    """
    if not 1 <= len(coarse) <= 2:
        raise ValueError(f"need one or two coarse solutions, got {len(coarse)}")
    if not band_width >= 0 or not safety > 0:
        raise ValueError(f"band width {band_width!r} must be >= 0 and safety {safety!r} > 0")
    tau = fine.horizon if tau is None else float(tau)
    values = [np.asarray(vf.at(tau), dtype=float) for vf in (fine, *coarse)]
    if not all(np.isfinite(v).all() for v in values):
        raise ValueError("the reference error needs finite values everywhere")
    ratios = [_ratio(fine.grid, vf.grid) for vf in coarse]
    if len(coarse) == 2 and not ratios[1] > ratios[0]:
        raise ValueError("the second coarse grid must be coarser than the first")
    # each difference: the finer of a pair at the coarser's nodes, minus the coarser
    fine_at_c1 = _resample(values[0], fine.grid, coarse[0].grid.axes, STENCIL)
    diff = np.abs(fine_at_c1 - values[1])
    r = ratios[0]
    observed = float("nan")
    if len(coarse) == 2:
        c1_at_c2 = _resample(values[1], coarse[0].grid, coarse[1].grid.axes, STENCIL)
        observed = _observed_order(_rms(diff), _rms(c1_at_c2 - values[2]), r, ratios[1])
    if math.isnan(observed):
        p = ASSUMED_ORDER
        how = "assumed" if len(coarse) == 1 else "assumed (the levels agree exactly)"
    else:
        p = float(np.clip(observed, *ORDER_RANGE))
        lo, hi = ORDER_RANGE
        how = f"observed {observed:.3g} on three levels, clamped to [{lo:g}, {hi:g}]"
    method = (f"Richardson: order {p:.3g} {how}, maxima order {MAX_ORDER:g}, ratio {r:.3g} "
              f"(smallest per-axis spacing ratio), safety factor {safety:g}")
    local = safety * diff / (r**p - 1.0)
    peak = safety * diff / (r**MAX_ORDER - 1.0)
    band = np.abs(fine_at_c1) <= band_width
    at_fine = _resample(local, coarse[0].grid, fine.grid.axes, 2)  # linear: no overshoot
    zero = zero_level_error(values[0], fine.grid, values[1:], [vf.grid for vf in coarse],
                            ratios, safety)
    return ReferenceUncertainty(
        tau=tau, value_rms=_rms(local), value_mae=float(local.mean()),
        value_max=float(peak.max()), band_width=float(band_width), band_rms=_rms(local[band]),
        band_mae=float(local[band].mean()) if band.any() else float("nan"),
        band_max=float(peak[band].max()) if band.any() else float("nan"),
        band_points=int(band.sum()), brt_volume_pct=100.0 * float(np.mean(values[0] <= 0)),
        volume_uncertainty_pct=100.0 * float(np.mean(np.abs(values[0]) <= at_fine)),
        order=p, max_order=MAX_ORDER, observed_order=observed, ratio=r, safety=float(safety),
        method=f"{method}; zero level: {zero.method}", levels=len(coarse), local_error=local,
        grid=coarse[0].grid, zero_level_rms=zero.rms, zero_level_max=zero.max,
        zero_level_points=zero.points, zero_level_order=zero.order,
        zero_level_observed=zero.observed, zero_level_correlation=zero.correlation,
        zero_level_method=zero.method)


# -- helpers ----------------------------------------------------------------------------------
def _larger(a: float, b: float) -> float:
    """The larger of two estimates, ignoring one that is ``nan`` (not estimated)."""
    finite = [float(v) for v in (a, b) if math.isfinite(v)]
    return max(finite) if finite else math.nan


def _rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def _ratio(fine: Grid, coarse: Grid) -> float:
    """Smallest per-axis ratio of the spacings, after checking the domains agree."""
    same = (fine.ndim == coarse.ndim and fine.periodic == coarse.periodic
            and np.allclose(fine.lo, coarse.lo) and np.allclose(fine.hi, coarse.hi))
    if not same:
        raise ValueError("the coarse solution's domain differs from the reference's")
    ratios = [c / f for c, f in zip(coarse.spacings, fine.spacings)]
    if not min(ratios) > 1.0 + 1e-9:
        raise ValueError(f"coarse grid {coarse.shape} is not coarser than {fine.shape} on every "
                         f"axis; its error would not show in the difference")
    return float(min(ratios))


def _resample(values: np.ndarray, grid: Grid, axes: Sequence[np.ndarray], width: int) -> np.ndarray:
    """``values`` on ``grid`` interpolated at the tensor grid ``axes``, one axis at a time."""
    out = values
    for d, (n, lo, h, per, target) in enumerate(zip(grid.shape, grid.lo, grid.spacings,
                                                    grid.periodic, axes)):
        nodes, weights = _stencil(n, lo, h, per, np.asarray(target, dtype=float), width)
        taken = np.take(out, nodes, axis=d)  # axis d becomes (targets, width)
        shape = [1] * taken.ndim
        shape[d], shape[d + 1] = weights.shape
        out = np.sum(taken * weights.reshape(shape), axis=d + 1)
    return out
