"""Where a run is scored: the grid's nodes, or a seeded Monte-Carlo set of states.

Nodes work while every solver and the reference have values on the run's grid. Above
4-D no grid fits, and a projection reference has no values on the run's grid at all:
then the scores come from ``N`` states drawn uniformly on the domain (seeded, so a
score can be reproduced from the manifest), and every volume share comes with a 95 %
Clopper-Pearson interval -- a sampled share is an estimate, and says how good.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

#: Samples when none are asked for and nodes cannot be used.
DEFAULT_SAMPLES = 200_000
#: Most samples a run may ask for (each is a network query per saved time and solver).
MAX_SAMPLES = 20_000_000
#: Dimensions up to which the run's grid is a usable evaluation set.
MAX_NODE_DIM = 4


@dataclass(frozen=True)
class EvaluationSet:
    """The states a run is scored on (recorded in the manifest).

    Attributes
    ----------
    kind : {"nodes", "samples"}
        The run's grid nodes, or uniform samples of the domain.
    n : int
        Number of states.
    seed : int
        Seed of the samples (``kind == "samples"``).
    """

    kind: str
    n: int
    seed: int = 0

    def states(self, system) -> np.ndarray:
        """The ``(n, dim)`` sample states (uniform on the domain box, periodic axes on ``[lo, hi)``)."""
        rng = np.random.default_rng([self.seed, 0x5E75])  # its own stream: not the rollouts'
        lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
        return lo + (hi - lo) * rng.random((self.n, system.state_dim))

    def to_dict(self) -> dict:
        return asdict(self)


def choose(system, grid, requested: int | None, nodes_usable: bool, seed: int) -> EvaluationSet:
    """Nodes when usable and no samples were asked for, else ``requested`` (or the default) samples."""
    if requested is None and nodes_usable and system.state_dim <= MAX_NODE_DIM:
        return EvaluationSet("nodes", grid.size)
    return EvaluationSet("samples", int(requested or DEFAULT_SAMPLES), int(seed))


def share_interval(k: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided Clopper-Pearson interval of a share ``k / n``."""
    from scipy.stats import beta

    a = (1 - confidence) / 2
    lo = 0.0 if k == 0 else float(beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(beta.ppf(1 - a, k + 1, n - k))
    return lo, hi
