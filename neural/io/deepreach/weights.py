"""Models saved by the DeepReach repository (``master`` layout), run as native models.

Layout (DeepReach's master branch, ``SingleBVPNet``): ``net.net.{i}.0.weight`` and
``.bias`` for ``i = 0 .. L-1``, every hidden layer followed by ``sin(30 z)``. The
input is ``(t, x_1 / s_1, ..., x_n / s_n)`` with raw time ``t`` (time-to-go) and,
for Air3D, ``s = (1, 1, alpha * pi)``; the output is ``V = scale * out + offset``
(``vanilla``, master) or ``V = l(x) + scale * t * out`` (``exact``, later
``public_release``). In reachbench terms that is the ``scale`` periodic encoding
with the domain's half-widths, ``time_scale = 1`` and the matching value form, so
a DeepReach model becomes an ordinary :class:`ValueModel` and goes through the same
evaluation as a model trained here.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass

import torch

from reachbench.core.errors import UsageError

from ..checkpoint import read_state_dict
from ...network.forms import ModelSpec, ValueModel

_KEY = re.compile(r"^net\.net\.(\d+)\.0\.(weight|bias)$")


@dataclass(frozen=True)
class DeepReachNormalisation:
    """DeepReach's normalisation constants (defaults: its Air3D experiment).

    Attributes
    ----------
    angle_alpha : float
        Periodic axes enter as ``angle / (alpha * pi)`` (``angle_alpha``, 1.2).
    value_scale, value_offset : float
        ``value_var / value_normto = 0.5 / 0.02 = 25`` and ``value_mean = 0.25``.
    tmin, tmax : float
        The time range the model was trained on (``--tMin 0 --tMax 1.1``).
    form : str
        ``vanilla`` (master) or ``exact``.

    Raises
    ------
    UsageError
        Naming the ``--deepreach-*`` flag of a value the model cannot use: a
        non-finite number, ``angle_alpha`` or ``value_scale`` <= 0 (they divide or
        scale the network's input and output), ``tmax <= tmin``, an unknown form.
    """

    angle_alpha: float = 1.2
    value_scale: float = 25.0
    value_offset: float = 0.25
    tmin: float = 0.0
    tmax: float = 1.1
    form: str = "vanilla"

    def __post_init__(self) -> None:
        for name in ("angle_alpha", "value_scale", "value_offset", "tmin", "tmax"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise UsageError(f"{_flag(name)} {value!r}: must be a finite number")
        for name in ("angle_alpha", "value_scale"):
            if getattr(self, name) <= 0:
                raise UsageError(f"{_flag(name)} {getattr(self, name)!r}: must be positive")
        if self.tmax <= self.tmin:
            raise UsageError(f"--deepreach-tmax {self.tmax!r}: must exceed --deepreach-tmin "
                             f"{self.tmin!r}")
        if self.form not in ("vanilla", "exact"):
            raise UsageError(f"--deepreach-form {self.form!r}: choose vanilla or exact")


def _flag(name: str) -> str:
    return "--deepreach-" + name.replace("_", "-")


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


def _check_shapes(layers, system, path) -> tuple[int, int]:
    where = f"--checkpoint {path}: layer shapes do not fit"
    if len(layers) < 2:
        raise UsageError(f"{where}: {len(layers)} linear layer(s), need at least 2")
    need = 1 + system.state_dim
    w0 = layers[0][0]
    if w0.ndim != 2 or w0.shape[1] != need:
        raise UsageError(f"{where}: net.net.0.0.weight takes {tuple(w0.shape)[1:]} inputs but "
                         f"{system.name} needs {need} (t, {', '.join(system.axis_names)})")
    width = w0.shape[0]
    for i, (w, b) in enumerate(layers):
        n_out = 1 if i == len(layers) - 1 else width
        n_in = need if i == 0 else width
        if tuple(w.shape) != (n_out, n_in) or tuple(b.shape) != (n_out,):
            raise UsageError(f"{where}: net.net.{i}.0.weight is {tuple(w.shape)} and .bias "
                             f"{tuple(b.shape)}, expected ({n_out}, {n_in}) and ({n_out},)")
    return width, len(layers) - 1


def load_deepreach(path: str | os.PathLike, system, problem: str | None = None,
                   norm: DeepReachNormalisation = DeepReachNormalisation()) -> ValueModel:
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
    norm : DeepReachNormalisation
        The normalisation constants of the training run.

    Raises
    ------
    UsageError
        For a file of another layout (naming the mismatch), or a horizon outside
        the model's time range.
    """
    if not (norm.tmin <= 0.0 and system.horizon <= norm.tmax + 1e-9):
        raise UsageError(f"horizon {system.horizon:g} s lies outside the checkpoint's time range "
                         f"[{norm.tmin:g}, {norm.tmax:g}]; pass --horizon <= {norm.tmax:g} "
                         "or the model's --deepreach-tmax")
    state = read_state_dict(path)
    layers = _layers(state, path)
    width, depth = _check_shapes(layers, system, path)
    spec = ModelSpec(width=width, depth=depth, activation="sine", omega0=30.0, form=norm.form,
                     value_scale=norm.value_scale, value_offset=norm.value_offset,
                     periodic_encoding="scale", angle_alpha=norm.angle_alpha, time_scale=1.0)
    model = ValueModel(system, problem or system.default_problem, spec)
    return load_layers(model, layers)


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
