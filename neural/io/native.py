"""Rebuild a finished reachbench model (``model.pt`` + ``config.json``)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError

from .checkpoint import (CONFIG, LOG, LOG_HASH, MODEL, MODEL_HASH, DamagedFile,
                         check_config_hash, check_file_hash, read_config, read_state_dict)
from .match import check_same_system
from ..network.forms import ModelSpec, ValueModel
from ..training.trainer import FORMAT

#: The entries of ``config.json`` a model cannot be rebuilt without.
REQUIRED = ("system", "parameters", "problem", "spec")


def load_native(path: str | os.PathLike, system=None, problem: str | None = None, *,
                where: str | None = None, verified: bool = False) -> ValueModel:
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
    where : str, optional
        How messages name the file (default ``--checkpoint PATH``).
    verified : bool
        Require the content hashes (``model_sha256`` and ``config_sha256``), as the
        cache does. By default ``model_sha256`` is checked when present, so that
        files written before hashes existed still load.

    Raises
    ------
    UsageError
        When the config is missing, malformed or does not match, or the weights
        do not fit it or their recorded hash (:class:`~neural.io.checkpoint.DamagedFile`).
    """
    from reachbench.core.systems import make_system

    path = Path(path)
    where = where or f"--checkpoint {path}"
    if not path.is_file():
        from .checkpoint import not_a_file

        raise UsageError(not_a_file(path, where))
    cfg = _read_native_config(path, where)
    if verified:
        check_config_hash(cfg, where)
    damage = _damage(path, cfg, where, verified)
    try:
        # an outside system is re-created from its spec (reachbench.core.systems.external)
        trained = make_system(cfg.get("system_spec") or cfg["system"], cfg["parameters"])
        spec = ModelSpec(**cfg["spec"])
        if system is None:
            system = trained
        check_same_system(system, trained.name, trained.parameters(), where)
        model = ValueModel(system, cfg["problem"], spec)
    except (TypeError, ValueError, KeyError) as exc:  # a config edited into nonsense
        raise UsageError(f"{where}: {CONFIG} does not describe a model "
                         f"({type(exc).__name__}: {exc})") from None
    if problem is not None and problem != cfg["problem"]:
        raise UsageError(f"{where} was trained for --problem {cfg['problem']}, not {problem}")
    try:
        state = read_state_dict(path, where)
    except UsageError:
        if damage is None:
            raise
        raise damage from None  # a truncated file: say that it is damaged, not unreadable
    if any(k.startswith("net.net.") for k in state):
        raise UsageError(f"{where}: this is a DeepReach layout; use --checkpoint-format deepreach")
    if damage is not None:  # after the layout test: the hash is model.pt's, not a foreign file's
        raise damage
    try:
        model.load_state_dict(state)
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()
        raise UsageError(f"{where}: the weights do not fit {CONFIG} "
                         f"({' '.join(first[:2])[:200]})") from None
    return model.eval()


def _damage(path: Path, cfg: dict[str, Any], where: str, verified: bool) -> DamagedFile | None:
    """The error to raise if ``path`` is off the ``model_sha256`` of ``cfg``, else ``None``."""
    if not (verified or MODEL_HASH in cfg):
        return None  # written before hashes existed: nothing to check against
    try:
        check_file_hash(path, cfg.get(MODEL_HASH), where)
    except DamagedFile as exc:
        fix = "" if verified else (f"; copy {path.name} and {CONFIG} again (or, if you changed "
                                   f"the weights on purpose, delete {MODEL_HASH} from {CONFIG})")
        return DamagedFile(f"{exc}{fix}")
    return None


def load_finished(workdir: str | os.PathLike, system, where: str) -> tuple[ValueModel, dict]:
    """The model a training run finished in ``workdir`` and its config, all hashes checked.

    Raises
    ------
    UsageError
        (:class:`~neural.io.checkpoint.DamagedFile` for a hash mismatch) starting with
        ``where``, when ``model.pt``, ``config.json`` or ``training_log.csv`` is not
        exactly what the run wrote, or the model cannot be rebuilt.
    """
    workdir = Path(workdir)
    model = load_native(workdir / MODEL, system, where=where, verified=True)
    config = read_config(workdir / CONFIG)
    check_file_hash(workdir / LOG, config.get(LOG_HASH), where)
    return model, config


def _read_native_config(path: Path, where: str) -> dict[str, Any]:
    """The ``config.json`` beside ``path``, checked for the entries a model needs."""
    cfg_path = path.parent / CONFIG
    if not cfg_path.is_file():
        raise UsageError(f"{where}: no {CONFIG} beside it; a native model needs the "
                         "config.json written with it (for a DeepReach file use "
                         "--checkpoint-format deepreach)")
    try:
        cfg = read_config(cfg_path)
    except (OSError, ValueError) as exc:  # ValueError: bad JSON or not UTF-8
        raise UsageError(f"{where}: {cfg_path} is not readable JSON ({exc}); restore the "
                         "config.json written with the model") from None
    if not isinstance(cfg, dict):
        raise UsageError(f"{where}: {cfg_path} holds a JSON {type(cfg).__name__}, not the "
                         "object written with the model")
    if cfg.get("format") != FORMAT:
        raise UsageError(f"{cfg_path}: not a reachbench neural config "
                         f"(format {cfg.get('format')!r})")
    missing = [k for k in REQUIRED if k not in cfg]
    if missing:
        raise UsageError(f"{where}: {cfg_path} lacks {', '.join(missing)}; restore the "
                         "config.json written with the model")
    if not (isinstance(cfg["spec"], dict) and isinstance(cfg["parameters"], dict)):
        raise UsageError(f"{where}: {cfg_path}: spec and parameters must be JSON objects")
    return cfg

