"""A sweep specification (TOML): the system, the solvers, fixed options and a parameter grid.

::

    name = "activation-sweep"          # optional: the default --out and the report's title
    system = "air3d"
    solvers = ["grid", "neural"]
    metrics = ["mse", "volume_error_pct"] # optional: what the summary and figures show
    [options]        # any `reachbench run` option by its long name, a training setting
    profile = "ci"   # (a field of the profile, e.g. steps) or a parameter of the system
    grid = 31
    [parameters]     # every combination is one cell
    activation = ["sine", "relu"]
    seed = [0, 1]

Every key is checked here, before anything runs; each value is checked when the cells'
run specifications are built (:mod:`reachbench.sweeps.cells`), by the very code that
checks ``reachbench run``'s flags. Each cell becomes the argument list of one
``reachbench run``; :func:`flags` writes it.
"""

from __future__ import annotations

import itertools
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError

TOP_KEYS = ("name", "description", "system", "solvers", "metrics", "options", "parameters")
#: What the summary and figures show when the spec names no metrics: the activation
#: study's four (the paper reports the first two).
DEFAULT_METRICS = ("mse", "volume_error_pct", "false_safe_pct", "rollout_violation_rate_pct")
#: Parameters a summary averages over (the other parameters form its groups).
REPLICATES = ("seed", "rollout_seed")
#: ``reachbench run`` flags the sweep sets itself (one folder per cell, one cache).
OWNED = {"out": "the sweep puts each cell in OUT/cells/NAME (use `reachbench sweep --out`)",
         "overwrite": "finished cells are kept and skipped, never overwritten",
         "results": "use `reachbench sweep --results`",
         "no_cache": "cells share the reference through the cache",
         "set": "write each system parameter by its name (omega_max = 2.5)",
         "neural_set": "write each training setting by its name (steps = 5000)"}
#: A cell's folder name must be a plain path component (runfolder refuses > 200 bytes).
MAX_NAME = 180
_UNSAFE = re.compile(r"[^A-Za-z0-9.+-]")


@dataclass(frozen=True)
class Cell:
    """One combination of the parameter grid."""

    name: str  # its folder under OUT/cells
    values: Mapping[str, Any]  # parameter -> value, in the spec's order


@dataclass(frozen=True)
class SweepSpec:
    """A parsed, structurally valid sweep specification."""

    path: Path
    name: str
    description: str
    system: str
    solvers: tuple[str, ...]
    options: Mapping[str, Any]
    parameters: Mapping[str, tuple]
    metrics: tuple[str, ...]

    @property
    def n_cells(self) -> int:
        """The number of cells, from the axis lengths (nothing is built)."""
        return math.prod(len(v) for v in self.parameters.values())

    @property
    def replicates(self) -> tuple[str, ...]:
        """The swept parameters the summary averages over."""
        return tuple(p for p in self.parameters if p in REPLICATES)

    @property
    def groups(self) -> tuple[str, ...]:
        """The swept parameters that define the summary's groups."""
        return tuple(p for p in self.parameters if p not in REPLICATES)

    def cells(self) -> list[Cell]:
        """Every combination of the parameter values, in the spec's order."""
        names = list(self.parameters)
        out, seen = [], {}
        for combo in itertools.product(*self.parameters.values()):
            values = dict(zip(names, combo))
            name = cell_name(values)
            if name in seen:
                raise UsageError(f"{self.path}: cells {seen[name]} and {values} would share the "
                                 f"folder {name!r}; make the values differ in letters or digits")
            seen[name] = values
            out.append(Cell(name, values))
        return out


def cell_name(values: Mapping[str, Any]) -> str:
    """``activation-sine_seed-0``: the parameters and values of a cell as a folder name."""
    if not values:
        return "single"
    return "_".join(f"{k}-{_UNSAFE.sub('~', _text(v))}" for k, v in values.items())


