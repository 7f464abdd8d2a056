"""Model cards: one TOML file that describes a trained value network outside a run folder.

A card says which system a network was trained for and how it reads its input and
writes its value, in DeepReach's names where DeepReach has one::

    system = "dubins3d"                  # a reachbench system, or FILE.py:CLASS (relative
    weights = "model_final.pth"          #   to the card); the weights, relative to the card
    problem = "brt"                      # optional: the system's default

    [parameters]                         # optional: the system's parameters
    velocity = 0.6

    [network]
    depth = 4                            # activated layers (DeepReach's num_hl + 1)
    width = 512                          # DeepReach's num_nl
    activation = "sine"                  # or one name per activated layer
    input = ["t", "x", "y", "theta"]     # optional: the input channels, in order

    [normalisation]
    state_mean = [0.0, 0.0, 0.0]         # per axis; or angle_alpha = 1.2 instead of both
    state_var = [1.0, 1.0, 3.7699]
    value_mean = 0.25
    value_var = 0.5
    value_normto = 0.02
    form = "vanilla"                     # vanilla | diff (DeepReach's diff_model) | exact
    tmin = 0.0
    tmax = 1.0

The network sees the channels of ``input``: ``t`` (the raw time-to-go), an axis name
(``(x - state_mean) / state_var``, periodic axes wrapped into the domain first),
``sin(AXIS)`` / ``cos(AXIS)`` of the raw state, or ``0`` (a zero channel). No other
expression is read. ``V = out * value_var / value_normto + value_mean`` (``vanilla``),
``+ l(x)`` instead of the mean (``diff``) or ``l(x) + t * value_var / value_normto * out``
(``exact``). ``angle_alpha`` instead of ``state_mean``/``state_var``: each axis enters
as ``(x - centre) / half-width`` of the domain, a periodic one divided by ``alpha`` more.

Reading a card imports neither torch nor numba: every key is checked here (unknown keys
are named with the nearest valid one), so that a bad card stops a run before any solve.
About 310 lines: the schema, its checks and the TOML writer are one format, kept together.
"""

from __future__ import annotations

import difflib
import json
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError

FORMS = ("vanilla", "diff", "exact")
#: Keys of each table: ``(kind, required)``; the top level is the table ``""``.
SCHEMA: dict[str, dict[str, tuple[str, bool]]] = {
    "": {"system": ("text", True), "weights": ("text", False), "problem": ("text", False),
         "parameters": ("table", False), "network": ("table", True),
         "normalisation": ("table", True)},
    "network": {"depth": ("count", True), "width": ("count", True),
                "activation": ("names", False), "input": ("names", False)},
    "normalisation": {"state_mean": ("numbers", False), "state_var": ("numbers", False),
                      "angle_alpha": ("number", False), "value_mean": ("number", True),
                      "value_var": ("number", True), "value_normto": ("number", True),
                      "form": ("text", True), "tmin": ("number", True),
                      "tmax": ("number", True)},
}
#: DeepReach's option names that a card spells otherwise.
RENAMED = {"diff_model": 'form = "diff"', "deepReach_model": "form", "num_hl": "depth (num_hl + 1)",
           "num_nl": "width", "tMin": "tmin", "tMax": "tmax", "model": "activation",
           "angle_alpha_factor": "angle_alpha", "dynamics_class": "system"}
_CHANNEL = re.compile(r"^(sin|cos)\((\w+)\)$")


def _finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


_KINDS = {
    "text": (lambda v: isinstance(v, str), "a string"),
    "table": (lambda v: isinstance(v, dict), "a table"),
    "count": (lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 1,
              "a positive integer"),
    "number": (_finite, "a finite number"),
    "numbers": (lambda v: isinstance(v, list) and bool(v) and all(map(_finite, v)),
                "a list of finite numbers"),
    "names": (lambda v: isinstance(v, str) or isinstance(v, list) and bool(v)
              and all(isinstance(a, str) for a in v), "a string or a list of strings"),
}


def parse_channel(text: str, axis_names: tuple[str, ...]) -> tuple[str, int]:
    """``(kind, axis)`` of one input channel: ``t``, ``0``, an axis name, ``sin(AXIS)``,
    ``cos(AXIS)`` (``axis`` -1 for ``t`` and ``0``).

    Raises
    ------
    ValueError
        For anything else, naming the channels there are.
    """
    if text in ("t", "0"):
        return text, -1
    m = _CHANNEL.match(text)
    kind, name = (m.group(1), m.group(2)) if m else ("x", text)
    if name not in axis_names:
        raise ValueError(f"input channel {text!r} is not t, 0, an axis ({', '.join(axis_names)}) "
                         "or sin(AXIS) / cos(AXIS)")
    return kind, axis_names.index(name)


