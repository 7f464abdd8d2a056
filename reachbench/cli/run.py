"""``reachbench run`` and ``reachbench verify``: their flags and how they become a run.

The request itself is built by :func:`reachbench.harness.request.build_request`, the
path :func:`reachbench.verify` takes too.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.harness.options import (DEFAULT_OPTIONS, OPTIONS, PROFILES, REMOVED, Option,
                                        removed_hint, seed)

EPILOG_VERIFY = """examples:
  reachbench verify ../shared/models/deepreach-verification/dubins3dexpertavoidtube
  reachbench verify RUN_DIR --checkpoint-epoch 4000 --grid 51
  reachbench verify --card my_model.toml     (a model outside a run folder: `reachbench card`)
"""

EPILOG_RUN = """examples:
  reachbench run air3d --solvers grid,neural
  reachbench run air3d --solvers grid --grid 101 --accuracy very_high --horizon 1.0 --out runs/air3d
  reachbench run integrator2d --set u_max=2 --set d_max=0.5 --grid 201 --accuracy low
"""


def add_run(sub, verify: bool = False) -> None:
    """``run``'s parser; ``verify=True``: ``verify RUN_DIR``'s, with the same options."""
    if verify:
        p = sub.add_parser(
            "verify", help="verify a DeepReach run folder (the system is read from it)",
            description="Verify the model of a DeepReach run folder: the same run as "
                        "`reachbench run SYSTEM --solvers grid,neural --checkpoint RUN_DIR`, "
                        "with SYSTEM and its parameters read from RUN_DIR/orig_opt.pickle "
                        "(--solvers neural with the system's bound or projection where no "
                        "grid fits). Takes every option of `run`.",
            epilog=EPILOG_VERIFY, formatter_class=_Help)
        p.add_argument("run_dir", type=Path, metavar="RUN_DIR", nargs="?",
                       help="a DeepReach run folder (orig_opt.pickle, training/checkpoints/), "
                            "or a .pth file in its training/checkpoints; none with --card")
    else:
        p = sub.add_parser(
            "run", help="solve a system with one or more solvers and write a run folder",
            description="Solve SYSTEM with the chosen solvers and write a run folder: value "
                        "files, figures, metrics.csv and manifest.json.",
            epilog=EPILOG_RUN, formatter_class=_Help)
        p.add_argument("system", help="system name (see `reachbench list systems`), or your "
                                      "own as FILE.py:CLASS or MODULE:CLASS")
    groups = {"": p}
    for option in OPTIONS:
        if option.cli_flag is None or ("verify" if verify else "run") not in option.commands:
            continue
        if option.group not in groups:
            groups[option.group] = p.add_argument_group(option.group)
        kwargs = {"action": option.action} if option.action else {
            "type": option.parse if option.parse in (int, float, seed) else None,
            "choices": option.choices or None}
        if option.action != "store_true":
            kwargs["metavar"] = option.metavar
        action = groups[option.group].add_argument(
            option.cli_flag, dest=option.name if option.name != "neural_overrides" else "neural_set",
            default=[] if option.action == "append" else None, help=option.help, **kwargs)
        action.option = option  # the help formatter shows its default from the table
    for name in REMOVED:  # hidden: refused with the card key to use, not as "unrecognized"
        p.add_argument("--" + name.replace("_", "-"), dest=f"removed_{name}",
                       help=argparse.SUPPRESS)


def _resolve(ref: str) -> Any:
    """The constant ``"module:attribute.path"`` names (a mapping's keys count as attributes)."""
    module, _, path = ref.partition(":")
    obj: Any = importlib.import_module(module)
    for part in path.split("."):
        obj = obj[part] if isinstance(obj, Mapping) else getattr(obj, part)
    return obj


def _text(value: Any) -> str:
    if isinstance(value, str):
        return repr(value)
    if isinstance(value, int) and not isinstance(value, bool):
        return f"{value:,}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def shown_default(option: Option) -> str | None:
    """The default ``--help`` shows for ``option``: its value in the table, or the constant
    its owner uses (per training profile where that differs), or its words."""
    if option.owner is None:
        if option.text is not None:
            return option.text
        if option.default is None or option.default is False or isinstance(option.default, Mapping):
            return None
        return _text(option.default)
    value = _resolve(option.owner)
    shown = _text(value)
    if option.profiles is not None:
        table, field = _resolve(option.profiles), option.owner.rpartition(".")[2]
        per = {p: table.get(p, {}).get(field, value) for p in PROFILES}
        first = DEFAULT_OPTIONS["profile"]
        rest = [f"{p}: {_text(v)}" for p, v in per.items() if p != first and v != per[first]]
        shown = _text(per[first]) + (f" ({', '.join(rest)})" if rest else "")
    return shown + (f" {option.text}" if option.text else "")


class _Help(argparse.RawDescriptionHelpFormatter):
    """Appends each option's default from the table when the help is printed (resolving an
    owner's constant may import its module: never on ``reachbench --help``)."""

    def _get_help_string(self, action):
        option = getattr(action, "option", None)
        shown = shown_default(option) if option is not None else None
        if not shown:
            return action.help
        return f"{action.help.rstrip('.')}. Default: {shown}".replace("%", "%%")


def cmd_run(args) -> int:
    from reachbench import pipeline
    from reachbench.reporting.tables import summary

    ctx = pipeline.run(request_from_args(args))  # validates every option before it writes anything
    print(summary(ctx))
    return 0


def request_from_args(args):
    """The :class:`~reachbench.harness.spec.RunSpec` of parsed ``reachbench run`` arguments.

    Raises
    ------
    UsageError
        For a bad flag value (nothing is written; the solvers' own checks come later).
    """
    from reachbench.harness.options import STORED
    from reachbench.harness.request import build_request, parse_overrides

    for name in REMOVED:
        if getattr(args, f"removed_{name}", None) is not None:
            raise UsageError(removed_hint(name))
    run_dir = getattr(args, "run_dir", None)
    card = hasattr(args, "run_dir") and args.card is not None
    if hasattr(args, "run_dir") and run_dir is None and not card:
        raise UsageError("reachbench verify: give RUN_DIR (a DeepReach run folder) or --card "
                         "CARD.toml (a model outside one)")
    if run_dir is not None and card:
        raise UsageError(f"reachbench verify {run_dir} --card {args.card}: a run folder "
                         "describes its model itself; drop --card (or RUN_DIR)")
    checkpoint = run_dir if run_dir is not None else getattr(args, "checkpoint", None)
    options = {name: getattr(args, name) for name in STORED if hasattr(args, name)}
    options["checkpoint"] = str(checkpoint) if checkpoint else None
    options["neural_overrides"] = parse_overrides(args.neural_set, "--neural-set")
    for name in ("resume", "score_finite_part"):  # a switch left off takes the default
        options[name] = options[name] or None
    missing = (f"reachbench verify {run_dir}: not a DeepReach run folder (no orig_opt.pickle); "
               "for another model use `reachbench run SYSTEM --checkpoint FILE`")
    if run_dir is not None and not run_dir.exists():
        missing = (f"reachbench verify {run_dir}: does not exist; give a DeepReach run folder "
                   "(with orig_opt.pickle) or a .pth in its training/checkpoints")
    solvers = args.solvers if args.solvers is not None or hasattr(args, "run_dir") else next(
        o.default for o in OPTIONS if o.name == "solvers" and "run" in o.commands)
    system = None if hasattr(args, "run_dir") else args.system
    return build_request(system, solvers, args.grid,
                         args.times, parameters=parse_overrides(args.set, "--set"),
                         horizon=args.horizon, out=args.out, results=args.results,
                         options=options, use_cache=not args.no_cache,
                         overwrite=args.overwrite, missing=missing,
                         progress=sys.stderr.isatty() and not getattr(args, "quiet", False))


class _RaisingParser(argparse.ArgumentParser):
    """argparse whose errors are :class:`UsageError` (for callers other than the shell)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise UsageError(message)


def run_command():
    """``reachbench run``'s parser (raising :class:`UsageError`) and RunSpec builder.

    A sweep builds each cell through it, so a cell takes exactly the flags of
    ``reachbench run``, checked the same way.
    """
    from reachbench.sweeps.cells import RunCommand

    root = _RaisingParser(prog="reachbench")
    sub = root.add_subparsers(dest="command", parser_class=_RaisingParser)
    add_run(sub)
    return RunCommand(sub.choices["run"], request_from_args)
