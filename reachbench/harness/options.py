"""The run options: one table, one row per option, the only place each is described.

A row holds the option's name (its key in :attr:`RunSpec.options`, or a field of the
request such as ``grid``), how its text is parsed, its default, its check, its help,
its command-line group, choices and metavar. ``reachbench run`` and ``reachbench verify``
generate their flags and ``--help`` from it (:mod:`reachbench.cli.run`); the command
line, :func:`reachbench.verify` and :meth:`RunSpec.build` all check values through
:func:`coerce` and :func:`check_options`, so each door refuses a bad value with the
same line.

A default decided at run time by the module that uses it (the rollouts' ``dt``, the
grid solver's step limit) is not copied here: ``owner`` names that constant as
``"module:attribute.path"`` and the help shows it from there (the command line resolves
it, since those modules sit above this layer or import torch). ``profiles`` names a
``{profile: {field: value}}`` table whose entries change it per training profile.

This module is longer than most (about 395 lines): the table is one row per option and
splitting it would give the options two owners again.
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.threads import AUTO_TEXT as AUTO_THREADS
from reachbench.harness.runners.training_size import DEFAULT_MAX_POINT_STEPS

#: More threads than this is a typo, not a machine (torch and numba refuse far less).
MAX_THREADS = 4096
#: ``reachbench verify`` scores against a grid up to this dimension (101 nodes per axis
#: fit in memory); beyond it the system's projection or bound is the reference.
VERIFY_GRID_DIM = 3
#: The training profiles (neural/profiles.py), in the order ``--help`` lists them.
PROFILES = ("quick", "paper", "ci", "sweep")
ACCURACIES = ("low", "medium", "high", "very_high")
EVALUATION = "reachbench.evaluation.settings:"
PROFILE_TABLE = EVALUATION + "EvaluationSettings.PROFILE_DEFAULTS"


def seed(text: str) -> int:
    """Parse a seed that torch, numpy and the rollouts all accept (``0 <= SEED < 2**63``)."""
    from reachbench.core.seeds import check_seed

    try:
        value = int(text)
        check_seed(value, "")
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    except UsageError:
        raise argparse.ArgumentTypeError(f"{text!r} must lie in 0 .. 2**63 - 1") from None
    return value


def grid(text: str) -> tuple[int, ...] | int:
    """Parse ``--grid``: one size for every axis or one per axis, comma-separated.

    Raises
    ------
    UsageError
        For anything but positive integers separated by commas.
    """
    try:
        sizes = tuple(int(s) for s in text.split(","))
    except ValueError:
        raise UsageError(f"--grid {text!r}: expected a positive integer or a comma-separated list") from None
    for s in sizes:
        if s <= 0:
            raise UsageError(f"--grid {text!r}: grid sizes must be positive integers")
    return sizes[0] if len(sizes) == 1 else sizes


def times_list(text: str) -> tuple[float, ...]:
    """Parse comma-separated times-to-go (``eval_times``)."""
    return tuple(float(s) for s in text.split(","))


def _positive_seconds(value, system) -> None:
    if not (math.isfinite(value) and value > 0):
        raise UsageError(f"--horizon {value}: must be a positive number of seconds")


def _threads(value, system) -> None:
    if not 1 <= value <= MAX_THREADS:
        raise UsageError(f"--threads {value}: use 1 to {MAX_THREADS}")


def _max_steps(value, system) -> None:
    if value < 1:
        raise UsageError(f"--max-steps {value}: must be a positive integer")


def _rollout_states(value, system) -> None:
    from reachbench.core.state_file import read_states

    read_states(value, system)  # without the system: the file alone (its shape comes later)


def _filter_margin(value, system) -> None:
    if system is not None and not hasattr(system, "nominal_control"):
        raise UsageError(f"--filter-margin {value:g}: {system.name} has no nominal "
                         "controller, so there is no safety filter to tune; drop the flag")


@dataclass(frozen=True)
class Option:
    """One run option (see the module's docstring).

    ``parse`` turns the option's text into its value (``None``: a switch, a list of
    ``NAME=VALUE`` or a path); ``check(value, system)`` raises :class:`UsageError`
    for a value out of range (``system`` is ``None`` before the system is known);
    ``stored``: a key of :attr:`RunSpec.options` (else a field of the request);
    ``flag`` ``None``: no command-line flag (a notebook's option);
    ``text``: the default in words where no value is one (or words after ``owner``'s).
    """

    name: str
    help: str
    group: str = ""
    parse: Callable[[str], Any] | None = None
    default: Any = None
    owner: str | None = None
    profiles: str | None = None
    text: str | None = None
    check: Callable[[Any, Any], None] | None = None
    choices: tuple[str, ...] = ()
    metavar: str | None = None
    action: str | None = None
    flag: str | None = ""
    stored: bool = True
    commands: tuple[str, ...] = ("run", "verify")

    @property
    def cli_flag(self) -> str | None:
        """The long flag (``--rollout-dt``), or ``None`` for an option without one."""
        if self.flag is None:
            return None
        return self.flag or "--" + self.name.replace("_", "-")


G, N, E, R = ("grid solver", "neural solver", "reference and evaluation set",
              "rollout verification (the comparison after the solvers)")
#: The flags a model card replaced, and the card key that says it now.
REMOVED: Mapping[str, str] = MappingProxyType({
    "deepreach_angle_alpha": "normalisation.angle_alpha (or state_mean and state_var)",
    "deepreach_value_scale": "normalisation.value_var and value_normto (scale = var / normto)",
    "deepreach_value_offset": "normalisation.value_mean",
    "deepreach_tmin": "normalisation.tmin", "deepreach_tmax": "normalisation.tmax",
    "deepreach_form": "normalisation.form"})
OPTIONS: tuple[Option, ...] = (
    Option("solvers", "comma-separated solvers, e.g. grid,neural", parse=str, default="grid",
           stored=False, commands=("run",)),
    Option("solvers", "comma-separated solvers, e.g. grid,neural", parse=str, stored=False,
           text=f"grid,neural up to {VERIFY_GRID_DIM}-D, else neural", commands=("verify",)),
    Option("grid", "nodes per axis: one number for every axis or one per axis", parse=grid,
           default=101, metavar="N[,N...]", stored=False),
    Option("accuracy", "grid scheme preset: low=first/RK1, medium=ENO2/RK2, high=WENO3/RK3, "
           "very_high=WENO5/RK3", parse=str, default="very_high", choices=ACCURACIES),
    Option("horizon", "time horizon T", parse=float, text="the system's", stored=False,
           check=_positive_seconds),
    Option("times", "number of equally spaced saved times in [0, T]", parse=int, default=11,
           stored=False),
    Option("set", "override a system parameter (repeatable), e.g. --set omega_max=2.5",
           action="append", metavar="NAME=VALUE", stored=False),
    Option("problem", "BRT (clamp with the target), BRS (no clamp) or BRAT (needs an obstacle)",
           parse=str, choices=("brt", "brs", "brat"), text="the system's"),
    Option("out", "run folder: a new path or an empty folder",
           text="RESULTS/runs/SYSTEM-YYYYmmdd-HHMMSS-xxxxxx", stored=False),
    Option("overwrite", "replace an existing run folder at --out (only one written by "
           "`reachbench run`, holding nothing else)", action="store_true", stored=False),
    Option("results", "results folder holding the cache", text="$REACHBENCH_RESULTS or ./results",
           stored=False),
    Option("no_cache", "neither read nor write cached results", action="store_true",
           stored=False),
    # grid solver
    Option("dtype", "working precision", G, str, "float64", choices=("float64", "float32")),
    Option("dissipation", "Lax-Friedrichs dissipation bound", G, str, "global",
           choices=("global", "local")),
    Option("cfl", "CFL number", G, float, 0.75),
    Option("save", "keep the values at every saved time or only at the horizon", G, str, "all",
           choices=("all", "last")),
    Option("threads", "CPU threads for numba and torch", G, int, text=AUTO_THREADS,
           check=_threads),
    Option("max_steps", "refuse a solve whose CFL rule needs more time steps than this (the "
           "estimate comes with the refusal)", G, int, owner="gridsolver.steps:DEFAULT_MAX_STEPS",
           metavar="N", check=_max_steps),
    # neural solver
    Option("profile", "training profile: quick (CPU, minutes), paper (GPU), ci (seconds), "
           "sweep (a cell of a CPU sweep, a few minutes on one core)", N, str, "quick",
           choices=PROFILES),
    Option("device", "torch device, cpu or cuda", N, str, "cpu"),
    Option("seed", "seed of the training (0 <= SEED < 2**63)", N, seed, 0),
    Option("resume", "continue an interrupted training run", N, default=False,
           action="store_true"),
    Option("max_point_steps", "refuse a training whose steps x points exceed this (the "
           "estimate comes with the refusal)", N, int, text=f"{DEFAULT_MAX_POINT_STEPS:g}",
           metavar="N"),
    Option("checkpoint", "evaluate this trained model instead of training one: a model.pt, a "
           "DeepReach .pth, or a DeepReach run folder (system parameters, network and "
           "normalisation read from its orig_opt.pickle)", N, text="none, train one",
           commands=("run",)),
    Option("dynamics", "read the DeepReach run folder of --checkpoint (or RUN_DIR) through your "
           "own DeepReach dynamics class: PATH is your DeepReach checkout or its "
           "dynamics/dynamics.py; the class orig_opt.pickle names is imported from it (its code "
           "runs), built from the folder's options and adapted as the system (domain, periodic "
           "axes, dynamics, optimal inputs, the network's coord_to_input/io_to_value/io_to_dv; "
           "estimated Lax-Friedrichs bounds x 1.5 where the class gives none)", N,
           text="the classes reachbench ships", metavar="PATH"),
    Option("checkpoint_format", "layout of --checkpoint", N, str, choices=("native", "deepreach"),
           text="deepreach for a DeepReach run folder (or a .pth in one), else native"),
    Option("checkpoint_epoch", "a DeepReach run folder's training/checkpoints/"
           "model_epoch_NNNN.pth", N, int, text="model_final.pth", metavar="N"),
    Option("projection", "clamp the network's V like the grid's solution, min(V, l) for a BRT "
           "(max(min(V, l), g) for a BRAT), a bound the exact value obeys; auto: on for "
           "models trained here, off for --checkpoint-format deepreach (judged as DeepReach's "
           "code would use it)", N, str, "auto", choices=("auto", "on", "off")),
    Option("neural_overrides", "override a training setting of the profile (repeatable), e.g. "
           "--neural-set steps=5000", N, default=MappingProxyType({}), action="append",
           metavar="NAME=VALUE", flag="--neural-set"),
    Option("card", "a model card (TOML): the system, the network and its normalisation in one "
           "file, for a model outside a run folder (`reachbench card RUN_DIR` prints a "
           "folder's); its weights file is the model unless --checkpoint names one", N,
           text="none", metavar="CARD.toml"),
    # reference and evaluation set
    Option("reference", "what the solvers are scored against: a solver of the run (exact: "
           "grid, hj, neural), a projection of the system (collision6d: air3d-projection), a "
           "bound (collision9d: pairwise; narrowpassage10d: single-car), or none", E, str,
           text="grid when it runs, else the system's projection, else its bound",
           metavar="NAME"),
    Option("reference_grid", "nodes per axis of a projection reference's grid", E, int,
           text="--grid", metavar="N"),
    Option("reference_check", "estimate the grid reference's own error from a solve on 2/3 of "
           "its nodes per axis (Richardson, cached); auto: on for grid references", E, str,
           "auto", choices=("auto", "on", "off")),
    Option("score_finite_part", "score a solver that is NaN or infinite on part of the "
           "evaluation set on the rest, labelled partial", E, default=False,
           action="store_true", text="such a solver is refused, exit 3"),
    Option("eval_samples", "score on N seeded uniform states instead of the grid's nodes", E,
           int, text="the nodes, or 200,000 states above 4-D or without a reference on the "
           "run's grid", metavar="N"),
    Option("eval_times", "times-to-go the values are compared at", E, times_list,
           text="T/2 and T", flag=None),
    Option("band_width", "half-width of the band around the reference boundary (value units)",
           E, float, owner=EVALUATION + "EvaluationSettings.band_width", flag=None),
    # rollout verification
    Option("rollout_samples", "initial states marked safe to roll out per solver; 0 switches "
           "rollouts off", R, int, text="the scenario size N(eps, beta) of --rollout-epsilon "
           "and --rollout-beta", metavar="N"),
    Option("rollout_dt", "forward-Euler step in seconds; T/DT must be an integer", R, float,
           owner=EVALUATION + "EvaluationSettings.dt", metavar="DT"),
    Option("rollout_sampling", "draw states the solver marks safe (safe) or roll out a uniform "
           "sample and score its marked-safe part (uniform)", R, str,
           owner=EVALUATION + "EvaluationSettings.sampling", choices=("safe", "uniform")),
    Option("rollout_states", "roll out exactly the states of FILE (a .npy or .csv of N x n "
           "states in the system's units) that each solver marks, with no draw of its own; "
           "every state's outcome goes to rollout_states-SOLVER-DISTURBANCE.csv in the run "
           "folder", R, str, metavar="FILE", text="a draw", check=_rollout_states),
    Option("query", "where the rollouts ask a solver about the state: raw (the state itself, "
           "neither recentred nor clamped into the box, as DeepReach's code asks its network) "
           "or recentred (multivehicle9d: every car moved so the centroid sits at the origin, "
           "then clamped)", R, str, choices=("raw", "recentred"),
           text="raw for models not trained here (a DeepReach checkpoint, a model handed over "
           "in Python), recentred for the project's own solvers"),
    Option("rollout_disturbance", "worst-case disturbance from the grid reference, from the "
           "solver's own value function, or both", R, str,
           owner=EVALUATION + "EvaluationSettings.disturbance",
           choices=("reference", "own", "both")),
    Option("rollout_box", "the grid reference's worst-case disturbance also covers a box SCALE "
           "times the domain's width (a second, coarser solve), so rollouts that leave the "
           "domain stay verified; 1: the domain only", R, float, 2.0, metavar="SCALE"),
    Option("filter_margin", "systems with a nominal controller (narrowpassage10d): the safety "
           "filter applies the solver's optimal input once V > -M, else the nominal one", R,
           float, 0.1, metavar="M", check=_filter_margin),
    Option("rollout_epsilon", "delta-level recovery: guaranteed violation rate", R, float,
           owner=EVALUATION + "EvaluationSettings.epsilon", profiles=PROFILE_TABLE,
           metavar="EPS"),
    Option("rollout_beta", "delta-level recovery: confidence 1 - BETA", R, float,
           owner=EVALUATION + "EvaluationSettings.beta", profiles=PROFILE_TABLE,
           metavar="BETA"),
    Option("rollout_rounds", "delta-level recovery: most rounds; 0 switches it off", R, int,
           owner=EVALUATION + "EvaluationSettings.rounds", profiles=PROFILE_TABLE,
           metavar="R"),
    Option("rollout_record", "trajectories kept for the example-rollout figure", R, int,
           owner=EVALUATION + "EvaluationSettings.record", profiles=PROFILE_TABLE, flag=None),
    Option("delta_method", "delta-level recovery: rounds of samples from the recovered set (a "
           "rate within it) or one uniform pass (a share of the domain; avoid problems)", R,
           str, owner=EVALUATION + "EvaluationSettings.delta_method",
           choices=("rounds", "one-pass")),
    Option("verification", "a paper's protocol as one bundle (explicit options that contradict "
           "it are refused): icra2023, rounds at eps 1e-3, beta 1e-16 (N = 75,683), then "
           "volumes on 1e6 uniform states and a mass-sampled violation rate; l4dc2024, one "
           "uniform pass of N = 116,485 (--rollout-samples), beta 1e-16, k outliers "
           "(--outliers) -> certified eps, assured volume, the eps-against-volume curve", R,
           str, choices=("icra2023", "l4dc2024"), text="none"),
    Option("outliers", "one pass: outliers allowed, fixed beforehand; eps is then certified "
           "from the samples, beta and K", R, int,
           owner=EVALUATION + "PRESET_DEFAULTS.l4dc2024.outliers", text="under l4dc2024",
           metavar="K"),
    Option("volume_samples", "--verification: uniform states of the volume estimates", R, int,
           owner=EVALUATION + "PRESET_DEFAULTS.icra2023.volume_samples", metavar="S"),
    Option("mass_samples", "--verification icra2023: recovered states rolled out for the "
           "mass-sampled violation rate", R, int,
           owner=EVALUATION + "PRESET_DEFAULTS.icra2023.mass_samples", metavar="M"),
    Option("rollout_seed", "seed of the rollout sampling (0 <= SEED < 2**63), independent of "
           "--seed", R, seed, owner=EVALUATION + "EvaluationSettings.seed"),
    Option("rollout_scheduler", "split the rollouts over an existing dask cluster's workers "
           "(same states, seeds and verdict; needs reachbench[sweeps])", R, str,
           metavar="ADDRESS", flag="--scheduler", text="none"),
    Option("rollout_workers", "split the rollouts over N local dask worker processes (like "
           "`reachbench sweep --workers`)", R, int, text="this process alone", metavar="N"),
)
#: The options of :attr:`RunSpec.options` by name.
STORED: Mapping[str, Option] = MappingProxyType({o.name: o for o in OPTIONS if o.stored})
#: The request's own fields (grid, times, ...) by name (``solvers``: ``run``'s row).
FIELDS: Mapping[str, Option] = MappingProxyType(
    {o.name: o for o in reversed(OPTIONS) if not o.stored})
#: Every run option and the value :meth:`RunSpec.build` fills in when it is not given
#: (``None``: decided by its owner, the system or the profile, as ``--help`` says).
DEFAULT_OPTIONS: Mapping[str, Any] = MappingProxyType(
    {name: (dict(o.default) if isinstance(o.default, Mapping) else o.default)
     for name, o in STORED.items()})


def _label(option: Option) -> str:
    return option.cli_flag or option.name


def coerce(option: Option, value: Any, text: bool = True) -> Any:
    """``value`` checked and converted as the command line would take its text.

    A value of the option's own type passes as it is; anything else is read as the
    text the command line would be given (``grid=(41, 41)`` as ``41,41``,
    ``rollout_samples=2.5`` as ``2.5``), so each door refuses it with the same words.
    ``text=False`` (a :class:`RunSpec` built in code): a string is no number, and a
    seed or a list of times is left to its consumer's check.

    Raises
    ------
    UsageError
        ``argument --FLAG: ...`` in argparse's words (or the parser's own message).
    """
    if value is None:
        return None
    flag = _label(option)
    if option.action == "store_true":
        if not isinstance(value, bool):
            raise UsageError(f"argument {flag}: {value!r} is a switch; give True or False")
        return value
    if option.action == "append":
        return value
    if option.parse is None:  # a path (--out, --results, --checkpoint, --dynamics, --card)
        if not isinstance(value, (str, os.PathLike)):
            raise UsageError(f"argument {flag}: {value!r} is not a path; give a file or folder "
                             "name")
        return value
    if not text and option.parse not in (int, float, str):
        return value  # e.g. check_seed names the seed and its range where it is used
    if not text and isinstance(value, str) and option.parse is not str:
        raise UsageError(f"argument {flag}: {value!r} is text; give a {option.parse.__name__}")
    if option.parse in (int, float, str) and type(value) in (option.parse, *(
            (int,) if option.parse is float else ())):
        parsed = option.parse(value)  # the fast path: already of its type (an int for a float)
    else:
        text = (",".join(map(str, value)) if isinstance(value, (tuple, list)) else str(value))
        try:
            parsed = option.parse(text)
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"argument {flag}: {exc}") from None
        except ValueError:
            name = getattr(option.parse, "__name__", "")
            raise UsageError(f"argument {flag}: invalid {name} value: {text!r}") from None
    if option.choices and parsed not in option.choices:
        raise UsageError(f"argument {flag}: invalid choice: {parsed!r} (choose from "
                         f"{', '.join(map(repr, option.choices))})")
    return parsed


def check_options(options: Mapping[str, Any], system=None, text: bool = True) -> dict[str, Any]:
    """The given run options, each coerced (:func:`coerce`) and checked; ``None`` dropped.

    Raises
    ------
    UsageError
        For an unknown option or the first bad value.
    """
    for name in options:
        if name in REMOVED:
            raise UsageError(removed_hint(name))
    unknown = sorted(set(options) - set(STORED))
    if unknown:
        raise UsageError(f"unknown run option {unknown[0]!r}; valid: {', '.join(STORED)}")
    out = {}
    for name, value in options.items():
        option = STORED[name]
        value = coerce(option, value, text)
        if value is None:
            continue
        if option.check is not None:
            option.check(value, system)
        out[name] = value
    return out


def removed_hint(name: str) -> str:
    """The one line for a flag a model card replaced (``name``: its option name)."""
    flag = "--" + name.replace("_", "-")
    return (f"{flag} is gone: describe the model in a card (--card CARD.toml) with "
            f"{REMOVED[name]}; `reachbench card RUN_DIR` prints one to start from")


def check_field(name: str, value: Any) -> Any:
    """A request field (``grid``, ``times``, ``horizon``, ``solvers``) coerced and checked."""
    option = FIELDS[name]
    value = coerce(option, option.default if value is None else value)
    if value is not None and option.check is not None:
        option.check(value, None)
    return value