@dataclass(frozen=True)
class ModelCard:
    """A card's content, checked (see the module's docstring for each key).

    ``source`` is the card's file (``None``: built in code); ``weights`` is resolved
    against its folder; ``state_mean``/``state_var`` are ``None`` when ``angle_alpha``
    is given; ``channels`` ``None``: the default ``(t, every axis)``.
    """

    system: str
    depth: int
    width: int
    value_mean: float
    value_var: float
    value_normto: float
    form: str
    tmin: float
    tmax: float
    activation: Any = "sine"
    channels: tuple[str, ...] | None = None
    state_mean: tuple[float, ...] | None = None
    state_var: tuple[float, ...] | None = None
    angle_alpha: float | None = None
    parameters: dict[str, Any] = field(default_factory=dict)
    problem: str | None = None
    weights: Path | None = None
    source: Path | None = None

    @property
    def where(self) -> str:
        return f"--card {self.source}" if self.source is not None else "model card"

    @property
    def value_scale(self) -> float:
        """``value_var / value_normto``: what the network's output is multiplied by."""
        return self.value_var / self.value_normto

    def check_system(self, system) -> None:
        """Refuse per-axis constants or channels that do not fit ``system`` (one line)."""
        n = system.state_dim
        for key in ("state_mean", "state_var"):
            value = getattr(self, key)
            if value is not None and len(value) != n:
                raise UsageError(f"{self.where}: normalisation.{key} has {len(value)} entries, "
                                 f"but {system.name} has {n} axes ({', '.join(system.axis_names)})")
        for channel in self.channels or ():
            try:
                parse_channel(channel, tuple(system.axis_names))
            except ValueError as exc:
                raise UsageError(f"{self.where}: network.input: {exc}") from None

    def to_dict(self) -> dict[str, Any]:
        """The card as TOML-ready tables (the weights as the path it was resolved to)."""
        top: dict[str, Any] = {"system": self.system}
        if self.weights is not None:
            top["weights"] = str(self.weights)
        if self.problem is not None:
            top["problem"] = self.problem
        if self.parameters:
            top["parameters"] = dict(self.parameters)
        net = {"depth": self.depth, "width": self.width, "activation": self.activation}
        if self.channels is not None:
            net["input"] = list(self.channels)
        norm: dict[str, Any] = ({"angle_alpha": self.angle_alpha} if self.angle_alpha is not None
                                else {"state_mean": list(self.state_mean),
                                      "state_var": list(self.state_var)})
        norm.update(value_mean=self.value_mean, value_var=self.value_var,
                    value_normto=self.value_normto, form=self.form, tmin=self.tmin,
                    tmax=self.tmax)
        return {**top, "network": net, "normalisation": norm}


def _unknown(key: str, table: str, where: str) -> UsageError:
    name = f"{table}.{key}" if table else key
    if key in RENAMED:
        return UsageError(f"{where}: unknown key {name!r}; a card spells it {RENAMED[key]}")
    valid = list(SCHEMA[table])
    near = difflib.get_close_matches(key, valid, n=1)
    hint = f"did you mean {near[0]!r}? " if near else ""
    return UsageError(f"{where}: unknown key {name!r}; {hint}valid: {', '.join(valid)}")


def _check_table(data: dict[str, Any], table: str, where: str) -> None:
    for key in data:
        if key not in SCHEMA[table]:
            raise _unknown(key, table, where)
    for key, (kind, required) in SCHEMA[table].items():
        name = f"{table}.{key}" if table else key
        if key not in data:
            if required:
                raise UsageError(f"{where}: missing required key {name!r}")
            continue
        test, expected = _KINDS[kind]
        if not test(data[key]):
            raise UsageError(f"{where}: {name} = {data[key]!r} is not {expected}")


