"""A DeepReach run folder read through the user's own dynamics class (``--dynamics PATH``).

:func:`read_user_run` reads the folder's options (the safe unpickler) and builds the
class they name from the user's ``dynamics.py`` (:mod:`.user_module`) as a
:class:`~.adapter.DeepReachSystem`; :class:`ClassValueModel` is the network queried the
way DeepReach's code queries it -- through the class's ``coord_to_input``,
``io_to_value`` and ``io_to_dv`` -- so a custom input layout, extra input channels, a
``diff_model``, a per-axis normalisation all work with no flag:

    input = coord_to_input([t, wrap(x)]);  out = net(input);  V = io_to_value(input, out)

and ``(dV/dt, dV/dx) = io_to_dv(input, out)`` where the class has it (autograd through
the three calls otherwise). The network is DeepReach's ``SingleBVPNet`` layout
(``net.net.{i}.0``) with ``input_dim`` inputs.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from reachbench.core.errors import UsageError

from ..checkpoint import read_state_dict
from .adapter import DeepReachSystem, adapted_system
from .classes import check_types
from .folder import OPTIONS_FILE, OPTION_TYPES, RunFolder, _checkpoint_file, find_run_folder
from .reach_avoid import check_min_with
from .safe_pickle import load_namespace


@dataclass(frozen=True)
class UserRun(RunFolder):
    """A run folder whose dynamics class is the user's own (``system``: it adapted)."""

    system: Any = None
    dynamics_path: str = ""

    def normalisation(self) -> dict[str, Any]:
        d = self.system.dyn
        return {k: _plain(getattr(d, k, None)) for k in
                ("state_mean", "state_var", "value_mean", "value_var", "value_normto",
                 "diff_model", "input_dim")}

    def problem(self) -> str:
        """``brat`` for a reach-avoid class (trained with ``minWith='target'``), else the
        folder's ``minWith`` problem."""
        if self.system is None or not self.system.has_obstacle:
            return super().problem()
        check_min_with(self.options, self.where)
        return "brat"

    def check_system(self, system) -> None:
        if not isinstance(system, DeepReachSystem) or system.class_name != self.system.class_name:
            raise UsageError(f"{self.where}: with --dynamics the system is the run folder's "
                             f"class {self.system.class_name}; give `reachbench run "
                             f"{self.system.class_name} ...` or `reachbench verify RUN_DIR`")

    def summary(self) -> dict[str, Any]:
        s = self.system
        return {"run_folder": str(self.root), "checkpoint_file": str(self.checkpoint),
                "dynamics_class": s.class_name, "dynamics_file": s.dynamics_file,
                "dynamics_source_sha256": s.source, "system": s.name,
                "periodic_axes": list(s.periodic_axes),
                "dissipation_bounds": ("the class's own" if not s._estimated else
                                       f"estimated x {s.dissipation_factor:g}"),
                "problem": ("reach-avoid (BRAT, brat_hjivi): target reach_fn, obstacle "
                            "-avoid_fn, the control minimises" if s.has_obstacle
                            else f"{s.mode} ({self.problem().upper()})"),
                "hamiltonian": "the class's own" if s._own_hamiltonian
                else "p . dsdt(x, u*, d*) (the class's raises NotImplementedError)",
                "normalisation": self.normalisation(), "training_options": dict(self.options)}


def _plain(v: Any) -> Any:
    if isinstance(v, torch.Tensor):
        return v.tolist()
    return v if isinstance(v, (int, float, str, bool, type(None), list, tuple)) else repr(v)


def read_user_run(path: str | os.PathLike, dynamics: str, epoch: int | None = None,
                  horizon: float | None = None) -> UserRun:
    """The run folder ``path`` with its class built from the user's ``dynamics`` file.

    Raises
    ------
    UsageError
        One line: not a run folder, unsafe options, a missing checkpoint, or anything
        the user's module or class gets wrong.
    """
    path = Path(path)
    where = f"--checkpoint {path}"
    root = find_run_folder(path)
    if root is None or not (root / OPTIONS_FILE).is_file():
        raise UsageError(f"{where}: not a DeepReach run folder (no {OPTIONS_FILE}); --dynamics "
                         "reads the class's options from it")
    options = load_namespace(root / OPTIONS_FILE, f"{where}: {OPTIONS_FILE}")
    check_types(options, OPTION_TYPES, f"{where}: {OPTIONS_FILE}")
    checkpoint = _checkpoint_file(path, root, epoch)
    from .user_module import build_dynamics, import_dynamics

    user = import_dynamics(dynamics)
    _, args = build_dynamics(user, options.get("dynamics_class"), options,
                             f"--dynamics {dynamics}")
    run = UserRun(root, checkpoint, options, None, str(options["dynamics_class"]), {})
    tmax = run.time_range()[1]
    system = adapted_system(dynamics, options["dynamics_class"], args,
                            tmax if horizon is None else horizon)
    run = UserRun(root, checkpoint, options, None, system.name, {}, system, str(dynamics))
    run.problem()  # a reach-avoid class's minWith is refused here, before any solve
    return run


