"""DeepReach's dynamics classes in reachbench terms: which system, which parameters, which
normalisation.

A DeepReach run folder names its dynamics class (``dynamics_class`` in
``orig_opt.pickle``) and stores that class's constructor arguments beside it; the
normalisation constants live in the class's code, not in the file. This table says,
for each class reachbench knows, which registered system it is, how its options map
onto the system's parameters, and the constants its code uses (facts of the public
DeepReach code family, ``../shared/reference/deepreach-models.md``): the model sees
``(t, (x - state_mean) / state_var)`` and returns ``out`` with
``V = out * value_var / value_normto + value_mean`` (``+ l(x)`` instead of the mean
for a ``diff_model``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

from reachbench.core.errors import UsageError

#: The route for a system reachbench does not ship (built by ``reachbench run``).
EXTERNAL_SYSTEM = "path/to/my_system.py:MySystem"


@dataclass(frozen=True)
class Option:
    """One constructor argument of a dynamics class and the system parameter it sets.

    ``default`` is what the class's code fixes when the pickle does not carry the
    option (``MultiVehicleCollision`` stores none); ``None``: the option is required.
    """

    name: str
    parameter: str | None
    default: Any = None
    kind: str = "number"  # a key of TYPES


@dataclass(frozen=True)
class DynamicsClass:
    """A DeepReach dynamics class reachbench can verify.

    Attributes
    ----------
    name : str
        The class name in ``orig_opt.pickle`` (``dynamics_class``).
    system : str
        The reachbench system (``reachbench list systems``).
    options : tuple of Option
        Constructor arguments -> system parameters.
    state_mean, state_var : callable
        ``(options) -> tuple``: the input normalisation per state axis.
    value : tuple of float
        ``(value_mean, value_var, value_normto)``.
    modes : tuple of str
        The ``set_mode`` values the class supports.
    """

    name: str
    system: str
    options: tuple[Option, ...]
    state_mean: Callable[[Mapping[str, Any]], tuple[float, ...]]
    state_var: Callable[[Mapping[str, Any]], tuple[float, ...]]
    value: tuple[float, float, float] = (0.25, 0.5, 0.02)
    modes: tuple[str, ...] = ("avoid",)
    extra: Mapping[str, Any] = field(default_factory=dict)

    def option(self, opts: Mapping[str, Any], name: str, where: str) -> Any:
        """The value of constructor argument ``name`` (its default when absent)."""
        spec = next(o for o in self.options if o.name == name)
        if name in opts:
            return opts[name]
        if spec.default is None:
            raise UsageError(f"{where}: the options of {self.name} lack {name!r}; this is not a "
                             "run folder of the DeepReach version reachbench reads")
        return spec.default

    def trained_box(self, opts: Mapping[str, Any]) -> list[tuple[float, float]]:
        """The box the model was trained on: ``state_mean +/- state_var`` per axis (DeepReach
        samples the network's normalised input uniformly in ``[-1, 1]``)."""
        return [(m - v, m + v) for m, v in zip(self.state_mean(opts), self.state_var(opts))]

    def parameters(self, opts: Mapping[str, Any], where: str) -> dict[str, Any]:
        """The system parameters the options set (``set_mode`` included where it is one)."""
        out = {}
        for spec in self.options:
            if spec.parameter is not None:
                value = self.option(opts, spec.name, where)
                check_types({spec.name: value}, {spec.name: spec.kind}, where)
                out[spec.parameter] = float(value) if spec.kind == "number" else value
        return out


def _number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value)


#: What an option of each kind may hold, and how a message names it.
TYPES: dict[str, tuple[Callable[[Any], bool], str]] = {
    "number": (_number, "a finite number"),
    "count": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
              "a non-negative integer"),
    "text": (lambda v: isinstance(v, str), "a string"),
    "flag": (lambda v: isinstance(v, bool), "True or False"),
    "activation": (lambda v: isinstance(v, str) or isinstance(v, list)
                   and all(isinstance(a, str) for a in v), "a string or a list of strings"),
}


def check_types(opts: Mapping[str, Any], kinds: Mapping[str, str], where: str) -> None:
    """Refuse an option of ``opts`` whose value is not of its kind in ``kinds`` (absent or
    ``None``: fine, the reader's default applies).

    Raises
    ------
    UsageError
        One line naming the option, its value and the type expected.
    """
    for name, kind in kinds.items():
        if opts.get(name) is not None:
            test, expected = TYPES[kind]
            if not test(opts[name]):
                raise UsageError(f"{where}: option {name}={opts[name]!r} "
                                 f"({type(opts[name]).__name__}) is not {expected}; this is "
                                 "not an options file DeepReach wrote (restore orig_opt.pickle)")


def _alpha(opts: Mapping[str, Any], default: float = 1.2) -> float:
    alpha = opts.get("angle_alpha_factor", default)
    if not (isinstance(alpha, (int, float)) and math.isfinite(alpha) and alpha > 0):
        raise UsageError(f"angle_alpha_factor={alpha!r} in the options: must be a positive number")
    return float(alpha)


def _dubins_var(opts):
    return (1.0, 1.0, _alpha(opts) * math.pi)


def _multi_var(opts):
    return (1.0,) * 6 + (_alpha(opts) * math.pi,) * 3


CLASSES: dict[str, DynamicsClass] = {c.name: c for c in (
    DynamicsClass(
        "Dubins3D", "dubins3d",
        (Option("goalR", "goal_r"), Option("velocity", "velocity"),
         Option("omega_max", "omega_max"), Option("set_mode", "set_mode", kind="text"),
         Option("angle_alpha_factor", None, 1.2)),
        state_mean=lambda opts: (0.0, 0.0, 0.0), state_var=_dubins_var,
        modes=("avoid", "reach")),
    DynamicsClass(
        "MultiVehicleCollision", "multivehicle9d",
        # the class fixes its constants in code; a later version that stores them is read
        (Option("velocity", "velocity", 0.6), Option("omega_max", "omega_max", 1.1),
         Option("collisionR", "collision_r", 0.25), Option("angle_alpha_factor", None, 1.2)),
        state_mean=lambda opts: (0.0,) * 9, state_var=_multi_var),
    DynamicsClass(
        "Air3D", "air3d",
        (Option("collisionR", "beta"), Option("velocity", "v_e"), Option("velocity", "v_p"),
         Option("omega_max", "omega_max"), Option("angle_alpha_factor", None, 1.2)),
        state_mean=lambda opts: (0.0, 0.0, 0.0), state_var=_dubins_var),
)}


def dynamics_class(opts: Mapping[str, Any], where: str) -> DynamicsClass:
    """The entry of :data:`CLASSES` the options name.

    Raises
    ------
    UsageError
        Without ``dynamics_class``, or for a class reachbench does not know (naming it
        and the way to give a system of one's own).
    """
    name = opts.get("dynamics_class")
    if name is None:
        raise UsageError(f"{where}: the options name no dynamics_class; reachbench reads the run "
                         "folders of DeepReach's public_release code (orig_opt.pickle with "
                         "dynamics_class); for an older file pass --checkpoint FILE.pth with "
                         "--checkpoint-format deepreach and --card CARD.toml")
    if name not in CLASSES:
        raise UsageError(f"{where}: dynamics_class {name!r} has no reachbench system (known: "
                         f"{', '.join(sorted(CLASSES))}); give the system yourself as "
                         f"`reachbench run {EXTERNAL_SYSTEM} ...`")
    return CLASSES[name]
