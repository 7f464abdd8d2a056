"""Collocation points for one training step: states, times-to-go and the curriculum.

Each step draws from its own generator seeded by ``(seed, step)``. The samples of
step ``k`` therefore depend on nothing but the seed, ``k`` and (for level-set
sampling) the current weights, which is what makes a resumed run repeat an
uninterrupted one bit for bit.
"""

from __future__ import annotations

import torch

from .config import TrainingConfig

_SEED_STRIDE = 1_000_003  # a prime: (seed, step) pairs map to distinct seeds


def step_generator(seed: int, step: int, device: torch.device) -> torch.Generator:
    """A generator owned by one step of one run."""
    g = torch.Generator(device=device)
    g.manual_seed((int(seed) * _SEED_STRIDE + int(step)) % (2**63 - 1))
    return g


class Sampler:
    """Uniform states plus optional boundary- and level-focused ones, and the time curriculum.

    Parameters
    ----------
    model : ValueModel
        Supplies the domain, the boundary function and (for level sampling) V.
    config : TrainingConfig
        Sample counts, shares and the curriculum schedule.
    horizon : float
        The problem's horizon ``T``; times reach ``T * (1 + time_margin)``.
    residual : callable, optional
        ``residual(x, tau)`` -> pointwise HJI residual of the current model (needed
        when ``residual_fraction > 0``).
    """

    def __init__(self, model, config: TrainingConfig, horizon: float, device, dtype,
                 residual=None) -> None:
        self.model = model
        self.residual = residual
        self.config = config
        self.tau_max = float(horizon) * (1.0 + config.time_margin)
        self.device = torch.device(device)
        self.dtype = dtype
        dom = model.system.domain
        self.lo = torch.tensor(dom.lo, dtype=dtype, device=self.device)
        self.span = torch.tensor(dom.hi, dtype=dtype, device=self.device) - self.lo
        n = config.points
        self.n_tau0 = round(config.tau0_fraction * n)
        self.n_boundary = round(config.boundary_fraction * n)
        self.n_level = round(config.level_fraction * n)
        self.n_residual = round(config.residual_fraction * n)
        if self.n_residual and residual is None:
            raise ValueError("residual_fraction > 0 needs a residual function")
        self.n_uniform = n - self.n_tau0 - self.n_boundary - self.n_level - self.n_residual

    def window(self, step: int) -> float:
        """Upper end of the time window at ``step`` (0 during pretraining).

        The warm-start steps (``prior_steps``, first) see the whole window: the prior
        is a guess at every time, not only near the boundary condition.
        """
        c = self.config
        if step < c.prior_steps:
            return self.tau_max
        k = step - c.prior_steps - c.pretrain_steps
        if k < 0:
            return 0.0
        ramp = max(1, round(c.curriculum_fraction * c.steps))
        return self.tau_max * min(1.0, (k + 1) / ramp)

    def _states(self, n: int, g: torch.Generator) -> torch.Tensor:
        u = torch.rand((n, self.lo.numel()), generator=g, device=self.device, dtype=self.dtype)
        return self.lo + u * self.span

    def _times(self, n: int, top: float, g: torch.Generator) -> torch.Tensor:
        return top * torch.rand(n, generator=g, device=self.device, dtype=self.dtype)

    def _closest(self, x: torch.Tensor, score: torch.Tensor, n: int) -> torch.Tensor:
        idx = torch.topk(score.abs(), n, largest=False, sorted=False).indices
        return x[idx]

    @torch.no_grad()
    def sample(self, step: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
        """States (N, n) and times-to-go (N,) for ``step``."""
        c = self.config
        g = step_generator(seed, step, self.device)
        top = self.window(step)
        xs = [self._states(self.n_uniform + self.n_tau0, g)]
        taus = [self._times(self.n_uniform, top, g), torch.zeros(self.n_tau0, device=self.device,
                                                                 dtype=self.dtype)]
        if self.n_boundary:
            cand = self._states(self.n_boundary * c.boundary_oversample, g)
            xs.append(self._closest(cand, self.model.boundary(cand), self.n_boundary))
            taus.append(self._times(self.n_boundary, top, g))
        if self.n_level:
            m = self.n_level * c.level_oversample
            cand, tc = self._states(m, g), self._times(m, top, g)
            # Points near the current zero level set decide the BRT's volume errors.
            idx = torch.topk(self.model(cand, tc).abs(), self.n_level, largest=False,
                             sorted=False).indices
            xs.append(cand[idx])
            taus.append(tc[idx])
        if self.n_residual:
            m = self.n_residual * c.residual_oversample
            cand, tc = self._states(m, g), self._times(m, top, g)
            r = self.residual(cand, tc).abs()
            idx = torch.topk(torch.nan_to_num(r, nan=0.0), self.n_residual, sorted=False).indices
            xs.append(cand[idx])
            taus.append(tc[idx])
        return torch.cat(xs), torch.cat(taus)
