"""A DeepReach-style checkout written for the tests: our own code to DeepReach's public interface.

``write_checkout(root)`` lays out ``utils/diff_operators.py`` and ``dynamics/dynamics.py``
with a ``Dynamics`` base (the normalisation methods: ``coord_to_input``,
``input_to_coord``, ``io_to_value``, ``io_to_dv``) and ``MyDubins3D``, a Dubins car under
a name reachbench does not ship, whose ``hamiltonian`` raises ``NotImplementedError`` like
the published classes. ``extra`` appends more classes (subclasses of ``MyDubins3D``) to the
module. Imported by the tests with ``from deepreach_checkout import ...`` (same folder).
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import torch

DIFF_OPERATORS = '''
import torch


def jacobian(y, x):
    """dy/dx for y (N, k) and x (N, d): (N, k, d), and a status flag."""
    jac = torch.zeros(*y.shape, x.shape[-1], dtype=y.dtype, device=y.device)
    for i in range(y.shape[-1]):
        jac[..., i, :] = torch.autograd.grad(y[..., i], x, torch.ones_like(y[..., i]),
                                             create_graph=True)[0]
    return jac, 0
'''

DYNAMICS = '''
import math
from abc import ABC, abstractmethod

import torch

from utils import diff_operators

LOADED_UTILS = diff_operators  # the tests check which utils this module saw


class Dynamics(ABC):
    def __init__(self, loss_type, set_mode, state_dim, input_dim, control_dim,
                 disturbance_dim, state_mean, state_var, value_mean, value_var, value_normto,
                 diff_model):
        self.loss_type, self.set_mode = loss_type, set_mode
        self.state_dim, self.input_dim = state_dim, input_dim
        self.control_dim, self.disturbance_dim = control_dim, disturbance_dim
        self.state_mean = torch.tensor(state_mean)
        self.state_var = torch.tensor(state_var)
        self.value_mean, self.value_var, self.value_normto = value_mean, value_var, value_normto
        self.diff_model = diff_model

    def input_to_coord(self, input):
        coord = input.clone()
        coord[..., 1:] = input[..., 1:] * self.state_var.to(input) + self.state_mean.to(input)
        return coord

    def coord_to_input(self, coord):
        input = coord.clone()
        input[..., 1:] = (coord[..., 1:] - self.state_mean.to(coord)) / self.state_var.to(coord)
        return input

    def io_to_value(self, input, output):
        if self.diff_model:
            l = self.boundary_fn(self.input_to_coord(input)[..., 1:])
            return output * self.value_var / self.value_normto + l
        return output * self.value_var / self.value_normto + self.value_mean

    def io_to_dv(self, input, output):
        dodi = diff_operators.jacobian(output.unsqueeze(dim=-1), input)[0].squeeze(dim=-2)
        scale = self.value_var / self.value_normto
        dvdt = scale * dodi[..., 0]
        dvds = scale * dodi[..., 1:self.state_dim + 1] / self.state_var.to(input)
        if self.diff_model:
            state = self.input_to_coord(input)[..., 1:]
            dvds = dvds + torch.autograd.grad(self.boundary_fn(state).sum(), state,
                                              create_graph=True)[0][..., :self.state_dim]
        return torch.cat((dvdt.unsqueeze(dim=-1), dvds[..., :self.state_dim]), dim=-1)

    @abstractmethod
    def state_test_range(self): ...

    @abstractmethod
    def equivalent_wrapped_state(self, state): ...

    @abstractmethod
    def dsdt(self, state, control, disturbance): ...

    @abstractmethod
    def boundary_fn(self, state): ...

    @abstractmethod
    def hamiltonian(self, state, dvds): ...

    @abstractmethod
    def optimal_control(self, state, dvds): ...

    @abstractmethod
    def optimal_disturbance(self, state, dvds): ...


class MyDubins3D(Dynamics):
    def __init__(self, goalR, velocity, omega_max, angle_alpha_factor, set_mode, freeze_model,
                 diff_model=False):
        self.goalR, self.velocity, self.omega_max = goalR, velocity, omega_max
        self.freeze_model = freeze_model
        super().__init__(loss_type="brt_hjivi", set_mode=set_mode, state_dim=3, input_dim=4,
                         control_dim=1, disturbance_dim=0, state_mean=[0, 0, 0],
                         state_var=[1, 1, angle_alpha_factor * math.pi], value_mean=0.25,
                         value_var=0.5, value_normto=0.02, diff_model=diff_model)

    def state_test_range(self):
        return [[-1, 1], [-1, 1], [-math.pi, math.pi]]

    def equivalent_wrapped_state(self, state):
        wrapped = torch.clone(state)
        wrapped[..., 2] = (wrapped[..., 2] + math.pi) % (2 * math.pi) - math.pi
        return wrapped

    def dsdt(self, state, control, disturbance):
        dsdt = torch.zeros_like(state)
        dsdt[..., 0] = self.velocity * torch.cos(state[..., 2])
        dsdt[..., 1] = self.velocity * torch.sin(state[..., 2])
        dsdt[..., 2] = control[..., 0]
        return dsdt

    def boundary_fn(self, state):
        return torch.norm(state[..., :2], dim=-1) - self.goalR

    def hamiltonian(self, state, dvds):
        raise NotImplementedError

    def optimal_control(self, state, dvds):
        sign = 1 if self.set_mode == "avoid" else -1
        return (sign * self.omega_max * torch.sign(dvds[..., 2]))[..., None]

    def optimal_disturbance(self, state, dvds):
        return 0
'''

#: The options of a run of MyDubins3D (those of the published dubins3d folder).
OPTIONS = {"dynamics_class": "MyDubins3D", "goalR": 0.25, "velocity": 0.6, "omega_max": 1.1,
           "angle_alpha_factor": 1.2, "set_mode": "avoid", "diff_model": True,
           "freeze_model": False, "model": "sine", "model_mode": "mlp", "num_hl": 1,
           "num_nl": 16, "tMin": 0.0, "tMax": 1.0, "minWith": "target", "numpoints": 1000,
           "seed": 0, "experiment_name": "tiny"}


def write_checkout(root: Path, extra: str = "") -> Path:
    """A DeepReach checkout at ``root`` (``utils/``, ``dynamics/dynamics.py``); returns root."""
    (root / "utils").mkdir(parents=True)
    (root / "utils" / "__init__.py").write_text("")
    (root / "utils" / "diff_operators.py").write_text(DIFF_OPERATORS)
    (root / "dynamics").mkdir()
    (root / "dynamics" / "__init__.py").write_text("")
    (root / "dynamics" / "dynamics.py").write_text(DYNAMICS + extra)
    return root


def state_dict(width=16, num_hl=1, n_in=4, seed=0, output_scale=1.0):
    """A random SingleBVPNet state dict (``net.net.{i}.0``), its output layer scaled."""
    gen = torch.Generator().manual_seed(seed)
    sizes = [n_in] + [width] * (num_hl + 1) + [1]
    sd = {}
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        sd[f"net.net.{i}.0.weight"] = (torch.rand(b, a, generator=gen) - 0.5) * 2 / a
        sd[f"net.net.{i}.0.bias"] = (torch.rand(b, generator=gen) - 0.5) * 0.2
    last = len(sizes) - 2
    sd[f"net.net.{last}.0.weight"] *= output_scale
    sd[f"net.net.{last}.0.bias"] *= output_scale
    return sd


def sine_by_hand(state, h):
    """A SingleBVPNet state dict's output at inputs ``h`` (N, k) in numpy float64: the
    layers ``net.net.{i}.0``, ``sin(30 z)`` between them; returns (N,)."""
    import numpy as np

    n = len(state) // 2
    for i in range(n):
        w, b = (state[f"net.net.{i}.0.{k}"].double().numpy() for k in ("weight", "bias"))
        h = h @ w.T + b
        if i < n - 1:
            h = np.sin(30.0 * h)
    return h[:, 0]


def write_run(root: Path, options=None, sd=None) -> Path:
    """A run folder: ``orig_opt.pickle`` (a plain Namespace) and ``model_final.pth``."""
    (root / "training" / "checkpoints").mkdir(parents=True)
    opts = dict(OPTIONS, **(options or {}))
    (root / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(**opts)))
    torch.save(state_dict() if sd is None else sd,
               root / "training" / "checkpoints" / "model_final.pth")
    return root