def _text(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    return repr(v) if isinstance(v, float) else str(v)


def load(path: str | Path) -> SweepSpec:
    """Read and check a sweep specification.

    Raises
    ------
    UsageError
        One line naming the file, the key and the fix: a missing or unreadable file,
        bad TOML, an unknown key, a value of the wrong kind.
    """
    import tomllib

    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise UsageError(f"{path}: no such sweep specification") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: unreadable ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML ({exc})") from None
    return from_dict(data, path)


def from_dict(data: Mapping[str, Any], path: Path = Path("<spec>")) -> SweepSpec:
    """Check the structure of a parsed specification (see :func:`load`)."""
    for key in data:
        if key not in TOP_KEYS:
            raise UsageError(f"{path}: unknown key {key!r}; valid: {', '.join(TOP_KEYS)}")
    for key in ("system", "solvers"):
        if key not in data:
            raise UsageError(f"{path}: {key!r} is missing (e.g. system = \"air3d\", "
                             "solvers = [\"grid\", \"neural\"])")
    system = _string(data["system"], path, "system")
    solvers = data["solvers"]
    if isinstance(solvers, str):
        solvers = [s.strip() for s in solvers.split(",")]
    if not (isinstance(solvers, list) and solvers and all(isinstance(s, str) for s in solvers)):
        raise UsageError(f"{path}: solvers = {solvers!r}: give a list of names, "
                         "e.g. [\"grid\", \"neural\"]")
    options = _table(data.get("options", {}), path, "options")
    parameters = _table(data.get("parameters", {}), path, "parameters")
    for key, value in options.items():
        _check_option(path, "options", key, value)
    swept = {}
    for key, values in parameters.items():
        if not (isinstance(values, list) and values):
            raise UsageError(f"{path}: [parameters] {key} = {values!r}: give a non-empty list "
                             f"of values, e.g. {key} = [0, 1]")
        for value in values:
            _check_option(path, "parameters", key, value)
        if len(set(map(_text, values))) != len(values):
            raise UsageError(f"{path}: [parameters] {key} = {values!r} repeats a value; "
                             "list each once")
        if key in options:
            raise UsageError(f"{path}: {key!r} is both in [options] and in [parameters]; "
                             "keep one")
        swept[key] = tuple(values)
    metrics = data.get("metrics", list(DEFAULT_METRICS))
    if not (isinstance(metrics, list) and metrics and all(isinstance(m, str) for m in metrics)):
        raise UsageError(f"{path}: metrics = {metrics!r}: give a list of metric names, "
                         f"e.g. {list(DEFAULT_METRICS[:2])}")
    _check_metrics(path, metrics)
    if "name" in data:
        name = _string(data["name"], path, "name")
        if _UNSAFE.sub("", name) != name or len(name) > MAX_NAME:
            raise UsageError(f"{path}: name = {name!r}: use letters, digits, '.', '+' and '-' "
                             "only (it names the default --out folder)")
    else:  # from the file name, made valid: my_sweep.toml is the sweep "my-sweep"
        name = _UNSAFE.sub("-", path.stem)[:MAX_NAME] or "sweep"
    spec = SweepSpec(path=path, name=name,
                     description=_string(data.get("description", ""), path, "description"),
                     system=system, solvers=tuple(solvers), options=options,
                     parameters=swept, metrics=tuple(metrics))
    # two cells share a folder only if two values of one axis do: a fragment never holds
    # the "_" that joins them, so checking each axis is checking every cell, unbuilt
    for key, values in swept.items():
        seen: dict[str, Any] = {}
        for v in values:
            frag = cell_name({key: v})
            if frag in seen:
                raise UsageError(f"{path}: cells with {key} = {seen[frag]!r} and {key} = {v!r} "
                                 f"would share the folder {frag!r}...; make the values differ in "
                                 "letters or digits")
            seen[frag] = v
    # the longest cell name, from the longest value of each axis: no cell is built here
    # (a spec of 20 values on 8 axes has 2.6e10 cells)
    longest = {k: max(v, key=lambda x: len(cell_name({k: x}).encode())) for k, v in swept.items()}
    if len(cell_name(longest).encode()) > MAX_NAME:
        raise UsageError(f"{path}: cell {cell_name(longest)[:40]!r}... needs a folder name over "
                         f"{MAX_NAME} bytes; shorten the parameter values")
    return spec


def _string(value: Any, path: Path, key: str) -> str:
    if not isinstance(value, str):
        raise UsageError(f"{path}: {key} = {value!r}: must be a string")
    return value


def _table(value: Any, path: Path, key: str) -> dict[str, Any]:
    if not isinstance(value, Mapping):
        raise UsageError(f"{path}: {key!r} must be a table ([{key}]), not {value!r}")
    out = {}
    for k, v in value.items():
        name = k.replace("-", "_")  # `reachbench run` spells its flags with hyphens
        if name in out:
            raise UsageError(f"{path}: [{key}] names {name!r} twice")
        out[name] = v
    return out


def _check_option(path: Path, table: str, key: str, value: Any) -> None:
    if key in OWNED:
        raise UsageError(f"{path}: [{table}] {key}: not allowed in a sweep; {OWNED[key]}")
    scalar = isinstance(value, (str, int, float, bool))
    grid_list = key == "grid" and isinstance(value, list) and value and all(
        isinstance(n, int) and not isinstance(n, bool) for n in value)
    if not (scalar or grid_list):
        raise UsageError(f"{path}: [{table}] {key} = {value!r}: give a number, a string or "
                         "true/false (a list of node counts for grid)")
    if isinstance(value, float) and not math.isfinite(value):
        raise UsageError(f"{path}: [{table}] {key} = {value!r}: must be finite")


def _check_metrics(path: Path, metrics: list[str]) -> None:
    from reachbench.evaluation.scoring.metrics import METRICS, metric_info

    for m in metrics:
        if metric_info(m) is None:
            raise UsageError(f"{path}: metrics: unknown metric {m!r}; valid: "
                             f"{', '.join(METRICS)}")
    if len(set(metrics)) != len(metrics):
        raise UsageError(f"{path}: metrics = {metrics!r} repeats a name; list each once")


# -- a cell as `reachbench run` flags -------------------------------------------------------------
def run_flags(parser) -> dict[str, str]:
    """``reachbench run``'s long options by their names: ``"switch"``, ``"append"`` or ``"value"``."""
    out = {}
    for action in parser._actions:  # argparse offers no public view of its options
        longs = [s for s in action.option_strings if s.startswith("--")]
        if not longs or action.dest == "help":
            continue
        kind = ("switch" if action.nargs == 0 else
                "append" if type(action).__name__ == "_AppendAction" else "value")
        out[longs[0][2:].replace("-", "_")] = kind
    return out


def flags(spec: SweepSpec, cell: Cell, run_options: Mapping[str, str],
          training: set[str]) -> list[str]:
    """The ``reachbench run`` arguments of ``cell`` after the system name (no --out, --results).

    ``run_options`` is :func:`run_flags` of the run parser, ``training`` the names of
    the training settings. A key is a run option, else a parameter of the system
    (``--set``), else a training setting (``--neural-set``), else refused.

    Raises
    ------
    UsageError
        For a key that is none of these, or a switch given a non-boolean.
    """
    from reachbench.core.systems import SYSTEMS, parameter_table

    system_params = ({name for name, _, _ in parameter_table(SYSTEMS[spec.system])}
                     if spec.system in SYSTEMS else set())
    out = ["--solvers", ",".join(spec.solvers)]
    for key, value in {**spec.options, **cell.values}.items():
        table = "parameters" if key in cell.values else "options"
        kind = run_options.get(key)
        if kind == "switch":
            if not isinstance(value, bool):
                raise UsageError(f"{spec.path}: [{table}] {key} = {value!r}: a switch takes "
                                 "true or false")
            out += [f"--{key.replace('_', '-')}"] if value else []
        elif kind is not None:
            text = ",".join(map(str, value)) if isinstance(value, list) else _text(value)
            out += [f"--{key.replace('_', '-')}", text]
        elif key in system_params:
            out += ["--set", f"{key}={_text(value)}"]
        elif key in training:
            out += ["--neural-set", f"{key}={_text(value)}"]
        else:
            raise UsageError(f"{spec.path}: [{table}] {key}: not a `reachbench run` option, a "
                             f"parameter of {spec.system} or a training setting; see "
                             "`reachbench run --help`, `reachbench list systems` and the "
                             "profiles in neural/training/profiles.py")
    return out
