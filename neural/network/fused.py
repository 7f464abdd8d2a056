"""Hand-written derivatives of the sine MLP: the fast path for training and inference.

The HJI loss needs the network's input gradient inside the loss, so the generic
path differentiates twice (``autograd.grad(create_graph=True)`` then
``backward``). On a CPU most of that time goes to elementwise kernels that
autograd recomputes (``sin``, ``cos``, products for each graph level). For the
sine MLP both passes have a short closed form, written out here:

forward, hidden layers ``k = 1 .. L-1`` and the linear output::

    z_k = a_{k-1} W_k^T + b_k,   a_k = sin(w z_k),   C_k = w cos(w z_k)
    y   = a_{L-1} W_L^T + b_L

input gradient ``g_k = dy/da_k`` (``g_0 = dy/de``, e the input features)::

    g_{L-1} = W_L,   delta_k = g_k * C_k,   g_{k-1} = delta_k W_k

and, given ``ybar = dLoss/dy`` and ``g0bar = dLoss/dg_0``, the weight gradients by
reversing both chains (``dC_k/dz_k = -w^2 a_k``, ``da_k/dz_k = C_k``). Only the
loss head (a few (N,)-sized operations and the system's Hamiltonian) still goes
through autograd, so the dynamics, forms and encodings stay generic. The result
equals the autograd path's to rounding (tested in float64).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .forms import ValueModel


@dataclass
class _Cache:
    """Per-layer tensors kept from the forward pass for the backward pass."""

    inputs: list[torch.Tensor]  # a_0 .. a_{L-1}
    cosines: list[torch.Tensor]  # C_1 .. C_{L-1}
    grads: list[torch.Tensor]  # g_1 .. g_{L-1}
    deltas: list[torch.Tensor]  # delta_1 .. delta_{L-1}


def supports(model: ValueModel) -> bool:
    """Whether the fused path applies: one sine activation throughout (also given as a list
    of ``"sine"`` per layer, as DeepReach run folders do)."""
    from .model import Sine

    net = getattr(model, "net", None)  # a foreign model (reachbench.verify) has none
    return isinstance(getattr(net, "act", None), Sine)


@torch.no_grad()
def value_and_input_grad(net, e: torch.Tensor):
    """``y`` (N,) and ``g_0 = dy/de`` (N, F) for inference, in place where it can be.

    The same numbers as :func:`forward_with_input_grad` (to rounding: the products are
    taken in the same order) with one (N, width) temporary per layer fewer: the sine
    overwrites its pre-activation and the backward chain overwrites the cosines. A
    rollout step of a 3 x 512 network is these six matmuls and little else.
    """
    omega = net.act.omega0
    layers = net.linears
    a, cosines = e, []
    for layer in layers[:-1]:
        u = torch.addmm(layer.bias, a, layer.weight.t()).mul_(omega)
        cosines.append(torch.cos(u).mul_(omega))
        a = u.sin_()
    out = layers[-1]
    y = torch.addmm(out.bias, a, out.weight.t()).squeeze(-1)
    delta = cosines[-1].mul_(out.weight)
    for k in range(len(layers) - 2, 0, -1):
        delta = cosines[k - 1].mul_(delta @ layers[k].weight)
    return y, delta @ layers[0].weight


@torch.no_grad()
def forward_value(net, e: torch.Tensor) -> torch.Tensor:
    """``y`` (N,) alone, in place: the same operations as ``net(e)`` in the same order
    (``addmm``, the scale by ``omega``, the sine), so the same numbers, with one
    (N, width) temporary per layer instead of three."""
    omega = net.act.omega0
    a = e
    for layer in net.linears[:-1]:
        a = torch.addmm(layer.bias, a, layer.weight.t()).mul_(omega).sin_()
    out = net.linears[-1]
    return torch.addmm(out.bias, a, out.weight.t()).squeeze(-1)


def value(model: ValueModel, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """Inference: ``V`` at states ``x`` (N, n) and times-to-go ``tau`` (N,), as ``model(x, tau)``."""
    with torch.no_grad():
        return model.head(x, tau, forward_value(model.net, model.encoding(x, tau)))


@torch.no_grad()
def forward_with_input_grad(net, e: torch.Tensor, keep: bool = False):
    """``y`` (N,), ``g_0 = dy/de`` (N, F) and, with ``keep``, the cache for :func:`backward`."""
    omega = net.act.omega0
    layers = net.linears
    a, inputs, cosines = e, [e], []
    for layer in layers[:-1]:
        u = torch.addmm(layer.bias, a, layer.weight.t()).mul_(omega)
        a = torch.sin(u)
        cosines.append(torch.cos(u).mul_(omega))
        inputs.append(a)
    out = layers[-1]
    y = torch.addmm(out.bias, a, out.weight.t()).squeeze(-1)
    g = out.weight.expand(e.shape[0], -1)
    grads, deltas = [], []
    for k in range(len(layers) - 2, -1, -1):
        delta = g * cosines[k]
        if keep:
            grads.append(g)
            deltas.append(delta)
        g = delta @ layers[k].weight
    cache = _Cache(inputs, cosines, grads[::-1], deltas[::-1]) if keep else None
    return y, g, cache


@torch.no_grad()
def backward(net, cache: _Cache, ybar: torch.Tensor, g0bar: torch.Tensor) -> list[torch.Tensor]:
    """Gradients of the loss for ``net.parameters()`` (weight, bias per layer, in order)."""
    omega = net.act.omega0
    layers = net.linears
    hidden = len(layers) - 1
    w_grads: list[torch.Tensor] = [None] * len(layers)  # type: ignore[list-item]
    b_grads: list[torch.Tensor] = [None] * len(layers)  # type: ignore[list-item]
    zbar_c = []  # contribution of the input-gradient chain to dLoss/dz_k
    gbar = g0bar
    for k in range(hidden):  # reverse of g_{k-1} = delta_k W_k, bottom up
        delta, g, a, c = cache.deltas[k], cache.grads[k], cache.inputs[k + 1], cache.cosines[k]
        w_grads[k] = delta.t() @ gbar
        dbar = gbar @ layers[k].weight.t()
        gbar = dbar * c
        zbar_c.append(dbar.mul_(g).mul_(a).mul_(-omega * omega))
    out = layers[-1]
    w_last = ybar.unsqueeze(0) @ cache.inputs[-1] + gbar.sum(0, keepdim=True)
    w_grads[-1], b_grads[-1] = w_last, ybar.sum().reshape(1)
    abar = ybar.unsqueeze(1) * out.weight
    for k in range(hidden - 1, -1, -1):  # reverse of the forward chain, top down
        zbar = zbar_c[k].addcmul_(abar, cache.cosines[k])
        w_grads[k] = torch.addmm(w_grads[k], zbar.t(), cache.inputs[k])
        b_grads[k] = zbar.sum(0)
        if k > 0:
            abar = zbar @ layers[k].weight
    return [g for pair in zip(w_grads, b_grads) for g in pair]


def derivatives_from_output(model: ValueModel, x: torch.Tensor, tau: torch.Tensor,
                            y: torch.Tensor, g0: torch.Tensor, create_graph: bool):
    """``V``, ``dV/dtau`` and ``grad_x V`` from the network output and its input gradient.

    The chain rule through the encoding and the value form runs in autograd
    (cheap: per-sample scalars); ``y`` and ``g0`` may be leaves requiring grad.
    """
    with torch.enable_grad():
        x = x.detach().requires_grad_(True)
        tau = tau.detach().requires_grad_(True)
        if not y.requires_grad:  # inference: y is data, but the head's dV/dy is still needed
            y = y.detach().requires_grad_(True)
        e = model.encoding(x, tau)
        dydx, dydt = torch.autograd.grad(e, (x, tau), grad_outputs=g0, create_graph=create_graph)
        v = model.head(x, tau, y)
        fx, ft, fy = torch.autograd.grad(v.sum(), (x, tau, y), create_graph=create_graph,
                                         allow_unused=True, materialize_grads=True)
    return v, ft + fy * dydt, fx + fy.unsqueeze(-1) * dydx


def closed_form_derivatives(model: ValueModel, x: torch.Tensor, tau: torch.Tensor):
    """Inference: ``V``, ``dV/dtau``, ``grad_x V`` without building a training graph (the
    closed form of :func:`neural.network.forms.value_and_derivatives`, sine networks only)."""
    with torch.no_grad():
        e = model.encoding(x, tau)
        y, g0 = value_and_input_grad(model.net, e)
    v, dt, dx = derivatives_from_output(model, x, tau, y, g0, create_graph=False)
    return v.detach(), dt.detach(), dx.detach()


def plain_input_grad(model: ValueModel) -> bool:
    """Whether :func:`input_gradient` applies: a ``vanilla`` value form (``V = s y + c``)
    over a :class:`~neural.network.forms.FixedEncoding` of ``(t, x)`` (no extra channels),
    as the published DeepReach run folders are. Then ``grad_x V`` is the network's input
    gradient times constants, with no autograd head at all."""
    from .forms import FixedEncoding

    enc = getattr(model, "encoding", None)
    return (supports(model) and model.spec.form == "vanilla"
            and isinstance(enc, FixedEncoding) and enc.channels is None)


def input_gradient(model: ValueModel, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """``grad_x V`` (N, n) alone, for a model :func:`plain_input_grad` accepts.

    The same numbers as :func:`closed_form_derivatives`'s third output (a -0 may come out
    +0, the same sign for a bang-bang control): the
    autograd head computes ``0 + s * (g0[:, 1:] / scale)`` (the wrap passes its gradient
    through, the offset has none), the same operations in the same dtype. A rollout step
    asks for nothing else; the autograd head cost about 6 us of a 61 us state-step on the
    9-D model (10 %), measured in benchmarks/bench_rollout_step.py --breakdown.
    """
    with torch.no_grad():
        enc = model.encoding
        _, g0 = value_and_input_grad(model.net, enc(x, tau))
        return (g0[:, 1:] / enc.scale.to(x.dtype)).mul_(model.spec.value_scale)


def loss_and_gradients(model: ValueModel, x: torch.Tensor, tau: torch.Tensor, loss_fn):
    """Evaluate ``loss_fn(v, dvdt, dvdx)`` and store the weight gradients in ``.grad``.

    ``loss_fn`` returns an object with a scalar ``total`` tensor (e.g.
    :class:`neural.training.losses.LossTerms`); it is returned unchanged.
    """
    with torch.no_grad():
        e = model.encoding(x, tau)
        y, g0, cache = forward_with_input_grad(model.net, e, keep=True)
    y.requires_grad_(True)
    g0.requires_grad_(True)
    v, dvdt, dvdx = derivatives_from_output(model, x, tau, y, g0, create_graph=True)
    with torch.enable_grad():
        terms = loss_fn(v, dvdt, dvdx)
        ybar, g0bar = torch.autograd.grad(terms.total, (y, g0), allow_unused=True,
                                          materialize_grads=True)
    for p, g in zip(model.net.parameters(), backward(model.net, cache, ybar, g0bar)):
        p.grad = g.reshape(p.shape)
    return terms
