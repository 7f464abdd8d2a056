"""Batched numpy queries of a trained model: V, its gradients, the safety controller.

:class:`NeuralValue` has the same ``value(x, tau)`` / ``gradient(x, tau)`` duck
type as :class:`reachbench.core.value.ValueFunction`, so controllers and rollouts use
either without knowing which solver produced it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from reachbench.core.errors import ResourceError
from reachbench.core.models import AbstractValueModel
from reachbench.core.value import ValueFunction

from .network import fused
from .network.forms import ValueModel, value_and_derivatives
from .device import keep_freed_memory, torch_threads

OUTSIDE = ("nan", "clamp", "extrapolate")
BATCH = 65536  #: states per value() call of on_grid (and the bound of on_grid_bytes)
#: Points per pass of a gradient query (a rollout step) and of a value query: small
#: enough that a layer's (batch, width) activations stay in cache (a 3 x 512 net: 22 us
#: of CPU per state for V at 4,096 against 35 us at 65,536; the gradient is flat from
#: 1,024 to 8,192); measured in benchmarks/bench_rollout_step.py.
GRAD_BATCH = 4096
VALUE_BATCH = 4096


class NeuralValue(AbstractValueModel):
    """V(x, tau) of a :class:`ValueModel`, queried with numpy arrays in batches.

    Parameters
    ----------
    model : ValueModel
        The trained model (kept on its device; put in eval mode).
    batch_size : int
        Points per forward pass of a value query.
    grad_batch : int
        Points per pass of a gradient query (:meth:`derivatives`; bounds its memory).
    threads : int, optional
        Intra-op CPU threads for each query (``None``: torch's setting). Small
        queries, as a rollout makes every time step, run best on one thread.
    project : bool
        Clamp :meth:`value` (and :meth:`on_grid`) like the grid solver clamps its
        solution: ``min(V, l)`` for a BRT, ``max(min(V, l), g)`` for a BRAT (nothing
        for a BRS). The exact value obeys these bounds (a state in the target is
        unsafe whatever the time), so the clamp only ever moves V towards the truth;
        the network does not obey them by construction (the exact form pins
        ``V = l`` at ``tau = 0`` only). ``False`` gives the network's V as is.
        :meth:`derivatives`, and so the controller, always use the network itself:
        where the clamp binds, ``grad l`` says nothing about the game (on Air3D it
        leaves the evader's turn undetermined) and the network's gradient does; with
        ``grad l`` there, Air3D networks' controllers violated from 2-2.7x as many
        states (reports/BENCHMARKS.md, "Final weight, clamp and controller").

    Notes
    -----
    States are arrays of shape ``(..., n)``; ``tau`` is a number or an array
    broadcastable to the leading shape. Periodic axes are always wrapped.
    ``outside`` says what happens to states beyond the domain box on the other
    axes: ``"nan"`` (like the grid's interpolant), ``"clamp"`` to the box, or
    ``"extrapolate"`` (evaluate the network anyway).
    """

    outside = "nan"  # the network was trained on the domain only
    #: It can answer beyond the box too (``outside="extrapolate"``): rollouts that query a
    #: foreign model as its own code does (``--query raw``) ask it there.
    extrapolates = True

    def __init__(self, model: ValueModel, batch_size: int = VALUE_BATCH,
                 threads: int | None = None, project: bool = True,
                 grad_batch: int = GRAD_BATCH) -> None:
        self.model = model.eval()
        self.threads = threads
        self.project = bool(project) and model.problem in ("brt", "brat")
        keep_freed_memory()  # rollouts query small batches hundreds of times
        self.system = model.system
        self.batch_size = int(batch_size)
        self.grad_batch = int(grad_batch)
        self._fused = fused.supports(model)
        self._own_derivatives = callable(getattr(model, "derivatives", None))
        self._plain_grad = fused.plain_input_grad(model)  # as derivatives(): fused first
        param = next(model.parameters())
        self.device, self.dtype = param.device, param.dtype
        dom = self.system.domain
        self._lo, self._hi = np.asarray(dom.lo), np.asarray(dom.hi)
        self._bounded = np.array([i not in self.system.periodic_axes
                                  for i in range(self.system.state_dim)])

    # -- preparation ----------------------------------------------------------------
    def _prepare(self, x, tau, outside: str):
        if outside not in OUTSIDE:
            raise ValueError(f"outside={outside!r}; choose from {OUTSIDE}")
        x = np.asarray(x, dtype=float)
        n = self.system.state_dim
        if x.shape[-1:] != (n,):
            raise ValueError(f"states must have shape (..., {n}), got {x.shape}")
        lead = x.shape[:-1]
        flat = x.reshape(-1, n)
        taus = np.array(np.broadcast_to(np.asarray(tau, dtype=float), lead)).reshape(-1)
        lo, hi = self._lo[self._bounded], self._hi[self._bounded]
        bad = np.zeros(flat.shape[0], dtype=bool)
        if outside != "extrapolate" and self._bounded.any():
            sub = flat[:, self._bounded]
            bad = np.any((sub < lo) | (sub > hi), axis=1)
            if outside == "clamp" and bad.any():
                flat = flat.copy()
                flat[:, self._bounded] = np.clip(sub, lo, hi)
                bad[:] = False
        return flat, taus, lead, bad

    def _chunks(self, flat, taus, size: int | None = None):
        size = int(size or self.batch_size)
        for s in range(0, flat.shape[0], size):
            xb = torch.tensor(flat[s:s + size], dtype=self.dtype, device=self.device)
            tb = torch.tensor(taus[s:s + size], dtype=self.dtype, device=self.device)
            yield s, xb, tb

    def _projected(self, xb: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """The clamp of ``project`` applied to the values ``v`` of one batch."""
        xs = tuple(xb.unbind(-1))
        v = torch.minimum(v, self.system.target(xs, torch))
        if self.model.problem == "brat":
            v = torch.maximum(v, self.system.obstacle(xs, torch))
        return v

    # -- queries ----------------------------------------------------------------------
    def value(self, x, tau, outside: str = "nan") -> np.ndarray:
        """V at states ``x`` (..., n) and time-to-go ``tau``; shape ``x.shape[:-1]``."""
        flat, taus, lead, bad = self._prepare(x, tau, outside)
        out = np.empty(flat.shape[0])
        with torch.no_grad(), torch_threads(self.threads):
            for s, xb, tb in self._chunks(flat, taus):
                vb = fused.value(self.model, xb, tb) if self._fused else self.model(xb, tb)
                if self.project:
                    vb = self._projected(xb, vb)
                out[s:s + xb.shape[0]] = vb.double().cpu().numpy()
        out[bad] = np.nan
        return out.reshape(lead)

    def derivatives(self, x, tau, outside: str = "clamp") -> tuple[np.ndarray, ...]:
        """The network's ``(V, dV/dtau, grad_x V)``, shapes lead, lead and ``(*lead, n)``.

        Never clamped (see ``project``): these are the network's own derivatives.
        """
        flat, taus, lead, bad = self._prepare(x, tau, outside)
        n = self.system.state_dim
        v, dt, dx = np.empty(flat.shape[0]), np.empty(flat.shape[0]), np.empty((flat.shape[0], n))
        with torch.enable_grad(), torch_threads(self.threads):
            for s, xb, tb in self._chunks(flat, taus, self.grad_batch):
                if self._fused:  # closed-form network derivatives: no autograd graph of the net
                    vb, tb_, xb_ = fused.closed_form_derivatives(self.model, xb, tb)
                elif self._own_derivatives:  # a DeepReach class's io_to_dv (adapter_model)
                    vb, tb_, xb_ = self.model.derivatives(xb, tb)
                else:
                    vb, tb_, xb_ = value_and_derivatives(self.model, xb, tb, create_graph=False)
                e = s + xb.shape[0]
                v[s:e], dt[s:e] = vb.detach().double().cpu().numpy(), tb_.double().cpu().numpy()
                dx[s:e] = xb_.double().cpu().numpy()
        v[bad], dt[bad], dx[bad] = np.nan, np.nan, np.nan
        return v.reshape(lead), dt.reshape(lead), dx.reshape(*lead, n)

    def gradient(self, x, tau, outside: str = "clamp") -> np.ndarray:
        """``grad_x V`` at states ``x`` (..., n); shape ``(..., n)``.

        What a rollout step asks for: where the model's head is plain
        (:func:`~neural.network.fused.plain_input_grad`), the network's input gradient
        scaled in closed form, bit for bit :meth:`derivatives`' third output without
        its autograd head; else that output.
        """
        if not self._plain_grad:
            return self.derivatives(x, tau, outside)[2]
        flat, taus, lead, bad = self._prepare(x, tau, outside)
        n = self.system.state_dim
        dx = np.empty((flat.shape[0], n))
        with torch_threads(self.threads):
            for s, xb, tb in self._chunks(flat, taus, self.grad_batch):
                dx[s:s + xb.shape[0]] = fused.input_gradient(self.model, xb, tb).cpu().numpy()
        dx[bad] = np.nan
        return dx.reshape(*lead, n)

    def _inputs(self, which: str, x, tau) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        p = self.gradient(x, tau)
        xs, ps = tuple(np.moveaxis(x, -1, 0)), tuple(np.moveaxis(p, -1, 0))
        fn = self.system.optimal_control if which == "u" else self.system.optimal_disturbance
        parts = fn(xs, ps, np)
        lead = x.shape[:-1]
        if not parts:
            return np.zeros((*lead, 0))
        return np.stack([np.broadcast_to(np.asarray(c, dtype=float), lead) for c in parts], -1)

    def optimal_control(self, x, tau) -> np.ndarray:
        """The safety controller ``u*(x, tau)`` from ``grad V``; shape ``(..., m)``."""
        return self._inputs("u", x, tau)

    def optimal_disturbance(self, x, tau) -> np.ndarray:
        """The worst-case disturbance ``d*(x, tau)`` from ``grad V``; shape ``(..., k)``."""
        return self._inputs("d", x, tau)

    # -- on a grid ----------------------------------------------------------------------
    def on_grid(self, grid, times, metadata: Mapping[str, Any] | None = None,
                progress: bool | None = False) -> ValueFunction:
        """V sampled on ``grid``'s own nodes at each of ``times`` (the grid solver's layout).

        :func:`on_grid_bytes` bounds its memory; keep the two in step. ``progress``: a
        bar on a terminal (``True``), else a log line every 30 s (a 3 x 512 network takes
        about 15 s per time on 101**3 nodes).
        """
        from reachbench.core.progress import progress as make_progress

        states = grid.states().reshape(-1, grid.ndim)
        times = np.asarray(times, dtype=float)
        values = np.empty((len(times), *grid.shape))  # filled in place: no stacked copy
        flat = values.reshape(len(times), -1)
        step = max(BATCH, 1)
        bar = make_progress(len(times) * states.shape[0], "network on the grid", "state",
                            bar=bool(progress))
        try:
            for i, t in enumerate(times):
                for s in range(0, states.shape[0], step):
                    flat[i, s:s + step] = self.value(states[s:s + step], float(t),
                                                     outside="clamp")
                    bar.update(min(step, states.shape[0] - s))
        finally:
            bar.close()
        return ValueFunction(values, times, grid, dict(metadata or {}))


def on_grid_bytes(grid, n_times: int, width: int, batch_size: int = BATCH) -> int:
    """An upper bound of the peak memory of :meth:`NeuralValue.on_grid`, in bytes.

    Parameters
    ----------
    grid : Grid
        The grid sampled.
    n_times : int
        The number of saved times.
    width : int
        The network's hidden width (its activations dominate a forward pass).
    batch_size : int
        Points per forward pass.

    Notes
    -----
    Counts the float64 states (``N x n``) and values (``n_times x N``) that live
    throughout; the temporaries of one :meth:`NeuralValue.value` call over all
    ``N`` nodes (times, output, the box test's copy of the bounded axes and its
    masks, a clamped copy of the states); and one batch's float32 tensors. The
    node count uses Python integers, so absurd grids do not overflow.
    """
    nodes, n = math.prod(int(s) for s in grid.shape), grid.ndim
    lasting = nodes * n * 8 + n_times * nodes * 8
    per_call = nodes * (2 * 8 + 2 * n * 8 + 3 * n + 2)
    per_batch = min(batch_size, nodes) * (3 * width * 4 + 4 * (n + 1) + 8)
    return lasting + per_call + per_batch


def check_grid_memory(grid, n_times: int, width: int) -> int:
    """Return :func:`on_grid_bytes`; raise :class:`ResourceError` if over 80% of free memory.

    The grid solver's margin: checked before training, so that a run does not
    train for hours and then fail to hold its own output.
    """
    from reachbench.core import resources

    need = on_grid_bytes(grid, n_times, width)
    avail, source = resources.available_memory()
    limit = 0.8 * avail
    if need > limit:
        shape = "x".join(map(str, grid.shape))
        raise ResourceError(f"sampling the neural V on grid {shape} at {n_times} times needs "
                            f"an estimated {need / 2**30:,.2f} GiB, over {limit / 2**30:,.2f} "
                            f"GiB (80% of {source}); use a smaller --grid or fewer --times")
    return need
