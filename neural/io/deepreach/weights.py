"""DeepReach's state dicts as value models: the one builder, from a file or a run folder.

Layout (DeepReach's master branch, ``SingleBVPNet``): ``net.net.{i}.0.weight`` and
``.bias`` for ``i = 0 .. L-1``, every hidden layer followed by ``sin(30 z)``. The
input is ``(t, x_1 / s_1, ..., x_n / s_n)`` with raw time ``t`` (time-to-go) and,
for Air3D, ``s = (1, 1, alpha * pi)``; the output is ``V = scale * out + offset``
(``vanilla``, master) or ``V = l(x) + scale * t * out`` (``exact``, later
``public_release``). In reachbench terms that is the ``scale`` periodic encoding
with the domain's half-widths, ``time_scale = 1`` and the matching value form, so
a DeepReach model becomes an ordinary :class:`ValueModel` and goes through the same
evaluation as a model trained here.

:func:`model_from_state` is the one builder: :func:`neural.io.card.load_deepreach`
(a file, with a model card's constants) and :func:`build_run_model` (a run folder, its
options read by :mod:`neural.io.deepreach.folder`) hand it their constants. Every check happens
before any solve: the system must be the folder's, the state dict must have the shape
the options say, and the horizon must lie in the trained time range.
"""

from __future__ import annotations

import os
import re
from typing import Any

import torch

from reachbench.core.errors import UsageError

from ..checkpoint import read_state_dict
from ...network.forms import ModelSpec, ValueModel

_KEY = re.compile(r"^net\.net\.(\d+)\.0\.(weight|bias)$")


def _layers(state: dict[str, torch.Tensor], path) -> list[tuple[torch.Tensor, torch.Tensor]]:
    where = f"--checkpoint {path}: not a DeepReach master checkpoint"
    indices = {}
    for key in state:
        m = _KEY.match(key)
        if m is None:
            hint = ("; it looks like a reachbench model, use --checkpoint-format native"
                    if key.startswith("net.linears.") else "")
            raise UsageError(f"{where}: unexpected key {key!r} (expected net.net.{{i}}.0.weight "
                             f"and .bias){hint}")
        indices.setdefault(int(m.group(1)), set()).add(m.group(2))
    if not indices:
        raise UsageError(f"{where}: the state dict is empty")
    for i in range(max(indices) + 1):
        missing = {"weight", "bias"} - indices.get(i, set())
        if missing:
            raise UsageError(f"{where}: missing key net.net.{i}.0.{sorted(missing)[0]}")
    return [(state[f"net.net.{i}.0.weight"], state[f"net.net.{i}.0.bias"])
            for i in range(len(indices))]


def _check_shapes(layers, system, path, channels=None) -> tuple[int, int]:
    where = f"--checkpoint {path}: layer shapes do not fit"
    if len(layers) < 2:
        raise UsageError(f"{where}: {len(layers)} linear layer(s), need at least 2")
    channels = channels or ("t", *system.axis_names)
    need = len(channels)
    w0 = layers[0][0]
    if w0.ndim != 2 or w0.shape[1] != need:
        raise UsageError(f"{where}: net.net.0.0.weight takes {tuple(w0.shape)[1:]} inputs but "
                         f"{system.name} needs {need} ({', '.join(channels)})")
    width = w0.shape[0]
    for i, (w, b) in enumerate(layers):
        n_out = 1 if i == len(layers) - 1 else width
        n_in = need if i == 0 else width
        if tuple(w.shape) != (n_out, n_in) or tuple(b.shape) != (n_out,):
            raise UsageError(f"{where}: net.net.{i}.0.weight is {tuple(w.shape)} and .bias "
                             f"{tuple(b.shape)}, expected ({n_out}, {n_in}) and ({n_out},)")
    return width, len(layers) - 1


