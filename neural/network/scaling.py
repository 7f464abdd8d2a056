"""Map physical ``(x, tau)`` to the network's input features (and nothing else).

Systems speak physical units; the network wants inputs of order one. Time enters as
``tau / time_scale``; each non-periodic axis as ``(x - centre) / radius`` (the domain
maps to ``[-1, 1]``); each periodic axis either as ``(sin, cos)`` of its phase
(``sincos``: periodic by construction, one extra feature) or, as in DeepReach, as
``(x - centre) / (alpha * radius)`` after wrapping (``scale``). Because the encoding is
part of the autograd graph, derivatives taken with respect to the physical inputs
already carry the chain rule: no costate rescaling is needed anywhere else.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class InputEncoding:
    """Affine/periodic feature map of one system's domain.

    Parameters
    ----------
    lo, hi : tuple of float
        The domain box (periodic axes cover one period ``[lo, hi)``).
    periodic : tuple of bool
        Which axes wrap around.
    time_scale : float
        ``tau`` is divided by this (the horizon for native models; 1 for DeepReach's raw time).
    encoding : str
        ``"sincos"`` or ``"scale"`` for the periodic axes.
    angle_alpha : float
        Widening factor of the ``scale`` encoding (DeepReach: 1.2).
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    periodic: tuple[bool, ...]
    time_scale: float
    encoding: str = "sincos"
    angle_alpha: float = 1.2

    @classmethod
    def for_system(cls, system, time_scale: float, encoding: str = "sincos",
                   angle_alpha: float = 1.2) -> "InputEncoding":
        dom = system.domain
        periodic = tuple(i in system.periodic_axes for i in range(system.state_dim))
        return cls(dom.lo, dom.hi, periodic, float(time_scale), encoding, float(angle_alpha))

    @property
    def n_features(self) -> int:
        extra = sum(self.periodic) if self.encoding == "sincos" else 0
        return 1 + len(self.lo) + extra

    def wrap(self, x: torch.Tensor) -> torch.Tensor:
        """Map the periodic axes of ``x`` (..., n) onto ``[lo, hi)`` (differentiable)."""
        if not any(self.periodic):
            return x
        cols = []
        for i, per in enumerate(self.periodic):
            c = x[..., i]
            if per:
                span = self.hi[i] - self.lo[i]
                c = self.lo[i] + torch.remainder(c - self.lo[i], span)
            cols.append(c)
        return torch.stack(cols, dim=-1)

    def __call__(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """Features of shape (..., n_features) for states (..., n) and times (...)."""
        feats = [tau / self.time_scale]
        for i, per in enumerate(self.periodic):
            c = x[..., i]
            centre = 0.5 * (self.lo[i] + self.hi[i])
            radius = 0.5 * (self.hi[i] - self.lo[i])
            if per and self.encoding == "sincos":
                phase = (c - self.lo[i]) * (math.pi / radius)  # one period -> 2 pi
                feats += [torch.sin(phase), torch.cos(phase)]
            elif per:
                span = self.hi[i] - self.lo[i]
                wrapped = self.lo[i] + torch.remainder(c - self.lo[i], span)
                feats.append((wrapped - centre) / (self.angle_alpha * radius))
            else:
                feats.append((c - centre) / radius)
        return torch.stack(feats, dim=-1)