def card_from_dict(data: dict[str, Any], where: str = "model card",
                   base: Path | None = None, source: Path | None = None) -> ModelCard:
    """A :class:`ModelCard` from parsed TOML tables, every key checked.

    Raises
    ------
    UsageError
        One line naming the key: unknown (with the nearest valid key), missing, of the
        wrong type or out of range.
    """
    _check_table(data, "", where)
    net, norm = data["network"], data["normalisation"]
    _check_table(net, "network", where)
    _check_table(norm, "normalisation", where)
    per_axis = [k for k in ("state_mean", "state_var") if k in norm]
    if "angle_alpha" in norm and per_axis:
        raise UsageError(f"{where}: normalisation.angle_alpha and normalisation.{per_axis[0]} "
                         "describe the same input scaling; give one of them")
    if "angle_alpha" not in norm and len(per_axis) < 2:
        missing = "state_var" if per_axis == ["state_mean"] else "state_mean"
        raise UsageError(f"{where}: missing required key 'normalisation.{missing}' (or give "
                         "normalisation.angle_alpha instead of state_mean and state_var)")
    for key in ("value_var", "value_normto", "angle_alpha"):
        if key in norm and not norm[key] > 0:
            raise UsageError(f"{where}: normalisation.{key} = {norm[key]!r} must be positive")
    if any(not v > 0 for v in norm.get("state_var", ())):
        raise UsageError(f"{where}: normalisation.state_var = {norm['state_var']!r} must be "
                         "positive on every axis")
    if norm["form"] not in FORMS:
        raise UsageError(f"{where}: normalisation.form = {norm['form']!r}; choose from "
                         f"{', '.join(FORMS)}")
    if norm["tmax"] <= norm["tmin"]:
        raise UsageError(f"{where}: normalisation.tmax = {norm['tmax']!r} must exceed tmin = "
                         f"{norm['tmin']!r}")
    base = base or Path.cwd()
    weights = data.get("weights")
    if weights is not None:
        weights = (base / weights).resolve()
        if not weights.is_file():
            raise UsageError(f"{where}: weights = {data['weights']!r}: no such file ({weights})")
    system = data["system"]
    file, sep, cls = system.partition(":")
    if sep and file.endswith(".py") and (base / file).is_file():  # a system file beside the card
        system = f"{base / file}:{cls}"
    activation = net.get("activation", "sine")
    channels = net.get("input")
    return ModelCard(
        system=system, depth=net["depth"], width=net["width"], activation=activation,
        channels=tuple([channels] if isinstance(channels, str) else channels)
        if channels is not None else None,
        state_mean=tuple(float(v) for v in norm["state_mean"]) if per_axis else None,
        state_var=tuple(float(v) for v in norm["state_var"]) if per_axis else None,
        angle_alpha=float(norm["angle_alpha"]) if "angle_alpha" in norm else None,
        value_mean=float(norm["value_mean"]), value_var=float(norm["value_var"]),
        value_normto=float(norm["value_normto"]), form=norm["form"],
        tmin=float(norm["tmin"]), tmax=float(norm["tmax"]),
        parameters=dict(data.get("parameters", {})), problem=data.get("problem"),
        weights=weights, source=source)


def read_card(path: str | Path) -> ModelCard:
    """The card in the TOML file ``path``, checked (:func:`card_from_dict`).

    Raises
    ------
    UsageError
        For a missing or unreadable file, TOML that does not parse, or a bad key.
    """
    path = Path(path)
    where = f"--card {path}"
    if not path.is_file():
        raise UsageError(f"{where}: no such file")
    # a run asks for its card when it builds the request, loads the model and writes the
    # manifest: the file is read once, and again only if it changed in between
    stat = path.stat()
    key = (str(path.resolve()), str(path), stat.st_size, stat.st_mtime_ns)
    if _LAST[0] == key:
        return _LAST[1]
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{where}: not valid TOML ({str(exc).splitlines()[0]})") from None
    card = card_from_dict(data, where, base=path.parent, source=path)
    _LAST[:] = [key, card]
    return card


#: ``[key, card]`` of the last card read (a card is frozen, so sharing it is safe).
_LAST: list[Any] = [None, None]


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        if not math.isfinite(v):
            raise ValueError(f"{v!r} has no TOML form in a card")
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # JSON's string escapes are TOML's basic string escapes
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    raise ValueError(f"{type(v).__name__} has no TOML form in a card")


def to_toml(card: dict[str, Any], header: str = "") -> str:
    """``card`` (plain values and one level of tables, as :meth:`ModelCard.to_dict`) as TOML."""
    lines = [f"# {line}" for line in header.splitlines()]
    tables = {k: v for k, v in card.items() if isinstance(v, dict)}
    lines += [f"{k} = {_value(v)}" for k, v in card.items() if k not in tables]
    for name, table in tables.items():
        lines += ["", f"[{name}]"] + [f"{k} = {_value(v)}" for k, v in table.items()]
    return "\n".join(lines) + "\n"