@dataclass(frozen=True)
class ClassModelSpec:
    """What the runner reports of a model read through the user's class."""

    width: int
    depth: int
    activation: Any
    input_dim: int
    gradients: str
    form: str = "the class's io_to_value"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class ClassValueModel(torch.nn.Module):
    """V of a DeepReach network through the user's class (:class:`ValueModel`'s duck type).

    ``network`` (not ``net``): the fused closed-form path of reachbench's own models,
    which assumes their input encoding, must never apply to it.
    """

    is_class_model = True

    def __init__(self, system: DeepReachSystem, problem: str, network, spec: ClassModelSpec):
        super().__init__()
        self.system, self.problem, self.network, self.spec = system, problem, network, spec
        self.dyn = system.dyn

    def _input(self, x, tau):
        """``coord_to_input([t, wrap(x)])``, as DeepReach's rollouts ask the network."""
        x = self.dyn.equivalent_wrapped_state(x)
        return self.dyn.coord_to_input(torch.cat([tau.reshape(-1, 1).to(x.dtype), x], -1))

    def _io(self, x, tau):
        # DeepReach's model makes its input a leaf that requires grad: io_to_dv differentiates
        # the output with respect to it
        inp = self._input(x, tau).detach().requires_grad_(True)
        return inp, self.network(inp)

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """V at states (N, n) and times-to-go (N,)."""
        inp = self._input(x, tau)
        return self.dyn.io_to_value(inp, self.network(inp))

    def derivatives(self, x: torch.Tensor, tau: torch.Tensor):
        """``(V, dV/dtau, grad_x V)``: the class's ``io_to_dv`` where it has one."""
        if callable(getattr(self.dyn, "io_to_dv", None)):
            inp, out = self._io(x, tau)
            v = self.dyn.io_to_value(inp, out)
            dv = self.dyn.io_to_dv(inp, out)
            return v.detach(), dv[:, 0].detach(), dv[:, 1:1 + x.shape[1]].detach()
        x = x.detach().requires_grad_(True)
        tau = tau.detach().requires_grad_(True)
        v = self.forward(x, tau)
        gx, gt = torch.autograd.grad(v.sum(), (x, tau))
        return v.detach(), gt, gx

    def boundary(self, x: torch.Tensor) -> torch.Tensor:
        """``b(x)`` for states (N, n): the class's ``boundary_fn``."""
        b = self.system.boundary_value(tuple(x.unbind(-1)), self.problem, torch)
        return torch.as_tensor(b, dtype=x.dtype, device=x.device).expand(x.shape[:-1])


def build_class_model(run: UserRun, system=None, problem: str | None = None) -> ClassValueModel:
    """The network of ``run`` read through its class, on ``system`` (default: the run's).

    Raises
    ------
    UsageError
        For another system or problem than the folder's, a horizon beyond ``tMax``, or a
        state dict whose shape is not the options' network with the class's ``input_dim``.
    """
    from ...network.model import MLP
    from .weights import _check_options_shape, _layers

    system = run.system if system is None else system
    run.check_system(system)
    trained = run.problem()
    if problem is not None and problem != trained:
        raise UsageError(f"{run.where}: trained for --problem {trained}, not --problem {problem}")
    tmin, tmax = run.time_range()
    if not (tmin <= 0.0 and system.horizon <= tmax + 1e-9):
        raise UsageError(f"{run.where}: horizon {system.horizon:g} s lies outside the "
                         f"checkpoint's time range [{tmin:g}, {tmax:g}]; pass --horizon <= "
                         f"{tmax:g}")
    layers = _layers(read_state_dict(run.checkpoint), run.checkpoint)
    n_in = int(getattr(system.dyn, "input_dim", 1 + system.state_dim))
    width, depth = layers[0][0].shape[0], len(layers) - 1
    if layers[0][0].shape[1] != n_in:
        raise UsageError(f"--checkpoint {run.checkpoint}: net.net.0.0.weight takes "
                         f"{layers[0][0].shape[1]} inputs, but {system.class_name}.input_dim "
                         f"is {n_in}; it is not this class's model")
    _check_options_shape((run.options.get("num_hl"), run.options.get("num_nl"),
                          f"{run.root.name}/{OPTIONS_FILE}"), width, depth, run.checkpoint)
    try:
        net = MLP(n_in, width, depth, run.activation(), 30.0)
        native = {}
        for i, (w, b) in enumerate(layers):
            native[f"linears.{i}.weight"], native[f"linears.{i}.bias"] = w.float(), b.float()
        net.load_state_dict(native)
    except (ValueError, RuntimeError) as exc:
        raise UsageError(f"{run.where}: model={run.options.get('model')!r} does not fit the "
                         f"network ({str(exc).splitlines()[0]})") from None
    grads = "io_to_dv" if callable(getattr(system.dyn, "io_to_dv", None)) else "autograd"
    spec = ClassModelSpec(width, depth, run.activation(), n_in, grads)
    model = ClassValueModel(system, trained, net.eval(), spec)
    _first_call(model)
    return model.eval()


def _first_call(model: ClassValueModel) -> None:
    """One value and one gradient query: a class whose model I/O raises fails here, early."""
    sys_ = model.system
    lo, hi = torch.tensor(sys_.domain.lo), torch.tensor(sys_.domain.hi)
    x = (lo + 0.5 * (hi - lo)).float().reshape(1, -1).repeat(2, 1)
    tau = torch.full((2,), float(sys_.horizon))
    try:
        v = model(x, tau)
        _, _, g = model.derivatives(x, tau)
    except Exception as exc:  # noqa: BLE001 - the user's code
        raise UsageError(f"--dynamics: {sys_.class_name}'s coord_to_input/io_to_value/io_to_dv "
                         f"raised {type(exc).__name__}: {exc} on the network's first query; "
                         "fix the class") from None
    if tuple(v.shape) != (2,) or tuple(g.shape) != (2, sys_.state_dim):
        raise UsageError(f"--dynamics: {sys_.class_name}.io_to_value/io_to_dv return shapes "
                         f"{tuple(v.shape)}/{tuple(g.shape)} for 2 states; expected (2,) and "
                         f"(2, {sys_.state_dim})")
