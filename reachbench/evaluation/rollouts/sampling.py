"""Initial states of the rollouts: uniform over the domain, and rejection-sampled where
the solver claims its good outcome (safe for avoid problems, reachable for reach problems).
"""

from __future__ import annotations

from typing import Any

import numpy as np


def sample_uniform(system, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` states uniform over the domain box (periodic axes on ``[lo, hi)``)."""
    dom = system.domain
    return rng.uniform(np.array(dom.lo), np.array(dom.hi), size=(int(n), system.state_dim))


def marked(values: np.ndarray, level: float = 0.0, sense: str = "avoid") -> np.ndarray:
    """Where a solver claims its good outcome: ``V > level`` (avoid: safe) or
    ``V <= level`` (reach: the target can be reached); never at a non-finite value."""
    values = np.asarray(values, dtype=float)
    if sense not in ("avoid", "reach"):
        raise ValueError(f"sense={sense!r} is not 'avoid' or 'reach'")
    with np.errstate(invalid="ignore"):
        claim = values > level if sense == "avoid" else values <= level
    return np.isfinite(values) & claim


def sample_marked(system, model: Any, n: int, tau: float, rng: np.random.Generator, *,
                  level: float = 0.0, sense: str = "avoid", batch: int | None = None,
                  max_draws: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw uniform states until ``n`` are :func:`marked` at ``level`` (rejection sampling).

    Returns
    -------
    states : ndarray (n, dim)
        The accepted states, in the order drawn.
    values : ndarray (n,)
        Their values.
    drawn : ndarray (M, dim)
        Every state drawn (accepted or not, ``M >= n``): a uniform sample of the
        domain, for estimates such as conservatism.

    Raises
    ------
    RuntimeError
        When ``max_draws`` (default ``1000 n``) states give fewer than ``n``.
    """
    n = int(n)
    batch = int(batch or max(1024, int(1.25 * n)))
    max_draws = int(max_draws or 1000 * max(n, 1))
    kept_x, kept_v, drawn, total, have = [], [], [], 0, 0
    while have < n:
        if total >= max_draws:
            rel = ">" if sense == "avoid" else "<="
            raise RuntimeError(f"only {have} of {total} uniform states have V {rel} {level:g}; "
                               f"cannot draw {n}")
        xs = sample_uniform(system, batch, rng)
        vs = np.asarray(model.value(xs, tau), dtype=float).reshape(-1)
        # keep the draw order: stop the last batch at the n-th acceptance
        need = n - have
        idx = np.flatnonzero(marked(vs, level, sense))[:need]
        cut = batch if idx.size < need else int(idx[-1]) + 1
        drawn.append(xs[:cut])
        kept_x.append(xs[idx])
        kept_v.append(vs[idx])
        have += idx.size
        total += cut
    return np.concatenate(kept_x), np.concatenate(kept_v), np.concatenate(drawn)


def sample_marked_safe(system, model: Any, n: int, tau: float, rng: np.random.Generator, *,
                       level: float = 0.0, batch: int | None = None, max_draws: int | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`sample_marked` for avoid problems: ``n`` uniform states with ``V(x, tau) > level``."""
    return sample_marked(system, model, n, tau, rng, level=level, batch=batch,
                         max_draws=max_draws)
