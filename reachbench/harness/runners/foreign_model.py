"""Models handed over in Python (:func:`reachbench.verify`): a torch module or a numpy callable.

The neural runner scores whatever its ``checkpoint`` option names. A model that lives
only in memory is registered here under an id (``memory:...``), the option names the
id, and the runner turns it into a :class:`ForeignModel`: a ``torch.nn.Module`` with
the duck type of :class:`neural.ValueModel` (``forward(x, tau)``, ``system``,
``problem``, ``spec``), so that the runner's own :class:`neural.NeuralValue` -- the
values on the grid, the gradients, the controller of the rollouts -- serves it
unchanged. The CLI and the API so run one code path.

The calling convention of a user's model, with ``N`` states of dimension ``n``:

* ``model(t, x)``: ``t`` time-to-go of shape ``(N, 1)``, ``x`` states ``(N, n)``; it
  returns ``V`` of shape ``(N,)`` or ``(N, 1)``. Periodic axes are wrapped into the
  domain's period first.
* a ``torch.nn.Module`` gets tensors of its own dtype and device; its gradients come
  from autograd.
* any other callable gets float64 numpy arrays and returns an array; its gradients
  (for the controller and the worst-case disturbance of the rollouts) come from
  central finite differences with step ``fd_step`` times each axis's width (``t``: its
  horizon), one batched call of ``2 (n + 1) N`` states. The run says so: the metric
  ``gradient_finite_differences`` is 1 and a note names the step.

Only the neural runner imports this module, and torch only inside the functions.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from reachbench.core.errors import UsageError

PREFIX = "memory:"
#: Default finite-difference step, a fraction of each axis's width: a float32 network
#: rounds at about 1e-7 |V|, which this step keeps below 1e-4 of the slope.
FD_STEP = 1e-3
#: Width assumed for a model whose layers are unknown (memory estimates of V on the grid).
ASSUMED_WIDTH = 512


@dataclass(frozen=True)
class Registered:
    """A model handed over in Python and how its gradients are taken."""

    model: Any
    kind: str  # "module" or "callable"
    fd_step: float = FD_STEP


_REGISTRY: dict[str, Registered] = {}


def is_memory(ref: Any) -> bool:
    """Whether a ``checkpoint`` option names an in-memory model."""
    return isinstance(ref, str) and ref.startswith(PREFIX)


def register(model: Any, kind: str, fd_step: float = FD_STEP) -> str:
    """Keep ``model`` under a fresh id (what the ``checkpoint`` option then holds)."""
    if kind not in ("module", "callable"):
        raise ValueError(f"kind={kind!r}: module or callable")
    if not (np.isfinite(fd_step) and 0 < fd_step < 0.5):
        raise UsageError(f"fd_step={fd_step!r}: a fraction of each axis's width in (0, 0.5)")
    ref = f"{PREFIX}{kind}-{uuid.uuid4().hex[:12]}"
    _REGISTRY[ref] = Registered(model, kind, float(fd_step))
    return ref


def release(ref: str) -> None:
    """Forget the model of ``ref`` (a finished run keeps no reference to it)."""
    _REGISTRY.pop(ref, None)


@dataclass(frozen=True)
class ForeignSpec:
    """What is known of a model that is not one of ours (the runner's ``model.spec``)."""

    kind: str
    gradients: str
    fd_step: float | None
    activation: str = "foreign"  # not "sine": the fused closed-form path never applies
    form: str = "foreign"
    width: int = ASSUMED_WIDTH

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def load(ref: str, system, problem: str):
    """The :class:`ForeignModel` of ``ref``, checked on two states.

    Raises
    ------
    UsageError
        For an id not registered in this process, or a model whose answer has the
        wrong shape or type.
    """
    entry = _REGISTRY.get(ref)
    if entry is None:
        raise UsageError(f"--checkpoint {ref}: an in-memory model of another process (or "
                         "a finished reachbench.verify call); pass the model to "
                         "reachbench.verify itself")
    model = _foreign_class()(entry, system, problem)
    lo = np.asarray(system.domain.lo, dtype=float)
    hi = np.asarray(system.domain.hi, dtype=float)
    model.check(np.stack([lo + 0.25 * (hi - lo), lo + 0.75 * (hi - lo)]), system.horizon)
    return model


def record(ctx, folder, model) -> bool:
    """Describe an in-memory model in the run folder; ``False`` for any other model.

    Its weights are not ours to save: ``neural/model.json`` says what it was, and the
    metrics say how its gradients were taken.
    """
    if not getattr(model, "is_foreign", False):
        return False
    spec = model.spec
    described = {"model": model.description, **spec.to_dict()}
    (folder / "model.json").write_text(json.dumps(described, indent=2) + "\n")
    ctx.add_metric("neural", "gradient_finite_differences", float(spec.kind == "callable"),
                   "bool")
    if spec.kind == "callable":
        ctx.note(f"neural: evaluating an in-memory callable {model.description}; its "
                 f"gradients (controller, rollouts) are central finite differences with "
                 f"step {spec.fd_step:g} x each axis's width")
    else:
        ctx.note(f"neural: evaluating an in-memory torch module {model.description} "
                 "(gradients by autograd)")
    return True


def _foreign_class():
    """:class:`ForeignModel`, built on first use so that torch is imported only then."""
    global _FOREIGN
    if _FOREIGN is None:
        _FOREIGN = _build_classes()
    return _FOREIGN


_FOREIGN = None


def _build_classes():
    import torch

    def wrap(x, system, mod):
        """Periodic axes into ``[lo, hi)`` (``mod``: the array module's remainder)."""
        if not system.periodic_axes:
            return x
        x = x.clone() if isinstance(x, torch.Tensor) else x.copy()
        for i in system.periodic_axes:
            lo, hi = system.domain.lo[i], system.domain.hi[i]
            x[:, i] = lo + mod(x[:, i] - lo, hi - lo)
        return x

    def as_values(v, n: int, what: str):
        if getattr(v, "shape", None) not in ((n,), (n, 1)):
            raise UsageError(f"the model {what} returned shape {getattr(v, 'shape', type(v))} "
                             f"for {n} states; return V of shape (N,) or (N, 1)")
        return v.reshape(n)

    class NumpyValue(torch.autograd.Function):
        """V of a numpy callable, with central finite differences as its backward pass."""

        @staticmethod
        def forward(ctx, x, tau, owner):
            ctx.owner = owner
            ctx.save_for_backward(x, tau)
            v = owner.call_numpy(tau.detach().cpu().double().numpy(),
                                 x.detach().cpu().double().numpy())
            return torch.as_tensor(v, dtype=x.dtype, device=x.device)

        @staticmethod
        def backward(ctx, grad):
            x, tau = ctx.saved_tensors
            owner = ctx.owner
            xn, tn = x.detach().cpu().double().numpy(), tau.detach().cpu().double().numpy()
            n_pts, n = xn.shape
            steps = owner.steps
            xs, ts = [], []
            for i in range(n):  # x + h e_i, x - h e_i for every axis, then tau +- h
                for s in (1.0, -1.0):
                    shifted = xn.copy()
                    shifted[:, i] += s * steps[i]
                    xs.append(shifted)
                    ts.append(tn)
            t_hi = tn + steps[n]
            t_lo = np.maximum(tn - steps[n], 0.0)  # tau < 0 is outside the model's range
            xs += [xn, xn]
            ts += [t_hi, t_lo]
            v = owner.call_numpy(np.concatenate(ts), np.concatenate(xs)).reshape(-1, n_pts)
            gx = np.stack([(v[2 * i] - v[2 * i + 1]) / (2 * steps[i]) for i in range(n)], -1)
            gt = (v[2 * n] - v[2 * n + 1]) / (t_hi - t_lo)
            g = grad.detach().cpu().double().numpy()
            out_x = torch.as_tensor(g[:, None] * gx, dtype=x.dtype, device=x.device)
            out_t = torch.as_tensor(g * gt, dtype=tau.dtype, device=tau.device)
            return out_x, out_t, None

    class ForeignModel(torch.nn.Module):
        """A user's ``model(t, x)`` with :class:`neural.ValueModel`'s ``forward(x, tau)``."""

        is_foreign = True

        def __init__(self, entry: Registered, system, problem: str) -> None:
            super().__init__()
            self.system, self.problem = system, problem
            self.kind = entry.kind
            if entry.kind == "module":
                self.net = entry.model  # a submodule: its parameters count and move with it
                first = next(iter(entry.model.parameters()), None)
                dtype = first.dtype if first is not None else torch.float32
                device = first.device if first is not None else torch.device("cpu")
                self.fn = None
            else:
                self.fn, dtype, device = entry.model, torch.float64, torch.device("cpu")
            # NeuralValue takes its device and dtype from the first parameter: an empty one
            self.anchor = torch.nn.Parameter(torch.zeros(0, dtype=dtype, device=device),
                                             requires_grad=False)
            dom = system.domain
            widths = [b - a for a, b in zip(dom.lo, dom.hi)] + [system.horizon]
            self.steps = [entry.fd_step * w for w in widths]
            self.spec = ForeignSpec(
                kind=entry.kind, gradients="autograd" if entry.kind == "module"
                else "central finite differences",
                fd_step=None if entry.kind == "module" else entry.fd_step)
            self.description = _describe(entry.model)

        def call_numpy(self, tau: np.ndarray, x: np.ndarray) -> np.ndarray:
            x = wrap(x, self.system, np.mod)
            v = np.asarray(self.fn(tau.reshape(-1, 1), x), dtype=float)
            return as_values(v, x.shape[0], self.description)

        def forward(self, x, tau):
            """V at states (N, n) and times-to-go (N,)."""
            if self.fn is not None:
                return NumpyValue.apply(x, tau, self)
            v = self.net(tau.reshape(-1, 1), wrap(x, self.system, torch.remainder))
            if not isinstance(v, torch.Tensor):
                raise UsageError(f"the model {self.description} returned "
                                 f"{type(v).__name__}, not a tensor")
            return as_values(v, x.shape[0], self.description)

        def boundary(self, x):
            """``b(x)`` for states (N, n): ``l``, or ``max(l, g)`` for a BRAT (the boundary
            condition the runner checks every loaded model against)."""
            b = self.system.boundary_value(tuple(x.unbind(-1)), self.problem, torch)
            return torch.as_tensor(b, dtype=x.dtype, device=x.device).expand(x.shape[:-1])

        def check(self, states: np.ndarray, horizon: float) -> None:
            """One call on ``states`` at ``tau = horizon``: a wrong answer fails here, early."""
            with torch.no_grad():
                x = torch.tensor(states, dtype=self.anchor.dtype, device=self.anchor.device)
                tau = torch.full((states.shape[0],), float(horizon), dtype=x.dtype,
                                 device=x.device)
                try:
                    self.forward(x, tau)
                except UsageError:
                    raise
                except Exception as exc:  # noqa: BLE001 - the user's model
                    raise UsageError(f"the model {self.description} fails on states of "
                                     f"shape (N, {states.shape[1]}) and t of shape (N, 1): "
                                     f"{type(exc).__name__}: {exc}") from None

    return ForeignModel


def _describe(model: Any) -> str:
    name = getattr(model, "__qualname__", None) or type(model).__qualname__
    return f"{getattr(model, '__module__', None) or type(model).__module__}.{name}"