def model_from_state(path: str | os.PathLike, system, problem: str, *,
                     time_range: tuple[float, float], where: str, horizon_fix: str = "",
                     shape: tuple[Any, Any, str] | None = None, **constants: Any) -> ValueModel:
    """The DeepReach state dict in ``path`` as a :class:`ValueModel` of ``system``.

    Parameters
    ----------
    path : path
        A ``torch.save``d state dict in DeepReach's master key layout (loaded with
        ``weights_only``).
    system : AbstractSystem
        The system to evaluate on (its input size is checked).
    problem : str
        The reachbench problem the model solves.
    time_range : (float, float)
        The trained ``(tmin, tmax)``: the run's horizon must lie inside (checked
        before the file is read).
    where, horizon_fix : str
        How messages start, and what a horizon message suggests besides ``--horizon``.
    shape : (num_hl, num_nl, file), optional
        The network the training options in ``file`` describe (``None``: unknown).
    **constants
        The :class:`ModelSpec` fields that differ per source: ``activation``, ``form``,
        ``value_scale``, ``value_offset``, ``angle_alpha`` and optionally ``input_mean``,
        ``input_scale`` and ``input_channels``.

    Raises
    ------
    UsageError
        A horizon beyond the time range, a state dict of another layout or shape, or
        constants (an activation list) that do not fit the layers.
    """
    tmin, tmax = time_range
    if not (tmin <= 0.0 and system.horizon <= tmax + 1e-9):
        raise UsageError(f"{where}horizon {system.horizon:g} s lies outside the checkpoint's "
                         f"time range [{tmin:g}, {tmax:g}]; pass --horizon <= {tmax:g}"
                         f"{horizon_fix}")
    layers = _layers(read_state_dict(path), path)
    width, depth = _check_shapes(layers, system, path, constants.get("input_channels"))
    if shape is not None:
        _check_options_shape(shape, width, depth, path)
    try:
        spec = ModelSpec(width=width, depth=depth, omega0=30.0, periodic_encoding="scale",
                         time_scale=1.0, **constants)
    except (ValueError, TypeError) as exc:
        raise UsageError(f"{where}model={constants.get('activation')!r} does not fit the "
                         f"network ({exc})") from None
    return load_layers(ValueModel(system, problem, spec), layers)


def _check_options_shape(shape, width: int, depth: int, path) -> None:
    """The state dict must be the network the options describe (``num_hl``, ``num_nl``)."""
    hidden, nodes, file = shape
    # DeepReach's num_hl counts the layers between the input layer and the output one
    if hidden is not None and depth != hidden + 1 or nodes is not None and width != nodes:
        raise UsageError(f"--checkpoint {path}: the state dict is a {depth - 1}x{width} "
                         f"network (num_hl x num_nl), but {file} says num_hl={hidden}, "
                         f"num_nl={nodes}; it is not this run's model")


def build_run_model(run, system=None, problem: str | None = None) -> ValueModel:
    """The model of ``run`` (a :class:`~neural.io.deepreach.folder.RunFolder`) on ``system``.

    Raises
    ------
    UsageError
        For a system or problem that contradicts the folder (naming both values), a
        horizon beyond ``tMax``, a state dict of another layout or shape than the
        options say, or an activation list that does not fit the layers.
    """
    from reachbench.core.systems import make_system

    if system is None:
        system = make_system(run.system_name, run.overrides)
    run.check_system(system)
    trained = run.problem()
    if problem is not None and problem != trained:
        raise UsageError(f"{run.where}: trained for --problem {trained} (minWith="
                         f"{run.options.get('minWith', 'target')!r}), not --problem {problem}")
    norm = run.normalisation()
    shape = (run.options.get("num_hl"), run.options.get("num_nl"),
             f"{run.root.name}/orig_opt.pickle")
    return model_from_state(run.checkpoint, system, trained, time_range=run.time_range(),
                            where=f"{run.where}: ", shape=shape, activation=run.activation(),
                            form=run.form(), value_scale=norm["value_var"] / norm["value_normto"],
                            value_offset=norm["value_mean"], angle_alpha=norm["angle_alpha_factor"],
                            input_mean=norm["state_mean"], input_scale=norm["state_var"])


def load_layers(model: ValueModel, layers) -> ValueModel:
    """Copy DeepReach's ``(weight, bias)`` pairs into ``model`` (float32, eval mode)."""
    native = {}
    for i, (w, b) in enumerate(layers):
        native[f"net.linears.{i}.weight"] = w.to(torch.float32)
        native[f"net.linears.{i}.bias"] = b.to(torch.float32)
    model.load_state_dict(native)
    return model.eval()


def to_deepreach_state_dict(model: ValueModel) -> dict[str, torch.Tensor]:
    """The weights of a sine :class:`ValueModel` in DeepReach's master key layout."""
    out = {}
    for i, layer in enumerate(model.net.linears):
        out[f"net.net.{i}.0.weight"] = layer.weight.detach().cpu().clone()
        out[f"net.net.{i}.0.bias"] = layer.bias.detach().cpu().clone()
    return out
