"""Value forms: how the network's output becomes ``V(x, tau)``.

* ``exact`` (default): ``V = b(x) + tau * scale * NN(x, tau)``. The boundary
  condition ``V(x, 0) = b(x)`` holds by construction, so training needs the PDE
  loss only (Singh, Feng & Bansal 2024).
* ``vanilla`` (the DeepReach paper): ``V = scale * NN(x, tau) + offset``; the
  boundary condition is learned through a loss at ``tau = 0``.
* ``diff`` (DeepReach's ``diff_model``): ``V = b(x) + scale * NN(x, tau)``; loaded
  models only (the network learns the difference to ``b``, without the factor ``tau``).

``b`` is the boundary function of the problem: ``l`` for BRT and BRS, ``max(l, g)``
for the reach-avoid tube. ``tau`` is in the system's time unit (seconds), as in
DeepReach, so ``scale`` has DeepReach's meaning (25 for Air3D).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
from torch import nn

from .model import MLP, layer_activations
from .scaling import InputEncoding

PROBLEMS = ("brt", "brs", "brat")
FORMS = ("exact", "vanilla", "diff")


@dataclass(frozen=True)
class ModelSpec:
    """Everything that determines the function a set of weights computes.

    ``activation`` is one name for every hidden layer or one per hidden layer (a list
    of one repeated name is stored as that name). ``input_mean`` and ``input_scale``,
    when given, replace the domain-derived input encoding by DeepReach's own: every
    axis enters as ``(x - mean) / scale`` (periodic axes wrapped first), time as
    ``tau / time_scale`` -- the normalisation of a DeepReach dynamics class, which
    does not follow the domain. ``input_channels`` (with them), a model card's channel
    list: ``t``, an axis name, ``sin(AXIS)``, ``cos(AXIS)`` or ``0``
    (:func:`reachbench.core.card.parse_channel`); ``None``: ``(t, every axis)``.
    """

    width: int
    depth: int
    activation: Any = "sine"
    omega0: float = 30.0
    form: str = "exact"
    value_scale: float = 25.0
    value_offset: float = 0.25
    periodic_encoding: str = "sincos"
    angle_alpha: float = 1.2
    time_scale: float = 1.0
    input_mean: Any = None
    input_scale: Any = None
    input_channels: Any = None

    def __post_init__(self) -> None:
        names = layer_activations(self.activation, self.depth)
        object.__setattr__(self, "activation", names[0] if len(set(names)) == 1 else names)
        if self.form not in FORMS:
            raise ValueError(f"form={self.form!r}; choose from {FORMS}")
        if (self.input_mean is None) != (self.input_scale is None):
            raise ValueError("input_mean and input_scale come together")
        for name in ("input_mean", "input_scale"):
            value = getattr(self, name)
            if value is not None:
                object.__setattr__(self, name, tuple(float(v) for v in value))
        if self.input_channels is not None:
            if self.input_mean is None:
                raise ValueError("input_channels needs input_mean and input_scale")
            object.__setattr__(self, "input_channels", tuple(map(str, self.input_channels)))

    @classmethod
    def from_config(cls, config, time_scale: float) -> "ModelSpec":
        names = ("width", "depth", "activation", "omega0", "form", "value_scale",
                 "value_offset", "periodic_encoding", "angle_alpha")
        return cls(**{n: getattr(config, n) for n in names}, time_scale=float(time_scale))

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class FixedEncoding(nn.Module):
    """``(tau / time_scale, (wrap(x) - mean) / scale)``: a DeepReach class's normalisation.

    Parameter-free (the constants are buffers that are not saved): the state dict of a
    model holds its network's weights only.
    """

    def __init__(self, periodic, lo, hi, mean, scale, time_scale: float,
                 channels: tuple[tuple[str, int], ...] | None = None) -> None:
        super().__init__()
        self.channels = channels
        if not (len(mean) == len(scale) == len(periodic)):
            raise ValueError(f"input_mean/input_scale have {len(mean)}/{len(scale)} entries, "
                             f"the state {len(periodic)}")
        if any(not v > 0 for v in scale):
            raise ValueError(f"input_scale {tuple(scale)} must be positive")
        self.periodic, self.lo, self.hi = tuple(periodic), tuple(lo), tuple(hi)
        self.time_scale = float(time_scale)
        self.register_buffer("mean", torch.tensor(mean, dtype=torch.float32), persistent=False)
        self.register_buffer("scale", torch.tensor(scale, dtype=torch.float32),
                             persistent=False)

    @classmethod
    def for_system(cls, system, spec: ModelSpec) -> "FixedEncoding":
        dom = system.domain
        periodic = tuple(i in system.periodic_axes for i in range(system.state_dim))
        channels = None
        if spec.input_channels is not None:
            from reachbench.core.card import parse_channel

            channels = tuple(parse_channel(c, tuple(system.axis_names))
                             for c in spec.input_channels)
        return cls(periodic, dom.lo, dom.hi, spec.input_mean, spec.input_scale, spec.time_scale,
                   channels)

    @property
    def n_features(self) -> int:
        return 1 + len(self.periodic) if self.channels is None else len(self.channels)

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        cols = []
        for i, per in enumerate(self.periodic):
            c = x[..., i]
            if per:  # DeepReach wraps headings before the model sees them
                c = self.lo[i] + torch.remainder(c - self.lo[i], self.hi[i] - self.lo[i])
            cols.append(c)
        z = (torch.stack(cols, dim=-1) - self.mean.to(x.dtype)) / self.scale.to(x.dtype)
        t = tau / self.time_scale
        if self.channels is None:
            return torch.cat([t.unsqueeze(-1), z], dim=-1)
        # sin/cos of the raw state (a user's coord_to_input), axes normalised as above
        pick = {"t": lambda i: t, "0": lambda i: torch.zeros_like(t), "x": lambda i: z[..., i],
                "sin": lambda i: torch.sin(x[..., i]), "cos": lambda i: torch.cos(x[..., i])}
        return torch.stack([pick[kind](i) for kind, i in self.channels], dim=-1)


class ValueModel(nn.Module):
    """``V(x, tau)`` of one system and problem, in physical units.

    Parameters
    ----------
    system : AbstractSystem
        The shared problem definition (target, obstacle, domain).
    problem : str
        ``brt``, ``brs`` or ``brat``.
    spec : ModelSpec
        Network, form and input encoding.

    Notes
    -----
    The state dict holds the network's weights only (``net.linears.{i}.weight`` and
    ``.bias``); the spec and the system are stored beside it in ``config.json``.
    """

    def __init__(self, system, problem: str, spec: ModelSpec) -> None:
        super().__init__()
        if problem not in PROBLEMS:
            raise ValueError(f"problem={problem!r}; choose from {PROBLEMS}")
        self.system = system
        self.problem = problem
        self.spec = spec
        if spec.input_mean is not None:
            self.encoding = FixedEncoding.for_system(system, spec)
        else:
            self.encoding = InputEncoding.for_system(system, spec.time_scale,
                                                     spec.periodic_encoding, spec.angle_alpha)
        self.net = MLP(self.encoding.n_features, spec.width, spec.depth, spec.activation,
                       spec.omega0)

    @property
    def state_dim(self) -> int:
        return self.system.state_dim

    def boundary(self, x: torch.Tensor) -> torch.Tensor:
        """``b(x)`` for states (N, n)."""
        b = self.system.boundary_value(tuple(x.unbind(-1)), self.problem, torch)
        return torch.as_tensor(b, dtype=x.dtype, device=x.device).expand(x.shape[:-1])

    def head(self, x: torch.Tensor, tau: torch.Tensor, out: torch.Tensor) -> torch.Tensor:
        """V from the network's output ``out`` (N,) at states (N, n) and times (N,)."""
        spec = self.spec
        if spec.form == "exact":
            return self.boundary(x) + tau * spec.value_scale * out
        if spec.form == "diff":
            return self.boundary(x) + spec.value_scale * out
        return spec.value_scale * out + spec.value_offset

    def forward(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """V at states (N, n) and times-to-go (N,)."""
        return self.head(x, tau, self.net(self.encoding(x, tau)))


def value_and_derivatives(model: ValueModel, x: torch.Tensor, tau: torch.Tensor,
                          create_graph: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``V``, ``dV/dtau`` (N,) and ``grad_x V`` (N, n) by one reverse pass.

    ``x`` and ``tau`` must not require gradients themselves; fresh leaves are made
    here. ``create_graph=True`` keeps the graph for training (the loss depends on the
    derivatives); inference passes ``False``.
    """
    x = x.detach().requires_grad_(True)
    tau = tau.detach().requires_grad_(True)
    v = model(x, tau)
    dx, dt = torch.autograd.grad(v.sum(), (x, tau), create_graph=create_graph)
    return v, dt, dx
