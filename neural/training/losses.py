"""HJI residuals and the training loss, from the shared system's torch Hamiltonian.

Time is time-to-go (``V(x, 0) = b(x)``) (the README, "Conventions"):

* BRS: ``dV/dtau - H(x, grad V)``;
* BRT: ``max(dV/dtau - H, V - l)``;
* BRAT: ``min(max(dV/dtau - H, V - l), V - g)``.

The Hamiltonian already carries the players' roles (``system.mode``), so the
residual does not depend on avoid versus reach; the weighting of its signs does
(:func:`sign_weights`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .config import SIGN_RULES


def hji_residual(system, problem: str, x: torch.Tensor, v: torch.Tensor, dvdt: torch.Tensor,
                 dvdx: torch.Tensor) -> torch.Tensor:
    """Pointwise residual of the HJI (variational) inequality, shape (N,).

    Parameters
    ----------
    system : AbstractSystem
        Provides ``hamiltonian``, ``target`` and (BRAT) ``obstacle``.
    problem : str
        ``brt``, ``brs`` or ``brat``.
    x, dvdx : torch.Tensor
        States and spatial gradients, (N, n).
    v, dvdt : torch.Tensor
        Values and time derivatives, (N,).
    """
    xs, ps = tuple(x.unbind(-1)), tuple(dvdx.unbind(-1))
    pde = dvdt - system.hamiltonian(xs, ps, torch)
    if problem == "brs":
        return pde
    r = torch.maximum(pde, v - system.target(xs, torch))
    if problem == "brat":
        r = torch.minimum(r, v - system.obstacle(xs, torch))
    return r


def sense(system) -> str:
    """``avoid`` or ``reach`` (reach-avoid included): the players' roles, ``system.mode``."""
    return "avoid" if system.mode == "avoid" else "reach"


def sign_weights(problem_sense: str, weight: float, rule: str) -> tuple[float, float]:
    """``(negative, positive)`` residual weights: ``weight`` placed by ``rule``.

    ``rule`` is the problem sense's entry of :data:`neural.training.config.SIGN_RULES`, named by
    what the weighted residuals do to the set ``{V <= 0}`` of either sense (the BRT of
    an avoid problem, the reach set of a reach or reach-avoid one):

    * ``shrink``: negative residuals (``dV/dtau < H``), which the weight makes the
      network avoid, so V errs up and the set small: in an avoid problem towards
      false-safe (it removes the spurious BRT tails of Air3D), in a reach problem
      towards false-unreach (the conservative side);
    * ``grow``: positive residuals, the mirror image (V errs down);
    * ``neutral``: both signs weigh 1.
    """
    if rule == "shrink":
        return weight, 1.0
    if rule == "grow":
        return 1.0, weight
    if rule == "neutral":
        return 1.0, 1.0
    raise ValueError(f"sign rule {rule!r} for a {problem_sense} problem; choose from "
                     f"{SIGN_RULES}")


def step_weights(config, problem_sense: str, step: int) -> tuple[float, float]:
    """``(negative, positive)`` residual weights of training step ``step`` (0-based).

    ``config.negative_weight`` for the first ``negative_weight_until`` of all steps,
    then the sense's final weight (``negative_weight_final`` for avoid,
    ``reach_weight_final`` for reach and reach-avoid), placed on a residual sign by
    the sense's rule (:func:`sign_weights`).
    """
    avoid = problem_sense == "avoid"
    early = step < config.negative_weight_until * config.total_steps
    final = config.negative_weight_final if avoid else config.reach_weight_final
    return sign_weights(problem_sense, config.negative_weight if early else final,
                        config.avoid_weighting if avoid else config.reach_weighting)


def _norm(r: torch.Tensor, kind: str, negative_weight: float = 1.0,
          positive_weight: float = 1.0) -> torch.Tensor:
    """Mean ``|r|`` (l1) or ``r^2`` (l2), negative (positive) residuals weighted over."""
    m = r.abs() if kind == "l1" else r * r
    if negative_weight != 1.0:
        m = torch.where(r < 0, negative_weight * m, m)
    if positive_weight != 1.0:
        m = torch.where(r > 0, positive_weight * m, m)
    return m.mean()


@dataclass(frozen=True)
class LossTerms:
    """The scalar loss and its parts (for the log)."""

    total: torch.Tensor
    pde: torch.Tensor
    boundary: torch.Tensor


def training_loss(system, problem: str, form: str, x: torch.Tensor, tau: torch.Tensor,
                  v: torch.Tensor, dvdt: torch.Tensor, dvdx: torch.Tensor, b: torch.Tensor,
                  *, pde_active: bool, pde_weight: float, kind: str,
                  negative_weight: float = 1.0, positive_weight: float = 1.0) -> LossTerms:
    """The loss of one batch.

    ``exact``: the PDE residual only (the boundary condition is built in).
    ``vanilla``: ``mean|V - b|`` over the samples at ``tau = 0`` plus ``pde_weight``
    times the PDE residual (only once ``pde_active``, i.e. after pretraining).
    ``negative_weight`` and ``positive_weight`` weigh the residual's signs
    (:func:`sign_weights` turns a configuration into them).
    """
    zero = v.new_zeros(())
    pde = (_norm(hji_residual(system, problem, x, v, dvdt, dvdx), kind, negative_weight,
                 positive_weight) if pde_active else zero)
    if form == "exact":
        return LossTerms(pde, pde, zero)
    at_zero = tau == 0
    boundary = _norm((v - b)[at_zero], kind) if bool(at_zero.any()) else zero
    return LossTerms(boundary + pde_weight * pde, pde, boundary)
