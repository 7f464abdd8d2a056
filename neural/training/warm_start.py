"""Warm start: fit the network to a prior value before the PDE steps correct it.

A decomposition (the union of pairwise Air3D BRTs for the 9-D three-vehicle game,
the single-car sets for the 10-D passage) is a good first guess at a high-dimensional
value function, and the DeepReach paper's discussion points at starting from one. The
first ``prior_steps`` steps of a training run minimise ``mean |V(x, tau) - prior(x, tau)|``
over uniform states and times in the whole window (batches drawn from a pool of
:data:`POOL_FACTOR` times a step's points, evaluated once: :class:`PriorPool`); the
HJI residual steps that follow are unchanged, so the trained network answers to the
PDE, not to the prior.

The prior is any callable ``prior(x, tau) -> values`` on numpy arrays (``(N, n)``
states, ``(N,)`` times-to-go). :func:`timed` builds one from an object with a
``value(x, tau)`` method for a scalar time, such as a bound or a projection of grid
solutions, by linear interpolation between its saved times.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable

import numpy as np
import torch

log = logging.getLogger(__name__)

Prior = Callable[[np.ndarray, np.ndarray], np.ndarray]


def timed(reference, times) -> Prior:
    """A prior from ``reference.value(x, tau)`` (scalar ``tau``) saved at ``times``.

    Times-to-go outside ``[times[0], times[-1]]`` take the nearest end's value (the
    training window may reach past the horizon by ``time_margin``).
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size < 1 or np.any(np.diff(times) <= 0):
        raise ValueError("times must be one or more increasing saved times")

    def prior(x: np.ndarray, tau: np.ndarray) -> np.ndarray:
        tau = np.clip(np.asarray(tau, dtype=float), times[0], times[-1])
        if times.size == 1:
            return np.asarray(reference.value(x, float(times[0])), dtype=float)
        i = np.clip(np.searchsorted(times, tau, side="right") - 1, 0, times.size - 2)
        w = (tau - times[i]) / (times[i + 1] - times[i])
        out = np.empty(len(tau))
        for j in np.unique(i):  # one pass per bracket of saved times
            m = i == j
            lo = reference.value(x[m], float(times[j]))
            hi = reference.value(x[m], float(times[j + 1]))
            out[m] = (1.0 - w[m]) * lo + w[m] * hi
        return out

    return prior


#: Samples of the prior drawn once per run, per sample of a step: a step draws its batch
#: from this pool. The prior is an interpolation of grid solutions (a 5-D one costs
#: about 20 us a point), far slower than a training step if evaluated every step.
POOL_FACTOR = 25


class PriorPool:
    """``POOL_FACTOR * points`` uniform states and times with the prior's values, fixed
    per seed (so that a resumed run draws the same batches); :meth:`batch` draws one."""

    def __init__(self, prior: Prior, sampler, seed: int, points: int) -> None:
        from .sampling import step_generator

        n = POOL_FACTOR * int(points)
        g = step_generator(seed, -1, sampler.device)  # step -1: no training step's stream
        u = torch.rand((n, sampler.lo.numel()), generator=g, device=sampler.device,
                       dtype=sampler.dtype)
        self.x = sampler.lo + u * sampler.span
        self.tau = sampler.tau_max * torch.rand(n, generator=g, device=sampler.device,
                                                dtype=sampler.dtype)
        started = time.perf_counter()
        self.target = prior_targets(prior, self.x, self.tau)
        log.info("warm start: the prior at %d states took %.1f s", n,
                 time.perf_counter() - started)

    def batch(self, g: torch.Generator, points: int):
        """``(x, tau, target)``: ``points`` rows drawn with replacement by ``g``."""
        idx = torch.randint(self.x.shape[0], (int(points),), generator=g, device=self.x.device)
        return self.x[idx], self.tau[idx], self.target[idx]


def prior_targets(prior: Prior, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """The prior at a batch, as a tensor like ``tau``; refuses non-finite values."""
    values = np.asarray(prior(x.detach().cpu().double().numpy(),
                              tau.detach().cpu().double().numpy()), dtype=float)
    if values.shape != (len(tau),):
        raise ValueError(f"the prior returned shape {values.shape}, expected ({len(tau)},)")
    if not np.all(np.isfinite(values)):
        raise ValueError("the prior returned non-finite values")
    return torch.as_tensor(values, dtype=tau.dtype, device=tau.device)


def supervised_step(model, optimizer, pool: PriorPool, seed: int, step: int, config) -> float:
    """One optimiser step of ``mean |V - prior|`` on a batch from ``pool``; the loss.

    The batch is drawn by the step's own generator (:func:`neural.training.sampling.step_generator`),
    so a resumed run repeats it. A non-finite loss takes no step; the caller stops.
    """
    from .losses import _norm  # the PDE term's norm: mean |r| (l1) or r^2 (l2)
    from .sampling import step_generator

    g = step_generator(seed, step, pool.x.device)
    x, tau, target = pool.batch(g, config.points)
    optimizer.zero_grad(set_to_none=True)
    loss = _norm(model(x, tau) - target, config.loss)
    loss.backward()
    value = float(loss.detach())
    if math.isfinite(value):
        optimizer.step()
    return value
