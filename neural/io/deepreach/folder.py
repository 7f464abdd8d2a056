"""DeepReach run folders (``public_release`` and the verification code built on it).

Layout::

    RUN/orig_opt.pickle                          argparse.Namespace of the training options
    RUN/training/checkpoints/model_final.pth     torch.save(model.state_dict())
    RUN/training/checkpoints/model_epoch_NNNN.pth  {'model': state_dict, 'optimizer': ...}

Everything a model needs is read from the folder: the dynamics class and its
parameters (-> a reachbench system, :mod:`neural.io.deepreach.classes`), the network
(``model`` activation, ``num_hl``, ``num_nl``), the time range, the set mode, the
value form (``diff_model``, or ``deepReach_model``) and the class's normalisation.
The options pickle is read by :func:`neural.io.deepreach.safe_pickle.load_namespace` (nothing in it
runs); the weights with ``weights_only``. (Over 300 lines: a folder's layout, its reading
and its checks against the run are one concept.)
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

from reachbench.core.errors import UsageError

from ..match import check_same_system, check_trained_domain
from .classes import DynamicsClass, check_types, dynamics_class
from .safe_pickle import load_namespace

OPTIONS_FILE = "orig_opt.pickle"
CHECKPOINTS = Path("training") / "checkpoints"
FINAL = "model_final.pth"
_EPOCH = re.compile(r"^model_epoch_(\d+)\.pth$")
#: The type of every option reachbench reads (the dynamics class's own: :mod:`.classes`).
OPTION_TYPES = {"dynamics_class": "text", "set_mode": "text", "model": "activation",
                "deepReach_model": "text", "diff_model": "flag", "minWith": "text",
                "tMin": "number", "tMax": "number", "num_hl": "count", "num_nl": "count",
                "angle_alpha_factor": "number"}
#: DeepReach's ``minWith`` -> the reachbench problem (``target``: a tube, the BRT).
PROBLEMS = {"target": "brt", "none": "brs"}


def find_run_folder(path: str | os.PathLike) -> Path | None:
    """The run folder ``path`` is, or holds the checkpoint of; ``None`` if neither.

    A folder with ``orig_opt.pickle`` is a run folder; so is ``RUN`` for a file
    ``RUN/training/checkpoints/*.pth``. Cheap (no file is read): the CLI uses it to
    tell the format.
    """
    path = Path(path)
    if path.is_dir():
        return path if (path / OPTIONS_FILE).is_file() or (path / CHECKPOINTS).is_dir() else None
    if path.suffix == ".pth" and path.parent.name == CHECKPOINTS.name \
            and path.parent.parent.name == CHECKPOINTS.parent.name:
        root = path.parent.parent.parent
        return root if (root / OPTIONS_FILE).is_file() else None
    return None


@dataclass(frozen=True)
class RunFolder:
    """A run folder's options and chosen checkpoint file (no weights read yet).

    Attributes
    ----------
    root : Path
        The run folder.
    checkpoint : Path
        The ``.pth`` file to load.
    options : dict
        ``orig_opt.pickle`` as a dict of plain values.
    dynamics : DynamicsClass
        The dynamics class's entry.
    system_name : str
        The reachbench system.
    overrides : dict
        The system parameters the options set (``make_system(system_name, overrides)``).
    """

    root: Path
    checkpoint: Path
    options: dict[str, Any]
    dynamics: DynamicsClass
    system_name: str
    overrides: dict[str, Any]

    @property
    def where(self) -> str:
        return f"--checkpoint {self.root}"

    # -- what the options say about the network and its normalisation ---------------
    def activation(self) -> Any:
        """One name, or one per hidden layer (a list or ``"relu,sine,..."``)."""
        value = self.options.get("model", "sine")
        if isinstance(value, str) and "," in value:
            value = [v.strip() for v in value.split(",")]
        return value

    def form(self) -> str:
        """``vanilla``, ``diff`` or ``exact`` (``deepReach_model``, else ``diff_model``)."""
        form = self.options.get("deepReach_model")
        if form is None:
            form = "diff" if self.options.get("diff_model") else "vanilla"
        if form not in ("vanilla", "diff", "exact"):
            raise UsageError(f"{self.where}: deepReach_model={form!r} is not vanilla, diff or "
                             "exact")
        return form

    def problem(self) -> str:
        min_with = self.options.get("minWith", "target")
        if min_with not in PROBLEMS:
            raise UsageError(f"{self.where}: minWith={min_with!r}: reachbench verifies tubes "
                             "(target, a BRT) and sets (none, a BRS)")
        return PROBLEMS[min_with]

    def time_range(self) -> tuple[float, float]:
        t = (self.options.get("tMin", 0.0), self.options.get("tMax", 1.0))
        if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in t) or t[1] <= t[0]:
            raise UsageError(f"{self.where}: tMin/tMax {t!r} is not a time range")
        return float(t[0]), float(t[1])

    def normalisation(self) -> dict[str, Any]:
        """The class's constants with their names in DeepReach's code."""
        mean, var, normto = self.dynamics.value
        return {"state_mean": self.dynamics.state_mean(self.options),
                "state_var": self.dynamics.state_var(self.options),
                "value_mean": mean, "value_var": var, "value_normto": normto,
                "angle_alpha_factor": self.dynamics.option(self.options, "angle_alpha_factor",
                                                           self.where)}

    def check_system(self, system) -> None:
        """Refuse a system other than the folder's, the folder's with other parameters, or
        with a domain other than the trained box (a ``--set extent``)."""
        from reachbench.core.systems import make_system

        check_same_system(system, self.system_name, self.overrides, self.where,
                          label=f"{self.dynamics.name} (reachbench system {self.system_name})",
                          names={o.parameter: o.name for o in self.dynamics.options},
                          origin=f" ({OPTIONS_FILE})",
                          fix=f"; run `reachbench run {self.system_name} --checkpoint "
                              f"{self.root}` or `reachbench verify {self.root}`")
        check_trained_domain(system, self.dynamics.trained_box(self.options),
                             make_system(self.system_name, self.overrides).parameters(),
                             self.where, f"state_mean +/- state_var of {self.dynamics.name}")
        mode = self.options.get("set_mode", "avoid")
        if system.mode != mode:
            raise UsageError(f"{self.where}: trained with set_mode={mode!r}, but {system.name} "
                             f"is a {system.mode} problem")

    def summary(self) -> dict[str, Any]:
        """What the report's setup shows: the folder, the file, the class, its constants
        and the training options."""
        return {"run_folder": str(self.root), "checkpoint_file": str(self.checkpoint),
                "dynamics_class": self.dynamics.name, "system": self.system_name,
                "normalisation": self.normalisation(), "training_options": dict(self.options)}


def read_run_folder(path: str | os.PathLike, epoch: int | None = None) -> RunFolder:
    """The options of the run folder ``path`` and the checkpoint to load (no weights).

    Parameters
    ----------
    path : path
        The run folder, or a ``.pth`` file in its ``training/checkpoints``.
    epoch : int, optional
        ``model_epoch_NNNN.pth`` instead of ``model_final.pth``.

    Raises
    ------
    UsageError
        One line, for a folder without options, an options file that is unsafe or
        unreadable or names no (known) dynamics class, a missing checkpoint or epoch.
    """
    path = Path(path)
    root = find_run_folder(path)
    where = f"--checkpoint {path}"
    if root is None:
        raise UsageError(f"{where}: not a DeepReach run folder (no {OPTIONS_FILE}, no "
                         f"{CHECKPOINTS}/)")
    if not (root / OPTIONS_FILE).is_file():
        raise UsageError(f"{where}: the run folder has no {OPTIONS_FILE} (the training options "
                         "reachbench reads the system and normalisation from); copy it with the "
                         "checkpoints")
    options = load_namespace(root / OPTIONS_FILE, f"{where}: {OPTIONS_FILE}")
    check_types(options, OPTION_TYPES, f"{where}: {OPTIONS_FILE}")
    dyn = dynamics_class(options, f"{where}: {OPTIONS_FILE}")
    overrides = dyn.parameters(options, f"{where}: {OPTIONS_FILE}")
    mode = options.get("set_mode", "avoid")
    if mode not in dyn.modes:
        raise UsageError(f"{where}: set_mode={mode!r}, but {dyn.name} is verified for "
                         f"{', '.join(dyn.modes)} only")
    return RunFolder(root, _checkpoint_file(path, root, epoch), options, dyn, dyn.system,
                     overrides)


def _checkpoint_file(path: Path, root: Path, epoch: int | None) -> Path:
    folder = root / CHECKPOINTS
    if path.is_file():
        named = _EPOCH.match(path.name)
        if epoch is not None and (named is None or int(named.group(1)) != epoch):
            raise UsageError(f"--checkpoint-epoch {epoch}: --checkpoint names the file "
                             f"{path.name} already; give the run folder with the epoch, or the "
                             "file alone")
        return path
    if epoch is not None and (isinstance(epoch, bool) or not isinstance(epoch, int) or epoch < 0):
        raise UsageError(f"--checkpoint-epoch {epoch!r}: must be a non-negative integer")
    chosen = folder / epoch_file(epoch)
    if chosen.is_file():
        return chosen
    epochs = available_epochs(root)
    have = (f"epochs saved: {_ranges(epochs)}" if epochs else "no model_epoch_*.pth saved")
    what = "no final model" if epoch is None else f"no epoch {epoch}"
    fix = "pass --checkpoint-epoch N of one of them" if epochs else "copy the checkpoints too"
    raise UsageError(f"--checkpoint {path}: {what} ({chosen.relative_to(root)}); {have}; {fix}")


def epoch_file(epoch: int | None) -> str:
    """The checkpoint file of ``epoch`` in ``training/checkpoints`` (``None``: the final one)."""
    return FINAL if epoch is None else f"model_epoch_{epoch:04d}.pth"


def available_epochs(root: str | os.PathLike) -> list[int]:
    """The epochs of the ``model_epoch_NNNN.pth`` files in a run folder, ascending."""
    folder = Path(root) / CHECKPOINTS
    if not folder.is_dir():
        return []
    found = (_EPOCH.match(p.name) for p in folder.iterdir())
    return sorted(int(m.group(1)) for m in found if m)


def _ranges(epochs: list[int]) -> str:
    shown = ", ".join(str(e) for e in epochs[:6])
    return shown + (f", ... {epochs[-1]} ({len(epochs)} in all)" if len(epochs) > 6 else "")


class LoadedRun(NamedTuple):
    """What :func:`load_run_folder` returns (a tuple: ``name, overrides, model, options``)."""

    system_name: str
    overrides: dict[str, Any]
    model: Any  # neural.network.forms.ValueModel
    options: dict[str, Any]


def load_run_folder(path: str | os.PathLike, epoch: int | None = None, *, system=None,
                    problem: str | None = None) -> LoadedRun:
    """Load a DeepReach run folder as a :class:`~neural.network.forms.ValueModel`.

    Parameters
    ----------
    path : path
        The run folder (``orig_opt.pickle`` + ``training/checkpoints/``), or a ``.pth``
        file in its ``training/checkpoints``.
    epoch : int, optional
        Load ``model_epoch_NNNN.pth`` (a dict holding the state dict under
        ``model``) instead of ``model_final.pth``.
    system : AbstractSystem, optional
        The system to evaluate on. Default: ``make_system(system_name, overrides)``.
        When given it must be the folder's system with the folder's parameters (a
        horizon up to ``tMax`` is allowed); a contradiction is refused in one line
        naming both values.
    problem : str, optional
        Must match the folder's (``minWith``: ``target`` -> ``brt``) when given.

    Returns
    -------
    LoadedRun
        ``(system_name, overrides, model, options)``: the reachbench system name, the
        system parameters the folder sets, the model (in eval mode, on the CPU), and
        the training options (``orig_opt.pickle`` as a dict).

    Raises
    ------
    UsageError
        One line, before any solve: a folder without options, an unsafe or unreadable
        options pickle, an unknown or missing dynamics class, a missing checkpoint or
        epoch, a state dict of the wrong shape, a contradicting system or problem.
    """
    from .weights import build_run_model

    run = read_run_folder(path, epoch)
    model = build_run_model(run, system, problem)
    return LoadedRun(run.system_name, dict(run.overrides), model, dict(run.options))
