"""Solver metrics below a grid reference's resolution: smaller than its own error in the
same measure (:class:`~reachbench.evaluation.resolution.reference_error.ReferenceUncertainty`),
so that they cannot be told from zero.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from reachbench.evaluation.resolution.reference_error import ReferenceUncertainty


@dataclass(frozen=True)
class ResolutionFlag:
    """A solver metric smaller than the reference's own uncertainty in the same measure."""

    solver: str
    metric: str
    tau: float
    value: float
    resolution: float
    reason: str


#: solver metric -> (the reference's estimate in the same measure, its power)
_RESOLUTION = {
    "mse": ("value_rms", 2), "mae": ("value_mae", 1), "max_error": ("value_max", 1),
    "band_mse": ("near_zero_rms", 2), "band_mae": ("band_mae", 1),
    "band_max_error": ("near_zero_max", 1),
    **dict.fromkeys(("volume_error_pct", "false_safe_pct", "false_unsafe_pct", "false_reach_pct",
                     "false_unreach_pct", "volume_difference_pct", "iou"),
                    ("volume_uncertainty_pct", 1)),
}


def below_resolution(rows: Iterable[Mapping], estimate: ReferenceUncertainty
                     ) -> list[ResolutionFlag]:
    """The solver metrics too small for the reference to resolve, with the reason.

    A solver's measured error ``m`` against the reference differs from its error against
    the truth by at most the reference's own error in that measure (triangle
    inequality), so below it ``m`` cannot be told from zero: such a metric is *below
    the reference's resolution*. Signed metrics (``volume_difference_pct``) compare by
    magnitude, ``iou`` by ``1 - iou``.

    Parameters
    ----------
    rows : iterable of mapping
        Metric rows (``solver``, ``metric``, ``value``, ``tau``; band rows may carry
        ``details`` JSON with their ``band_width``). Rows at another time-to-go than the
        estimate's, band rows of another band width, metrics with no counterpart and
        non-finite values are skipped.
    estimate : ReferenceUncertainty

    Returns
    -------
    list of ResolutionFlag
    """
    flags = []
    tol = 1e-9 * max(1.0, abs(estimate.tau))
    for row in rows:
        name, tau = row.get("metric"), row.get("tau")
        if name not in _RESOLUTION or tau is None or abs(float(tau) - estimate.tau) > tol:
            continue
        if name.startswith("band_") and not _same_band(row, estimate.band_width):
            continue
        value = float(row["value"])
        attr, power = _RESOLUTION[name]
        resolution = float(getattr(estimate, attr)) ** power
        label = f"the reference's {attr}" + ("^2" if power == 2 else "")
        size = abs(value)
        if name == "iou":  # 1 - IoU = symmetric difference / union, about / the BRT volume
            size, label = 1.0 - value, f"{label} / brt_volume_pct"
            volume = estimate.brt_volume_pct
            resolution = resolution / volume if volume else math.nan
        if not (math.isfinite(size) and math.isfinite(resolution)) or not size < resolution:
            continue
        shown = "1 - iou" if name == "iou" else name
        flags.append(ResolutionFlag(
            str(row.get("solver", "")), name, float(tau), value, resolution,
            f"below the reference's resolution: {shown} {size:.3g} < {label} {resolution:.3g} "
            f"at tau={estimate.tau:g} ({estimate.method})"))
    return flags


def _same_band(row: Mapping, width: float) -> bool:
    """False only when the row's ``details`` name another band width."""
    try:
        own = json.loads(row.get("details") or "{}").get("band_width")
    except (AttributeError, TypeError, ValueError):
        return True
    return own is None or math.isclose(float(own), width, rel_tol=1e-9, abs_tol=1e-12)
