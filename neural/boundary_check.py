"""DeepReach's boundary condition as a load-time check: ``V(x, 0)`` against ``b(x)``.

Every model is trained so that ``V(x, 0) = l(x)`` (``max(l, g)`` for a reach-avoid
tube): exactly for the ``exact`` and ``diff`` forms at ``tau = 0`` only by learning
for ``vanilla``. A wrong normalisation, activation or value form breaks that first, so
a loaded model is checked on a seeded uniform sample of the domain before anything is
solved; an error beyond :data:`GROSS` of the range of ``b`` on the sample stops the
run, with the likely cause read off how ``V(., 0)`` relates to ``b``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from reachbench.core.errors import UsageError

#: An error above this share of the range of ``b`` on the sample is no training error.
GROSS = 0.10
SAMPLES = 4096


@dataclass(frozen=True)
class BoundaryCheck:
    """``V(x, 0) - b(x)`` on ``samples`` uniform states of the domain.

    Attributes
    ----------
    max, rms : float
        Largest absolute and root-mean-square error.
    span : float
        ``max b - min b`` on the sample (what :data:`GROSS` is a share of).
    slope, correlation : float
        Least-squares fit ``V(x, 0) ~ slope * b + c`` and the correlation of the two.
    samples : int
        Number of states.
    nan, infinite : int
        States where ``V(x, 0)`` is NaN, or infinite (``max`` and ``rms`` are then inf).
    """

    max: float
    rms: float
    span: float
    slope: float
    correlation: float
    samples: int
    nan: int = 0
    infinite: int = 0

    @property
    def relative(self) -> float:
        return self.max / self.span if self.span > 0 else float("inf")

    @property
    def gross(self) -> bool:
        return not self.relative <= GROSS

    def nonfinite(self) -> str:
        """``"NaN at 3 of 4,096 states"`` (and inf), what the model returned at ``tau = 0``."""
        parts = [f"{word} at {k:,}" for word, k in (("NaN", self.nan), ("inf", self.infinite)) if k]
        return f"{' and '.join(parts)} of {self.samples:,} states"

    def cause(self) -> str:
        """The likely cause of a gross error, from the shape of ``V(., 0)`` against ``b``."""
        if self.nan or self.infinite:
            return f"the model returns {self.nonfinite()}: V must be finite everywhere"
        if self.correlation > 0.9:
            return (f"V(x, 0) follows l(x) but scaled by {self.slope:.3g} and/or shifted: the "
                    "value normalisation (value_mean, value_var / value_normto) or the value "
                    "form (vanilla / diff / exact, diff_model) does not match the training")
        return ("V(x, 0) does not follow l(x) (correlation "
                f"{self.correlation:.2f}): the input normalisation (state_mean / state_var, "
                "angle_alpha), the activation or the system does not match the training")

    def refuse_if_gross(self, where: str) -> BoundaryCheck:
        """This check, or a one-line refusal (``where`` starts it) of a gross error.

        Raises
        ------
        UsageError
            When the largest error exceeds :data:`GROSS` of the range of ``b`` on the sample.
        """
        if self.nan or self.infinite:  # no error to size: say what the model returned
            raise UsageError(f"{where}: the model returned {self.nonfinite()} of the domain at "
                             "tau = 0, where it must equal l(x); V must be finite everywhere (a "
                             "network: its weights may be damaged)")
        if self.gross:
            raise UsageError(f"{where}: the model breaks its boundary condition V(x, 0) = l(x): "
                             f"max error {self.max:.3g} is {self.relative:.0%} of the range of "
                             f"l ({self.span:.3g}) on {self.samples} states; likely cause: "
                             f"{self.cause()}")
        return self


def boundary_check(model, samples: int = SAMPLES, seed: int = 0) -> BoundaryCheck:
    """Compare ``model(x, 0)`` with ``model.boundary(x)`` on uniform states of the domain."""
    system = model.system
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    x = lo + (hi - lo) * np.random.default_rng(seed).random((samples, system.state_dim))
    param = next(model.parameters(), None)
    dtype = param.dtype if param is not None else torch.float32
    xt = torch.as_tensor(x, dtype=dtype)
    with torch.no_grad():
        v = model(xt, torch.zeros(samples, dtype=dtype)).double().numpy()
        b = model.boundary(xt).double().numpy()
    err = v - b
    finite = bool(np.isfinite(v).all())
    span = float(b.max() - b.min())
    if finite and np.std(v) > 0 and np.std(b) > 0:
        corr = float(np.corrcoef(v, b)[0, 1])
        slope = float(np.polyfit(b, v, 1)[0])
    else:
        corr, slope = 0.0, 0.0
    return BoundaryCheck(max=float(np.abs(err).max()) if finite else float("inf"),
                         rms=float(np.sqrt(np.mean(err**2))) if finite else float("inf"),
                         span=span, slope=slope, correlation=corr, samples=samples,
                         nan=int(np.isnan(v).sum()), infinite=int(np.isinf(v).sum()))

