"""A ``--checkpoint`` resolved once per run: what it names, its options, and its model.

A run asks about its checkpoint three times before the first score: the command line
(which system a DeepReach run folder sets), the checks before any folder exists (the
whole model is loaded, and its boundary condition checked, so that a bad file stops
the run there) and the solver itself. :func:`resolve` answers all three from one
:class:`ModelSource`: ``orig_opt.pickle`` is read once, the weights are loaded once and
the boundary check runs once. Resolved sources are remembered per process, keyed by
the path, the epoch and the size, mtime and sha256 of every file the model is read
from, so an edited file is read again.
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

from reachbench.core.hashing import file_sha256

from .checkpoint import CONFIG
from .deepreach.folder import (CHECKPOINTS, OPTIONS_FILE, RunFolder, epoch_file,
                               find_run_folder, read_run_folder)

#: Sources kept: a run resolves one checkpoint, so this only spans one run (and bounds
#: how long an in-memory model handed to reachbench.verify stays referenced).
KEEP = 2
_SOURCES: OrderedDict[tuple, ModelSource] = OrderedDict()


class Loaded(NamedTuple):
    """A loaded model and its boundary check (:class:`neural.boundary_check.BoundaryCheck`)."""

    model: Any
    boundary: Any


class ModelSource:
    """What a ``--checkpoint`` names, read once.

    Attributes
    ----------
    checkpoint : str
        The option as given (messages name it).
    kind : str
        ``memory`` (a model handed over in Python), ``deepreach-run`` (a DeepReach run
        folder, or a ``.pth`` inside one) or ``file`` (a native or DeepReach file).
    run : RunFolder or None
        The run folder's options and chosen checkpoint (``deepreach-run`` only).
    """

    def __init__(self, checkpoint: str, run: RunFolder | None = None,
                 foreign: Callable[[Any, str], Any] | None = None) -> None:
        self.checkpoint = str(checkpoint)
        self.run = run
        self._foreign = foreign
        self.kind = "memory" if foreign else "deepreach-run" if run is not None else "file"
        if getattr(run, "dynamics_path", ""):
            self.kind = "deepreach-class"
        self._last: tuple | None = None

    def load(self, system, problem: str | None, *, fmt: str = "native", card=None) -> Loaded:
        """The model on ``system``, its boundary condition checked; loaded once per system.

        Parameters
        ----------
        system : AbstractSystem
            The system the run evaluates on (the same object again returns the same model).
        problem : str, optional
            ``--problem`` (``None``: the model's own, or the system's default).
        fmt : str
            ``native`` or ``deepreach``, for a ``file``.
        card : ModelCard, optional
            ``--card``: the model card of a DeepReach file (:mod:`neural.io.card`).

        Raises
        ------
        UsageError
            One line, for a model that contradicts the run, does not load or breaks its
            boundary condition grossly.
        """
        from ..boundary_check import boundary_check

        key = (problem, fmt, card)
        if self._last is not None and self._last[0] is system and self._last[1] == key:
            return self._last[2]
        model = self._build(system, problem, fmt, card)
        loaded = Loaded(model, boundary_check(model).refuse_if_gross(
            f"--checkpoint {self.checkpoint}"))
        self._last = (system, key, loaded)
        return loaded

    def _build(self, system, problem, fmt, card):
        from .card import load_deepreach, model_from_card
        from .deepreach.weights import build_run_model
        from .native import load_native

        if self._foreign is not None:
            return self._foreign(system, problem or system.default_problem)
        if self.run is not None:
            if self.kind == "deepreach-class":
                from .deepreach.adapter_model import build_class_model

                return build_class_model(self.run, system, problem)
            return build_run_model(self.run, system, problem)
        if card is not None:
            return model_from_card(card, system, problem, weights=self.checkpoint)
        if fmt == "deepreach":
            return load_deepreach(self.checkpoint, system, problem or system.default_problem)
        return load_native(self.checkpoint, system, problem)


def resolve(checkpoint: str | os.PathLike, epoch: int | None = None, *,
            foreign: Callable[[Any, str], Any] | None = None,
            dynamics: str | os.PathLike | None = None) -> ModelSource:
    """The :class:`ModelSource` of ``checkpoint``, read at most once while its files stay.

    Parameters
    ----------
    checkpoint : path or str
        ``--checkpoint``: a file, or a DeepReach run folder.
    epoch : int, optional
        ``--checkpoint-epoch`` of a run folder.
    foreign : callable, optional
        ``(system, problem) -> model`` for a model handed over in Python; ``checkpoint``
        is then its id.
    dynamics : path, optional
        ``--dynamics``: the run folder is read through the user's own dynamics class
        (``kind`` ``deepreach-class``); the key holds the fingerprint of its file.

    Raises
    ------
    UsageError
        One line, for a run folder whose options cannot be read or whose checkpoint or
        epoch is missing.
    """
    key = ("memory", str(checkpoint)) if foreign else _key(Path(checkpoint), epoch)
    if dynamics is not None:
        from .deepreach.user_module import dynamics_file

        key = (*key, "dynamics", _fingerprint(dynamics_file(dynamics)))
    found = _SOURCES.get(key)
    if found is None:
        run = None
        if dynamics is not None and foreign is None:
            from .deepreach.adapter_model import read_user_run

            run = read_user_run(checkpoint, str(dynamics), epoch)
        elif foreign is None and find_run_folder(checkpoint) is not None:
            run = read_run_folder(checkpoint, epoch)
        found = ModelSource(str(checkpoint), run, foreign)
        _SOURCES[key] = found
        while len(_SOURCES) > KEEP:
            _SOURCES.popitem(last=False)
    _SOURCES.move_to_end(key)
    return found


def _key(path: Path, epoch) -> tuple:
    """The path, the epoch and a fingerprint of every file the model is read from."""
    root = find_run_folder(path)
    if root is None:
        files = [path, path.parent / CONFIG]  # a native model.pt needs its config.json
    elif path.is_file():
        files = [root / OPTIONS_FILE, path]
    else:
        chosen = epoch is None or isinstance(epoch, int) and not isinstance(epoch, bool)
        files = [root / OPTIONS_FILE] + ([root / CHECKPOINTS / epoch_file(epoch)] if chosen
                                         else [])
    return (str(path.resolve()), repr(epoch), *(_fingerprint(f) for f in files))


def _fingerprint(path: Path) -> tuple:
    try:
        stat = path.stat()
        if not path.is_file():
            return (str(path), None)
        sha = file_sha256(path)
    except OSError:
        return (str(path), None)
    return (str(path), stat.st_size, stat.st_mtime_ns, sha)
