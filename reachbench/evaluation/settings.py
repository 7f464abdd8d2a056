"""How a run is scored: :class:`EvaluationSettings`, read from the run options and checked
before any solver runs.

One module over 300 lines: the settings, the presets that fill them and their checks are
one table of the stage's options.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.seeds import check_seed
from reachbench.evaluation.scoring.sets import MAX_SAMPLES as MAX_EVAL_SAMPLES

SAMPLINGS = ("safe", "uniform")
DISTURBANCES = ("reference", "own", "both")
#: rounds: Lin & Bansal 2023 (the default: a rate within the recovered set, as the
#: violation metrics are); one-pass: Lin & Bansal 2024 (a share of the whole domain,
#: one uniform sample; every problem). See reachbench.evaluation.certify.statistics.
DELTA_METHODS = ("rounds", "one-pass")
#: Rollouts per solver and round: 10 M Air3D rollouts hold ~2 GB and take hours on a CPU.
MAX_SAMPLES = 10_000_000
#: The delta-level recovery converges in a few rounds; more is a typo.
MAX_ROUNDS = 100
#: Uniform states of the presets' volume estimates (ICRA 2023: S = 1,000,000); V only.
MAX_VOLUME_SAMPLES = 100_000_000

#: ``--verification``: the papers' protocols as bundles of settings (the run options they
#: fix, by option name). An explicit option that contradicts one is refused; the ones
#: left out (``--rollout-samples`` for L4DC, ``--outliers``, the volume and mass sizes) are
#: the protocol's own inputs and may be set.
PRESETS = {
    # Lin & Bansal ICRA 2023: rounds of N(1e-3, 1e-16) = 75,683 states drawn beyond the
    # current level, at most 5; volumes on 1e6 uniform states, mass-sampled violation rate
    "icra2023": {"rollout_epsilon": 1e-3, "rollout_beta": 1e-16, "rollout_rounds": 5,
                 "rollout_dt": 0.0025, "rollout_sampling": "safe", "delta_method": "rounds",
                 "rollout_samples": None, "outliers": 0},
    # Lin & Bansal L4DC 2024: one uniform sample of N, k outliers, eps certified
    "l4dc2024": {"rollout_beta": 1e-16, "rollout_dt": 0.0025, "rollout_sampling": "uniform",
                 "delta_method": "one-pass", "rollout_rounds": 1, "rollout_epsilon": None},
}
#: Defaults of a preset's free inputs.
PRESET_DEFAULTS = {
    "icra2023": {"volume_samples": 1_000_000, "mass_samples": 100_000},
    "l4dc2024": {"samples": 116_485, "outliers": 0, "volume_samples": 1_000_000,
                 "curve_outliers": 100},
}
#: The flag of each preset option (for the refusal).
_FLAGS = {"rollout_epsilon": "--rollout-epsilon", "rollout_beta": "--rollout-beta",
          "rollout_rounds": "--rollout-rounds", "rollout_dt": "--rollout-dt",
          "rollout_sampling": "--rollout-sampling", "delta_method": "--delta-method",
          "rollout_samples": "--rollout-samples", "outliers": "--outliers"}


@dataclass(frozen=True)
class EvaluationSettings:
    """How a run is scored; built from the run options by :meth:`from_options`.

    Attributes
    ----------
    times : tuple of float or None
        Times-to-go at which values are compared (``None``: ``T/2`` and ``T``,
        each snapped to the nearest saved time).
    band_width : float
        Half-width (value units) of the band around the reference BRT boundary.
    rollouts : bool
        Run the rollout verification at all (``--rollout-samples 0`` switches it off).
    samples : int or None
        Marked-safe initial states per solver (``sampling="safe"``) or uniform
        states (``"uniform"``); ``None``: the scenario size ``N(epsilon, beta)``.
    dt : float
        Forward-Euler step of the rollouts.
    sampling : {"safe", "uniform"}
        Rejection-sample states the solver marks safe, or roll out a uniform sample
        and score the marked-safe part.
    disturbance : {"reference", "own", "both"}
        Where the worst-case disturbance comes from.
    epsilon, beta : float
        Scenario guarantee of the delta-level recovery.
    rounds : int
        Maximum rounds of the delta-level recovery (0 disables it).
    seed : int
        Seed of all sampling.
    states : str or None
        ``--rollout-states``: a file of the user's own initial states, rolled out instead of
        a draw (those each solver marks); the statistics then say the sample was given.
    query : {"raw", "recentred"} or None
        ``--query`` (:mod:`reachbench.evaluation.rollouts.query`); ``None``: per solver,
        raw for foreign models, recentred for the project's own.
    record : int
        Trajectories kept for the example-rollout figure.
    verification : {"icra2023", "l4dc2024"} or None
        A paper's protocol (:data:`PRESETS`), which fixes the settings it names.
    outliers : int or None
        One pass: the outliers ``k`` fixed beforehand, ``eps`` then certified from
        ``(N, beta, k)``; ``None``: ``eps`` given and ``k`` the most it allows.
    volume_samples : int or None
        Uniform states on which the presets estimate the learned and recovered volumes.
    mass_samples : int or None
        ICRA 2023: states of the recovered set (from the volume states) rolled out for its
        mass-sampled violation rate; 0 or ``None``: none.
    curve_outliers : int
        L4DC 2024: the eps-against-volume curve runs over ``k = 0 .. curve_outliers``.
    """

    times: tuple[float, ...] | None = None
    band_width: float = 0.05
    rollouts: bool = True
    samples: int | None = None
    dt: float = 0.0025
    sampling: str = "safe"
    disturbance: str = "reference"
    epsilon: float = 1e-3
    beta: float = 1e-16
    rounds: int = 5
    seed: int = 0
    record: int = 12
    eval_samples: int | None = None
    delta_method: str = "rounds"
    rollout_box: float = 2.0
    filter_margin: float = 0.1
    verification: str | None = None
    outliers: int | None = None
    volume_samples: int | None = None
    mass_samples: int | None = None
    curve_outliers: int = 100
    states: str | None = None
    query: str | None = None

    #: Defaults per training profile. ``paper`` is Lin & Bansal's recipe (eps 1e-3,
    #: beta 1e-16: N = 75,683 states a round); ``quick`` keeps eps and loosens beta to
    #: 1e-6 (N = 29,632), because one round of the neural controller costs about 5 ms
    #: per state on a CPU core (400 network gradients); ``ci`` takes seconds (N = 409).
    PROFILE_DEFAULTS = {
        "quick": {"beta": 1e-6},
        "ci": {"epsilon": 0.05, "beta": 1e-4, "rounds": 2, "record": 6},
    }

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> "EvaluationSettings":
        """Read the ``rollout_*``, ``eval_times`` and ``band_width`` run options.

        Raises
        ------
        UsageError
            Naming the option and the fix for a value out of range.
        """
        base = dict(cls.PROFILE_DEFAULTS.get(options.get("profile") or "quick", {}))
        keys = {"samples": "rollout_samples", "dt": "rollout_dt", "sampling": "rollout_sampling",
                "disturbance": "rollout_disturbance", "epsilon": "rollout_epsilon",
                "beta": "rollout_beta", "rounds": "rollout_rounds", "seed": "rollout_seed",
                "record": "rollout_record", "band_width": "band_width", "times": "eval_times",
                "eval_samples": "eval_samples", "delta_method": "delta_method",
                "rollout_box": "rollout_box", "filter_margin": "filter_margin",
                "states": "rollout_states", "query": "query"}
        keys.update({"verification": "verification", "outliers": "outliers",
                     "volume_samples": "volume_samples", "mass_samples": "mass_samples"})
        preset = options.get("verification")
        if preset is not None:
            base.update(_preset(preset, options))
        for field_, key in keys.items():
            if options.get(key) is not None:
                base[field_] = options[key]
        # The rollout seed never follows the training seed (--seed): a seed sweep then
        # varies the network alone, not the network and the rollout sample together.
        if base.get("samples") == 0:  # --rollout-samples 0 switches rollouts off
            base["rollouts"], base["samples"] = False, None
        if base.get("times") is not None:
            base["times"] = tuple(float(t) for t in base["times"])
        if base.get("outliers") is not None and base.get("delta_method") == "one-pass":
            base["epsilon"] = _certify(base, options)
        settings = cls(**base)
        settings.validate()
        return settings

    def validate(self) -> None:
        """Raise :class:`UsageError` for the first setting out of range."""
        if self.sampling not in SAMPLINGS:
            raise UsageError(f"--rollout-sampling {self.sampling!r}: choose from {', '.join(SAMPLINGS)}")
        if self.disturbance not in DISTURBANCES:
            raise UsageError(f"--rollout-disturbance {self.disturbance!r}: choose from "
                             f"{', '.join(DISTURBANCES)}")
        if self.states is not None:
            for value, flag in ((self.verification, "--verification"),
                                (self.samples, "--rollout-samples")):
                if value is not None:
                    raise UsageError(f"{flag} {value!r} with --rollout-states: the states of "
                                     "the file are the sample (no draw); drop one of them")
        if not (isinstance(self.filter_margin, (int, float)) and math.isfinite(self.filter_margin)
                and 0.0 <= self.filter_margin <= 1e3):
            raise UsageError(f"--filter-margin {self.filter_margin!r}: use a value margin "
                             "from 0 (filter only outside the set) to 1000")
        if not (isinstance(self.rollout_box, (int, float)) and math.isfinite(self.rollout_box)
                and 1.0 <= self.rollout_box <= 10.0):
            raise UsageError(f"--rollout-box {self.rollout_box!r}: use 1 (the domain) to 10 "
                             "times the domain's width")
        if not (math.isfinite(self.dt) and self.dt > 0):
            raise UsageError(f"--rollout-dt {self.dt!r}: must be a positive number of seconds")
        if self.samples is not None and not 1 <= int(self.samples) <= MAX_SAMPLES:
            raise UsageError(f"--rollout-samples {self.samples!r}: use 0 (off) or 1 to "
                             f"{MAX_SAMPLES:,}")
        if not 0 < self.epsilon < 1:
            raise UsageError(f"--rollout-epsilon {self.epsilon!r}: must lie in (0, 1)")
        if not 0 < self.beta < 1:
            raise UsageError(f"--rollout-beta {self.beta!r}: must lie in (0, 1)")
        if not 0 <= self.rounds <= MAX_ROUNDS:
            raise UsageError(f"--rollout-rounds {self.rounds!r}: use 0 (off) to {MAX_ROUNDS}")
        check_seed(self.seed, "--rollout-seed")
        if self.delta_method not in DELTA_METHODS:
            raise UsageError(f"--delta-method {self.delta_method!r}: choose from "
                             f"{', '.join(DELTA_METHODS)}")
        if self.outliers is not None and not (isinstance(self.outliers, int)
                                              and 0 <= self.outliers < MAX_SAMPLES):
            raise UsageError(f"--outliers {self.outliers!r}: use a whole number of observed "
                             "outliers from 0")
        if self.outliers and self.delta_method != "one-pass":
            raise UsageError(f"--outliers {self.outliers}: outliers belong to the one pass; "
                             "add --delta-method one-pass (or --verification l4dc2024)")
        if self.outliers is not None and self.samples is not None \
                and self.outliers >= int(self.samples):
            raise UsageError(f"--outliers {self.outliers}: must be below the samples "
                             f"({self.samples})")
        for name, flag in (("volume_samples", "--volume-samples"),
                           ("mass_samples", "--mass-samples")):
            value = getattr(self, name)
            if value is not None and not 0 <= int(value) <= MAX_VOLUME_SAMPLES:
                raise UsageError(f"{flag} {value!r}: use 0 to {MAX_VOLUME_SAMPLES:,}")
        if self.eval_samples is not None and not 1 <= int(self.eval_samples) <= MAX_EVAL_SAMPLES:
            raise UsageError(f"--eval-samples {self.eval_samples!r}: use 1 to {MAX_EVAL_SAMPLES:,}")
        if not self.band_width >= 0:
            raise UsageError(f"band width {self.band_width!r}: must be zero or positive")
        try:
            too_many = self.scenario_size > MAX_SAMPLES
        except ValueError:  # epsilon so small that N overflows
            too_many = True
        if self.rollouts and self.samples is None and too_many:
            raise UsageError(f"--rollout-epsilon {self.epsilon:g} and --rollout-beta {self.beta:g} "
                             f"need more than {MAX_SAMPLES:,} rollouts a round; "
                             "raise epsilon or beta, or set --rollout-samples")

    @property
    def certified(self) -> bool:
        """One pass with ``k`` fixed: eps is certified from ``(N, beta, k)``, not given."""
        return self.delta_method == "one-pass" and self.outliers is not None

    def check_horizon(self, horizon: float) -> None:
        """Raise :class:`UsageError` unless ``horizon / dt`` is a whole number."""
        from reachbench.evaluation.rollouts.simulation import step_count

        try:
            step_count(horizon, self.dt)
        except ValueError as exc:
            raise UsageError(f"--rollout-dt {self.dt:g}: {exc}; choose a dt that divides the "
                             "horizon (--horizon)") from None

    @property
    def scenario_size(self) -> int:
        from reachbench.evaluation.certify.statistics import scenario_sample_size

        return scenario_sample_size(self.epsilon, self.beta)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _certify(base: dict[str, Any], options: Mapping[str, Any]) -> float:
    """The eps that ``(N, beta, k)`` certify (the one pass with k fixed beforehand)."""
    from reachbench.evaluation.certify.conformal import certified_epsilon
    from reachbench.evaluation.certify.one_pass import one_pass_sample_size

    if options.get("rollout_epsilon") is not None:
        raise UsageError(f"--rollout-epsilon {options['rollout_epsilon']!r} with --outliers: "
                         "the one pass then certifies eps from the samples, beta and k; "
                         "drop one of them")
    beta, k = float(base.get("beta", EvaluationSettings.beta)), base["outliers"]
    if not (isinstance(k, int) and k >= 0) or not 0 < beta < 1:
        return EvaluationSettings.epsilon  # validate() names the bad value
    n = base.get("samples") or one_pass_sample_size(EvaluationSettings.epsilon, beta, k)
    base["samples"] = int(n)
    if k >= n:
        return EvaluationSettings.epsilon
    return certified_epsilon(int(n), beta, k)


def _preset(name: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The settings of preset ``name``; a contradicting explicit option is refused."""
    if name not in PRESETS:
        raise UsageError(f"--verification {name!r}: choose from {', '.join(PRESETS)}")
    keys = {"rollout_epsilon": "epsilon", "rollout_beta": "beta", "rollout_rounds": "rounds",
            "rollout_dt": "dt", "rollout_sampling": "sampling", "delta_method": "delta_method",
            "rollout_samples": "samples", "outliers": "outliers"}
    fixed = {}
    for option, value in PRESETS[name].items():
        given = options.get(option)
        if given is not None and given != value:
            wanted = "left out" if value is None else f"{value!r}"
            raise UsageError(f"{_FLAGS[option]} {given!r} contradicts --verification {name} "
                             f"(which needs it {wanted}); drop one of them")
        if value is not None or option == "rollout_samples":
            fixed[keys[option]] = value
    return {**PRESET_DEFAULTS[name], **fixed}


def validate_options(request) -> None:
    """Reject bad evaluation options before any solver runs (for ``cmd_run``)."""
    from reachbench.evaluation.distributed.pool import check_options

    settings = EvaluationSettings.from_options(request.options)
    check_options(request.options, request.system)  # --scheduler / --rollout-workers
    request.evaluation_times()  # times outside [0, T]
    if settings.rollouts and rollouts_supported(request.system, request.options) is None:
        settings.check_horizon(float(request.times[-1]))


def rollouts_supported(system, options: Mapping[str, Any]) -> str | None:
    """``None`` when rollouts apply to this problem, else the reason they do not.

    Avoid BRTs, reach BRTs and BRSs and (reach-avoid) BRATs have a rollout criterion
    (:mod:`reachbench.evaluation.rollouts.outcomes`); an avoid BRS, whose claim concerns the
    time ``T`` alone, has none.
    """
    from reachbench.evaluation.rollouts.outcomes import problem_sense

    try:
        problem_sense(system, options.get("problem"))
    except ValueError as exc:
        return f"rollout verification: {exc}"
    return None
