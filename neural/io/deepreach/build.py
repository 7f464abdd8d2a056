"""Build the :class:`~neural.network.forms.ValueModel` of a DeepReach run folder (its weights read).

Separate from :mod:`neural.io.deepreach.folder` (the folder and its options, no torch work) so
that telling a folder's system costs no weights. Every check here happens before any
solve: the system the run evaluates on must be the folder's, the state dict must have
the shape the options say, and the horizon must lie in the trained time range.
"""

from __future__ import annotations

from reachbench.core.errors import UsageError

from ..checkpoint import read_state_dict
from .weights import _check_shapes, _layers, load_layers
from ...network.forms import ModelSpec, ValueModel


def build_model(run, system=None, problem: str | None = None) -> ValueModel:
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
    check_same_system(run, system)
    trained = run.problem()
    if problem is not None and problem != trained:
        raise UsageError(f"{run.where}: trained for --problem {trained} (minWith="
                         f"{run.options.get('minWith', 'target')!r}), not --problem {problem}")
    tmin, tmax = run.time_range()
    if not (tmin <= 0.0 and system.horizon <= tmax + 1e-9):
        raise UsageError(f"{run.where}: horizon {system.horizon:g} s lies outside the trained "
                         f"time range [tMin, tMax] = [{tmin:g}, {tmax:g}]; pass --horizon <= "
                         f"{tmax:g}")
    layers = _layers(read_state_dict(run.checkpoint), run.checkpoint)
    width, depth = _check_shapes(layers, system, run.checkpoint)
    _check_options_shape(run, width, depth)
    norm = run.normalisation()
    try:
        spec = ModelSpec(width=width, depth=depth, activation=run.activation(), omega0=30.0,
                         form=run.form(), value_scale=norm["value_var"] / norm["value_normto"],
                         value_offset=norm["value_mean"], periodic_encoding="scale",
                         angle_alpha=norm["angle_alpha_factor"], time_scale=1.0,
                         input_mean=norm["state_mean"], input_scale=norm["state_var"])
    except (ValueError, TypeError) as exc:
        raise UsageError(f"{run.where}: model={run.options.get('model')!r} does not fit the "
                         f"network ({exc})") from None
    return load_layers(ValueModel(system, trained, spec), layers)


def _check_options_shape(run, width: int, depth: int) -> None:
    """The state dict must be the network the options describe (``num_hl``, ``num_nl``)."""
    hidden, nodes = run.options.get("num_hl"), run.options.get("num_nl")
    # DeepReach's num_hl counts the layers between the input layer and the output one
    if hidden is not None and depth != hidden + 1 or nodes is not None and width != nodes:
        raise UsageError(f"--checkpoint {run.checkpoint}: the state dict is a {depth - 1}x{width} "
                         f"network (num_hl x num_nl), but {run.root.name}/orig_opt.pickle says "
                         f"num_hl={hidden}, num_nl={nodes}; it is not this run's model")


def check_same_system(run, system) -> None:
    """Refuse a system other than the folder's, or the folder's with other parameters."""
    dyn = run.dynamics
    if system.name != run.system_name:
        raise UsageError(f"{run.where}: trained for {dyn.name} (reachbench system "
                         f"{run.system_name}), not {system.name}; run `reachbench run "
                         f"{run.system_name} --checkpoint {run.root}` or `reachbench verify "
                         f"{run.root}`")
    mine = system.parameters()
    for option in dyn.options:
        if option.parameter is None:
            continue
        theirs = run.overrides[option.parameter]
        if mine.get(option.parameter) != theirs:
            raise UsageError(f"{run.where}: trained with {option.name}={theirs!r} (orig_opt."
                             f"pickle), but the run has {option.parameter}="
                             f"{mine.get(option.parameter)!r}; drop --set "
                             f"{option.parameter}={mine.get(option.parameter)}")
    mode = run.options.get("set_mode", "avoid")
    if system.mode != mode:
        raise UsageError(f"{run.where}: trained with set_mode={mode!r}, but {system.name} is "
                         f"a {system.mode} problem")
