"""The multilayer perceptron: sine (SIREN/DeepReach) or a standard activation."""

from __future__ import annotations

import math

import torch
from torch import nn


class Sine(nn.Module):
    """``sin(omega0 * z)``: the frequency is folded into the activation, as in DeepReach."""

    def __init__(self, omega0: float) -> None:
        super().__init__()
        self.omega0 = float(omega0)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.sin(self.omega0 * z)

    def extra_repr(self) -> str:
        return f"omega0={self.omega0}"


ACTIVATIONS = ("sine", "relu", "tanh", "sigmoid")


def _activation(name: str, omega0: float) -> nn.Module:
    if name == "sine":
        return Sine(omega0)
    return {"relu": nn.ReLU, "tanh": nn.Tanh, "sigmoid": nn.Sigmoid}[name]()


def layer_activations(activation, depth: int) -> tuple[str, ...]:
    """One activation name per hidden layer: ``activation`` repeated, or its entries.

    Raises
    ------
    ValueError
        For an unknown name, or a list whose length is not ``depth``.
    """
    names = (activation,) * depth if isinstance(activation, str) else tuple(activation)
    if len(names) != depth:
        raise ValueError(f"activation lists {len(names)} layers ({', '.join(names)}) but the "
                         f"network has {depth} hidden layers")
    for name in names:
        if name not in ACTIVATIONS:
            raise ValueError(f"activation {name!r}; choose from {', '.join(ACTIVATIONS)}")
    return names


class MLP(nn.Module):
    """``in -> width`` (activation) ``-> width`` ... ``-> 1`` (linear).

    Parameters
    ----------
    in_features : int
        Number of input features.
    width, depth : int
        Hidden width and number of hidden (activation) layers.
    activation : str or sequence of str
        ``sine``, ``relu``, ``tanh`` or ``sigmoid`` after every hidden layer, or one name
        per hidden layer (DeepReach variants mix them: relu, sine, relu, sine).
    omega0 : float
        Frequency of the sine activation.

    Notes
    -----
    The sine initialisation is DeepReach's: the first layer's weights are
    ``U(-1/n_in, 1/n_in)``, every later layer's (the output layer included)
    ``U(+-sqrt(6/n_in)/omega0)``, biases PyTorch's default ``U(+-1/sqrt(n_in))``
    (applied to networks with one sine activation throughout; a mixed network keeps
    PyTorch's default initialisation -- only loaded weights use it).
    This keeps the pre-activations of every layer of the same order at
    initialisation, which is what lets a sine network train at all.
    """

    def __init__(self, in_features: int, width: int, depth: int, activation="sine",
                 omega0: float = 30.0) -> None:
        super().__init__()
        sizes = [in_features] + [width] * depth + [1]
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        names = layer_activations(activation, depth)
        # one module per distinct name (parameter-free): the state dict keeps its keys
        self.act = _activation(names[0], omega0) if len(set(names)) == 1 else None
        self.acts = nn.ModuleList(_activation(n, omega0) for n in names)
        self.activation = activation
        if set(names) == {"sine"}:
            self._sine_init(omega0)

    @torch.no_grad()
    def _sine_init(self, omega0: float) -> None:
        for i, layer in enumerate(self.linears):
            n_in = layer.weight.shape[1]
            bound = 1.0 / n_in if i == 0 else math.sqrt(6.0 / n_in) / omega0
            layer.weight.uniform_(-bound, bound)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        for layer, act in zip(self.linears[:-1], self.acts):
            z = act(layer(z))
        return self.linears[-1](z).squeeze(-1)
