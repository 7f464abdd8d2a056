"""Rebuild a finished reachbench model (``model.pt`` + ``config.json``)."""

from __future__ import annotations

import os
from pathlib import Path

from reachbench.errors import UsageError

from .checkpoint import CONFIG, read_config, read_state_dict
from .forms import ModelSpec, ValueModel
from .trainer import FORMAT


def load_native(path: str | os.PathLike, system=None, problem: str | None = None) -> ValueModel:
    """Load ``path`` (a ``model.pt``) with the ``config.json`` beside it.

    Parameters
    ----------
    path : path
        The state dict written by :func:`neural.train`.
    system : AbstractSystem, optional
        The system to evaluate on; it must be the one trained for (same name and
        parameters; a shorter horizon is allowed). Default: rebuilt from the config.
    problem : str, optional
        Must match the trained problem when given.

    Raises
    ------
    UsageError
        When the config is missing or does not match, or the weights do not fit it.
    """
    from reachbench.systems import make_system

    path = Path(path)
    if not path.is_file():
        raise UsageError(f"--checkpoint {path}: no such file")
    cfg_path = path.parent / CONFIG
    if not cfg_path.is_file():
        raise UsageError(f"--checkpoint {path}: no {CONFIG} beside it; a native model needs the "
                         "config.json written with it (for a DeepReach file use "
                         "--checkpoint-format deepreach)")
    cfg = read_config(cfg_path)
    if cfg.get("format") != FORMAT:
        raise UsageError(f"{cfg_path}: not a reachbench neural config (format {cfg.get('format')!r})")
    trained = make_system(cfg["system"], cfg["parameters"])
    if system is None:
        system = trained
    _check_same_system(system, trained, path)
    if problem is not None and problem != cfg["problem"]:
        raise UsageError(f"--checkpoint {path} was trained for --problem {cfg['problem']}, "
                         f"not {problem}")
    model = ValueModel(system, cfg["problem"], ModelSpec(**cfg["spec"]))
    state = read_state_dict(path)
    if any(k.startswith("net.net.") for k in state):
        raise UsageError(f"--checkpoint {path}: this is a DeepReach layout; use "
                         "--checkpoint-format deepreach")
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise UsageError(f"--checkpoint {path}: the weights do not fit {CONFIG} "
                         f"({' '.join(first[:2])[:200]})") from None
    return model.eval()


def _check_same_system(system, trained, path) -> None:
    if system.name != trained.name:
        raise UsageError(f"--checkpoint {path} was trained for {trained.name}, not {system.name}")
    mine, theirs = system.parameters(), trained.parameters()
    for key, value in theirs.items():
        if key == "horizon":
            if mine[key] > value + 1e-9:
                raise UsageError(f"--checkpoint {path} was trained up to horizon {value:g}; "
                                 f"pass --horizon <= {value:g}")
        elif mine.get(key) != value:
            raise UsageError(f"--checkpoint {path} was trained with {key}={value!r}, not "
                             f"{mine.get(key)!r}; pass --set {key}={value}")
