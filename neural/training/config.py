"""The training configuration: one frozen dataclass, validated, with string overrides.

Every knob of a training run lives here so that a run is fully described by
``(system, problem, TrainingConfig, seed)``; that tuple is also what the cache key
of a trained model hashes. The profiles (:mod:`neural.training.profiles`) are instances of
this class; ``--neural-set NAME=VALUE`` replaces single fields.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from reachbench.core.errors import UsageError

ACTIVATIONS = ("sine", "relu", "tanh", "sigmoid")
FORMS = ("exact", "vanilla")
ENCODINGS = ("sincos", "scale")
SCHEDULES = ("constant", "cosine", "step")
ENGINES = ("fused", "autograd")
LOSSES = ("l1", "l2")
#: Which residual sign ``negative_weight`` falls on, by its effect on the set {V <= 0}
#: (``avoid_weighting``, ``reach_weighting``; :func:`neural.training.losses.sign_weights`).
SIGN_RULES = ("shrink", "grow", "neutral")
#: Seeds both torch (any 64-bit integer) and numpy (non-negative; the rollouts default
#: to the training seed) accept.


@dataclass(frozen=True)
class TrainingConfig:
    """Network, value form, sampling, optimiser and bookkeeping of one training run.

    Attributes
    ----------
    width, depth
        Hidden width and number of hidden (activation) layers. The network has
        ``depth + 1`` linear layers; DeepReach's ``num_hidden_layers`` is ``depth - 1``
        (the paper's "3 x 512" net is ``depth=4, width=512``).
    activation, omega0
        ``sine`` is ``sin(omega0 * z)`` with the DeepReach/SIREN initialisation;
        ``relu``, ``tanh`` and ``sigmoid`` use PyTorch's default initialisation.
    form
        ``exact``: ``V = l(x) + tau * value_scale * NN`` (boundary condition built in,
        PDE loss only); ``vanilla``: ``V = value_scale * NN + value_offset`` with a
        boundary loss at ``tau = 0`` plus ``pde_weight`` times the PDE loss.
    periodic_encoding, angle_alpha
        How periodic axes enter the network: ``sincos`` feeds ``(sin, cos)`` of the
        angle (periodic by construction); ``scale`` feeds ``angle / (alpha * half-span)``
        as DeepReach does (``alpha = 1.2``).
    points, tau0_fraction, boundary_fraction, boundary_oversample, level_fraction,
    level_oversample, residual_fraction, residual_oversample
        Samples per step; the share forced to ``tau = 0``; the share drawn near the
        target boundary ``l(x) = 0`` (the closest ``1/oversample`` of uniform
        candidates); the share drawn near the current zero level ``V = 0``; the
        share where the current HJI residual is largest (the worst ``1/oversample``
        of uniform candidates: it finds the thin lines along which a wrong,
        almost-everywhere solution violates the PDE, which a mean L1 loss
        over uniform samples barely sees).
    prior_steps
        Warm start: supervised steps before all others that fit V to a prior value
        passed to :func:`neural.train` (a decomposition's, e.g. the pairwise bound of
        a 9-D game), on uniform states over the whole time window, mean ``|V - prior|``
        (:mod:`neural.training.warm_start`). The PDE steps then correct the guess.
    pretrain_steps, steps, curriculum_fraction, time_margin
        Boundary-only steps at ``tau = 0`` first (vanilla), then ``steps`` steps whose
        time window ``[0, tau_max * min(1, k / (curriculum_fraction * steps))]`` grows
        linearly; ``tau_max = horizon * (1 + time_margin)``.
    lr, lr_schedule, lr_final_ratio, lr_decay_fraction
        Adam learning rate and its decay to ``lr * lr_final_ratio`` over the last
        ``lr_decay_fraction`` of all steps (``cosine`` or a single ``step``).
    pde_weight, loss, negative_weight
        Weight of the PDE term in the vanilla form; the residual norm (mean
        absolute ``l1`` or mean squared ``l2``); the weight of negative residuals
        (``dV/dtau < H``) relative to positive ones. Why not 1: a smooth network can
        satisfy the PDE almost everywhere with a wrong branch of the solution,
        joined to the right one along a thin line of large *negative* residual
        (on Air3D, a kink the viscosity solution does not have, which grows the BRT
        by "tails" of ~1.5 % of the volume). A symmetric mean barely sees a line;
        weighting its sign 4x makes it costlier than the true solution's kinks and
        cut the MSE of an Air3D proxy 20-fold (reports/BENCHMARKS.md).
    negative_weight_until, negative_weight_final
        ``negative_weight`` holds for the first ``negative_weight_until`` of all
        steps, ``negative_weight_final`` after (avoid problems; reach and reach-avoid
        ones use ``reach_weight_final``). The weight also shifts the level of
        V (a larger weight biases V up, towards false-safe; weight 1 leaves the
        BRT too large); a lighter final weight keeps the branch chosen early and
        trims the bias.
    avoid_weighting, reach_weighting
        Which residual sign the weight above falls on, per problem sense
        (``system.mode``: avoid, or reach with reach-avoid), named by its effect on
        the set ``{V <= 0}`` (:func:`neural.training.losses.sign_weights`): ``shrink``
        (negative residuals, V errs up: towards false-safe in an avoid problem,
        towards false-unreach in a reach one), ``grow`` (positive residuals) or
        ``neutral`` (weight 1). ``negative_weight`` keeps its name from when only
        ``shrink`` existed. Both are ``shrink``: it selects the viscosity solution in
        either sense; ``grow`` left 2.5x the false-reach volume and 3x the MSE of
        ``shrink`` on ``dubins3d`` reach and more false-reach on the closed-form
        ``integrator2d`` reach (issue 19; ``tests/neural/test_reach_training.py``).
    reach_weight_final
        ``negative_weight_final`` of a reach or reach-avoid problem (avoid problems
        use ``negative_weight_final``). The late weight moves V the same way in
        either sense, but the conservative side is the opposite one: lowering the
        weight lowers V, which grows an avoid problem's BRT (towards false-unsafe,
        the safe side) and a reach problem's reach set (towards false-reach, the
        dangerous side). So the profiles lower it for avoid only and keep the reach
        weight (issue 19: measured on dubins3d reach and integrator2d). A stored
        configuration from before the field existed used ``negative_weight_final``
        for both senses, and :meth:`from_dict` restores it so.
    engine
        ``fused``: hand-written derivatives of the sine MLP (:mod:`neural.network.fused`,
        about twice as fast on a CPU); ``autograd``: double backward through
        autograd (any activation; non-sine nets always use it).
    checkpoint_every, log_every
        Steps between atomic checkpoints and between rows of the CSV log.
    """

    width: int = 128
    depth: int = 3
    activation: str = "sine"
    omega0: float = 30.0
    form: str = "exact"
    value_scale: float = 25.0
    value_offset: float = 0.25
    periodic_encoding: str = "sincos"
    angle_alpha: float = 1.2
    points: int = 5000
    tau0_fraction: float = 0.0
    boundary_fraction: float = 0.0
    boundary_oversample: int = 8
    level_fraction: float = 0.0
    level_oversample: int = 4
    residual_fraction: float = 0.0
    residual_oversample: int = 4
    prior_steps: int = 0
    pretrain_steps: int = 0
    steps: int = 20000
    curriculum_fraction: float = 0.8
    time_margin: float = 0.0
    lr: float = 5e-5
    lr_schedule: str = "constant"
    lr_final_ratio: float = 0.1
    lr_decay_fraction: float = 0.2
    pde_weight: float = 1.0
    negative_weight: float = 1.0
    negative_weight_until: float = 1.0
    negative_weight_final: float = 1.0
    reach_weight_final: float = 1.0
    avoid_weighting: str = "shrink"
    reach_weighting: str = "shrink"
    loss: str = "l1"
    engine: str = "fused"
    checkpoint_every: int = 1000
    log_every: int = 50

    def __post_init__(self) -> None:
        self.validate()

    @property
    def total_steps(self) -> int:
        """Warm-start, pretraining and curriculum steps."""
        return self.prior_steps + self.pretrain_steps + self.steps

    def validate(self) -> None:
        """Raise :class:`UsageError` naming the first field out of range."""
        choices = {"activation": ACTIVATIONS, "form": FORMS, "periodic_encoding": ENCODINGS,
                   "lr_schedule": SCHEDULES, "loss": LOSSES, "engine": ENGINES,
                   "avoid_weighting": SIGN_RULES, "reach_weighting": SIGN_RULES}
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise UsageError(f"--neural-set {name}={getattr(self, name)!r}: "
                                 f"choose from {', '.join(allowed)}")
        positive = ("width", "depth", "points", "steps", "checkpoint_every", "log_every",
                    "boundary_oversample", "level_oversample", "residual_oversample", "lr", "omega0", "value_scale",
                    "angle_alpha")
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise UsageError(f"--neural-set {name}={value!r}: must be positive and "
                                 "finite")
        non_negative = ("prior_steps", "pretrain_steps", "time_margin", "pde_weight", "negative_weight",
                        "negative_weight_final", "reach_weight_final")
        for name in non_negative:
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise UsageError(f"--neural-set {name}={value!r}: must be finite and "
                                 "zero or more")
        shares = ("tau0_fraction", "boundary_fraction", "level_fraction", "residual_fraction")
        for name in shares + ("lr_final_ratio", "lr_decay_fraction", "negative_weight_until"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise UsageError(f"--neural-set {name}={value!r}: must lie in [0, 1]")
        if not 0.0 < self.curriculum_fraction <= 1.0:
            raise UsageError(f"--neural-set curriculum_fraction={self.curriculum_fraction!r}: "
                             "must lie in (0, 1]")
        share = sum(getattr(self, name) for name in shares)
        if share > 1.0 + 1e-12:
            raise UsageError(f"--neural-set: the shares {' + '.join(shares)} = {share:g} "
                             "exceed 1; lower one of them")
        if self.form == "vanilla" and self.tau0_fraction * self.points < 1 and self.steps > 0:
            raise UsageError("the vanilla form needs samples at tau = 0 for its boundary loss; "
                             "set --neural-set tau0_fraction=0.15 (or use form=exact)")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def replace(self, overrides: Mapping[str, Any]) -> "TrainingConfig":
        """A copy with fields replaced; string values are converted to the field's type.

        Raises
        ------
        UsageError
            For an unknown field name (the message lists the valid ones) or a value
            that does not convert or is out of range.
        """
        fields = {f.name: f for f in dataclasses.fields(self)}
        changes = {}
        for name, raw in overrides.items():
            if name not in fields:
                raise UsageError(f"--neural-set: unknown neural setting {name!r}; "
                                 f"valid: {', '.join(fields)}")
            changes[name] = _convert(name, raw, type(getattr(self, name))) if isinstance(raw, str) else raw
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> "TrainingConfig":
        """Rebuild from :meth:`to_dict` output (unknown keys are an error).

        Output written before ``reach_weight_final`` existed trained reach problems
        with ``negative_weight_final``; without the key, that is what it gets.
        """
        data = dict(data)
        if "reach_weight_final" not in data and "negative_weight_final" in data:
            data["reach_weight_final"] = data["negative_weight_final"]
        return cls().replace(data)


def _convert(name: str, raw: str, kind: type) -> Any:
    what = "a finite integer" if kind is int else f"a {kind.__name__}"
    try:
        if kind is int:
            value = float(raw)  # accept 2e4 for integer fields
            if value != int(value):
                raise ValueError
            return int(value)
        if kind is float:
            return float(raw)
        return raw
    except (ValueError, OverflowError):  # OverflowError: int(inf)
        raise UsageError(f"--neural-set {name}={raw!r}: {name} takes {what}") from None
