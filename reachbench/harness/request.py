"""From what a user asked for to a checked :class:`~reachbench.harness.spec.RunSpec`.

One path for both doors: ``reachbench run`` / ``reachbench verify`` (after parsing their
flags) and :func:`reachbench.verify` call :func:`build_request`. It resolves the
system (a name, a spec, an instance, or the one a DeepReach run folder names), the
solvers' default, the results and run folders, and hands the rest to
:meth:`RunSpec.build`, which checks every option.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.harness.options import VERIFY_GRID_DIM, check_field, check_options

def parse_overrides(items: list[str], flag: str) -> dict[str, str]:
    """``NAME=VALUE`` strings (``--set``, ``--neural-set``) as a dict.

    Raises
    ------
    UsageError
        For an item without ``=`` or without a name.
    """
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise UsageError(f"{flag} {item!r}: expected NAME=VALUE")
        out[key.strip()] = value.strip()
    return out


def resolve_system(system: Any, parameters: Mapping[str, Any] | None = None,
                   checkpoint: str | None = None, epoch: int | None = None,
                   missing: str | None = None, dynamics: Any = None):
    """The system of a run.

    Parameters
    ----------
    system : str, AbstractSystem or None
        A name or ``FILE.py:CLASS`` / ``MODULE:CLASS`` spec, an instance, or ``None``:
        the system the DeepReach run folder ``checkpoint`` names.
    parameters : mapping, optional
        ``--set`` values. With a run folder of the same system they go over the
        folder's own (the loader refuses any that contradict it, naming both).
    checkpoint, epoch
        ``--checkpoint`` and ``--checkpoint-epoch``.
    missing : str, optional
        The refusal when ``system`` is ``None`` and ``checkpoint`` is no run folder.
    dynamics : path, optional
        ``--dynamics``: the user's DeepReach checkout; the system is then the class the
        run folder ``checkpoint`` names, adapted (``system`` may only name that class).

    Raises
    ------
    UsageError
        For an unknown system, a bad parameter, or ``system=None`` without a run folder.
    """
    from reachbench.core.systems import AbstractSystem, make_system
    from reachbench.harness.runners import foreign_model

    overrides = dict(parameters or {})
    if dynamics is not None:
        from reachbench.harness.runners.neural import class_system

        return class_system(system, overrides, checkpoint, epoch, dynamics)
    if isinstance(system, AbstractSystem):
        if overrides:
            system = dataclasses.replace(system, **overrides)
        try:
            system.validate()
        except ValueError as exc:
            raise UsageError(f"system {system.name}: {exc}") from None
        return system
    if system is not None and not isinstance(system, str):
        raise UsageError(f"system {system!r}: give a name, a FILE.py:CLASS / MODULE:CLASS spec or "
                         "an AbstractSystem instance")
    found = None
    if checkpoint is not None and not foreign_model.is_memory(str(checkpoint)):
        from reachbench.harness.runners.neural import run_folder_system

        found = run_folder_system(checkpoint, epoch)
    if system is None:
        if found is None:
            raise UsageError(missing or f"{checkpoint}: not a DeepReach run folder")
        system = found[0]
    if found is not None and found[0] == system:
        overrides = {**found[1], **overrides}
    # another system than the folder's: the loader names the folder's system in its refusal
    return make_system(system, overrides)


def with_card(options: Mapping[str, Any], system: Any, parameters: Mapping[str, Any]):
    """``(card, system, parameters, options)`` of a run with ``--card``: the card's system
    and parameters, ``--checkpoint`` its weights file unless given.

    Raises
    ------
    UsageError
        One line: a bad card (:func:`reachbench.core.card.read_card`), another system than
        the card's, a ``--set`` of a parameter the card sets, a run folder beside the card,
        no weights file.
    """
    from reachbench.core.card import read_card

    card = read_card(options["card"])
    where = card.where
    name = system if isinstance(system, str) or system is None else getattr(system, "name", None)
    if name is not None and name != card.system:
        raise UsageError(f"{where}: describes a model of system {card.system!r}, not {name!r}; "
                         "drop the system (the card names it) or fix the card's system key")
    both = sorted(set(parameters) & set(card.parameters))
    if both:
        raise UsageError(f"--set {both[0]}: the card sets it ({both[0]} = "
                         f"{card.parameters[both[0]]!r} in [parameters]); change it there")
    checkpoint = options.get("checkpoint")
    if checkpoint is not None and (Path(checkpoint) / "orig_opt.pickle").is_file():
        raise UsageError(f"--checkpoint {checkpoint} is a DeepReach run folder, which describes "
                         "its model itself; drop --card")
    checkpoint = checkpoint or (str(card.weights) if card.weights is not None else None)
    if checkpoint is None:
        raise UsageError(f"{where}: names no weights file; add weights = \"FILE.pth\" "
                         "(relative to the card) or pass --checkpoint FILE")
    system = system if system is not None and not isinstance(system, str) else card.system
    return card, system, {**card.parameters, **parameters}, {**options, "checkpoint": checkpoint}


def build_request(system: Any, solvers: str | None = None,
                  grid: int | tuple[int, ...] | str | None = None, times: int | None = None, *, parameters: Mapping[str, Any] | None = None,
                  horizon: float | None = None, out: str | Path | None = None,
                  results: str | Path | None = None, options: Mapping[str, Any] | None = None,
                  use_cache: bool = True, overwrite: bool = False, progress: bool = False,
                  missing: str | None = None, command: str | None = None):
    """The checked :class:`~reachbench.harness.spec.RunSpec` of one run.

    Parameters
    ----------
    system
        See :func:`resolve_system` (``None``: the run folder ``options["checkpoint"]``'s).
    solvers : str, optional
        Comma-separated; default ``grid,neural`` up to :data:`VERIFY_GRID_DIM`
        dimensions, else ``neural``.
    grid, times
        Nodes per axis (one size or one per axis, or ``--grid``'s text) and the number
        of saved times (``None``: the defaults of :mod:`reachbench.harness.options`).
    parameters, horizon
        ``--set`` values and ``--horizon``.
    out, results
        The run folder (default: a new one under ``RESULTS/runs``) and the results folder.
    options : mapping, optional
        The run options by name; ``None`` values take the defaults.
    use_cache, overwrite, progress
        Not ``--no-cache``, ``--overwrite``, progress bars.
    missing : str, optional
        The refusal of ``system=None`` without a run folder.
    command : str, optional
        What the manifest records as the command (default: this process's argv).

    Raises
    ------
    UsageError
        For a bad value, before anything is written.
    """
    from reachbench.harness.runfolder import check_results, default_out
    from reachbench.harness.solvers import parse_solvers
    from reachbench.harness.spec import RunSpec
    from reachbench.harness.store import default_results_dir

    options = check_options(options or {})  # typed before the system is read (the epoch)
    overrides = dict(parameters or {})
    horizon = check_field("horizon", horizon)
    solvers = check_field("solvers", solvers) if solvers is not None else None
    card = None
    if options.get("card"):  # read and checked before torch or any solve
        card, system, overrides, options = with_card(options, system, overrides)
    if horizon is not None:
        overrides["horizon"] = horizon
    system = resolve_system(system, overrides, options.get("checkpoint"),
                            options.get("checkpoint_epoch"), missing, options.get("dynamics"))
    if card is not None:
        card.check_system(system)
    names = parse_solvers(solvers or ("grid,neural" if system.state_dim <= VERIFY_GRID_DIM
                                      else "neural"))
    results = check_results(default_results_dir() if results is None else results)
    where = default_out(results, system.name) if out is None else out
    return RunSpec.build(system, names, grid, times, where, options=options,
                         use_cache=use_cache, results_dir=results, overwrite=overwrite,
                         progress=progress, command=command)
