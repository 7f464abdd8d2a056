"""A model card (:mod:`reachbench.core.card`) as a :class:`ValueModel`, and the card a
DeepReach run folder implies.

A card's constants map onto :class:`~neural.network.forms.ModelSpec` one for one:
``state_mean``/``state_var`` are the fixed input encoding (``input_mean``,
``input_scale``), ``angle_alpha`` alone the domain-derived ``scale`` encoding (the
``.pth`` route's), ``value_var / value_normto`` the value scale, ``value_mean`` the
offset, ``form`` the value form and ``input`` the channels. A card that describes what a
run folder or the built-in Air3D constants describe therefore builds the very same
model, bit for bit (tested).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from reachbench.core.card import ModelCard
from reachbench.core.errors import UsageError

#: DeepReach's Air3D experiment (master): a ``.pth`` given without a card is read so.
AIR3D_CARD = ModelCard(system="air3d", depth=4, width=512, value_mean=0.25, value_var=0.5,
                       value_normto=0.02, form="vanilla", tmin=0.0, tmax=1.1, angle_alpha=1.2)


def _encoding(card: ModelCard, system) -> dict[str, Any]:
    """The ModelSpec fields of the card's input: channels, per-axis mean and scale."""
    default = ("t", *system.axis_names)
    channels = None if card.channels is None or tuple(card.channels) == default \
        else tuple(card.channels)
    if card.state_mean is not None:
        return {"input_mean": card.state_mean, "input_scale": card.state_var,
                "input_channels": channels}
    if channels is None:  # the .pth route's encoding itself, not a copy of it
        return {"angle_alpha": card.angle_alpha}
    dom = system.domain
    mean = tuple(0.5 * (lo + hi) for lo, hi in zip(dom.lo, dom.hi))
    scale = tuple(0.5 * (hi - lo) * (card.angle_alpha if i in system.periodic_axes else 1.0)
                  for i, (lo, hi) in enumerate(zip(dom.lo, dom.hi)))
    return {"input_mean": mean, "input_scale": scale, "input_channels": channels}


def model_from_card(card: ModelCard, system, problem: str | None = None, *,
                    weights: str | os.PathLike | None = None, shape: bool = True):
    """The network ``card`` describes, on ``system``, with the card's (or ``weights``') file.

    Parameters
    ----------
    card : ModelCard
        A checked card.
    system : AbstractSystem
        The system to evaluate on (the card's constants must fit its axes).
    problem : str, optional
        The card's ``problem`` or the system's default when not given.
    weights : path, optional
        The state dict (DeepReach's key layout); default: the card's ``weights``.
    shape : bool
        Check the file's layers against the card's ``depth`` and ``width``.

    Raises
    ------
    UsageError
        One line: no weights file, constants that do not fit the system, a problem
        that contradicts the card, a horizon beyond ``tmax``, layers of another shape.
    """
    from .deepreach.weights import model_from_state

    card.check_system(system)
    path = weights if weights is not None else card.weights
    if path is None:
        raise UsageError(f"{card.where}: the card names no weights file; add weights = "
                         "\"FILE.pth\" (relative to the card) or pass --checkpoint FILE")
    if problem is not None and card.problem is not None and problem != card.problem:
        raise UsageError(f"{card.where}: problem = {card.problem!r}, not --problem {problem}")
    problem = problem or card.problem or system.default_problem
    label = card.source.name if card.source is not None else "the card"
    return model_from_state(
        path, system, problem, time_range=(card.tmin, card.tmax), where=f"{card.where}: ",
        horizon_fix=" or the card's normalisation.tmax",
        shape=(card.depth - 1, card.width, label) if shape else None,
        activation=card.activation, form=card.form, value_scale=card.value_scale,
        value_offset=card.value_mean, **_encoding(card, system))


def load_deepreach(path: str | os.PathLike, system, problem: str | None = None,
                   card=None) -> ValueModel:
    """Load a DeepReach ``master`` state dict as a :class:`ValueModel` of ``system``.

    Parameters
    ----------
    path : path
        A file saved by ``torch.save(model.state_dict())`` in DeepReach (a dict
        holding it under ``"model"`` is accepted too). Loaded with ``weights_only``.
    system : AbstractSystem
        The system the model was trained for (its input size is checked).
    problem : str, optional
        ``brt`` (default: the system's), ``brs`` or ``brat``.
    card : ModelCard, optional
        The model's card (:mod:`reachbench.core.card`); default
        :data:`AIR3D_CARD`, the constants of DeepReach's Air3D experiment.

    Raises
    ------
    UsageError
        For a file of another layout (naming the mismatch), or a horizon outside
        the model's time range.
    """
    return model_from_card(card or AIR3D_CARD, system, problem, weights=path, shape=False)


def card_of_run(run, weights_base: str | os.PathLike | None = None) -> dict[str, Any]:
    """The card (TOML-ready tables) a :class:`~neural.io.deepreach.folder.RunFolder` implies.

    Parameters
    ----------
    run : RunFolder
        The folder's options and chosen checkpoint.
    weights_base : path, optional
        The folder the card will be written to: ``weights`` is then relative to it;
        ``None``: the absolute path.

    Raises
    ------
    UsageError
        For options the card cannot state (a constant that is not finite, no network size).
    """
    from reachbench.core.systems import make_system

    system = make_system(run.system_name, run.overrides)
    norm, (tmin, tmax) = run.normalisation(), run.time_range()
    hidden, width = run.options.get("num_hl"), run.options.get("num_nl")
    if hidden is None or width is None:
        hidden, width = _shape_of(run.checkpoint)
    weights = Path(run.checkpoint).resolve()
    if weights_base is not None:
        weights = Path(os.path.relpath(weights, Path(weights_base).resolve()))
    values = [*norm["state_mean"], *norm["state_var"], norm["value_mean"], norm["value_var"],
              norm["value_normto"], tmin, tmax]
    if not all(math.isfinite(v) for v in values):
        raise UsageError(f"{run.where}: a normalisation constant is not finite: {values}")
    parameters = {k: v for k, v in run.overrides.items()}
    return {"system": run.system_name, "weights": str(weights), "problem": run.problem(),
            "parameters": parameters,
            "network": {"depth": int(hidden) + 1, "width": int(width),
                        "activation": run.activation(),
                        "input": ["t", *system.axis_names]},
            "normalisation": {"state_mean": [float(v) for v in norm["state_mean"]],
                              "state_var": [float(v) for v in norm["state_var"]],
                              "value_mean": float(norm["value_mean"]),
                              "value_var": float(norm["value_var"]),
                              "value_normto": float(norm["value_normto"]),
                              "form": run.form(), "tmin": tmin, "tmax": tmax}}


def _shape_of(path) -> tuple[int, int]:
    """``(num_hl, num_nl)`` of a DeepReach state dict (for options that do not say)."""
    from .checkpoint import read_state_dict

    state = read_state_dict(path)
    n = len([k for k in state if k.endswith(".weight")])
    return n - 2, int(state["net.net.0.0.weight"].shape[0])
