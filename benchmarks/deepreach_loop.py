"""DeepReach's own rollout loop, re-implemented from its description, to hold reachbench's
per-state verdicts (``--rollout-states``) against, state by state.

What the verification code published with the DeepReach models does (Lin & Bansal; see
/work/shared/reference/deepreach-models.md and deepreach.md section 4), written here from
that description and nothing of reachbench's rollouts:

* the network is asked about the state itself (raw): model input ``(t, (x - mean) / var)``
  with the time-to-go ``t`` first; no recentring, no clamp into the box;
* at every forward-Euler step ``k = 0 .. K - 1`` (``K = T / dt``) the control comes from
  the network's input gradient at time-to-go ``T - k dt``: ``dV/dx = (value_var /
  value_normto) d out / d input / state_var``, then the class's ``optimal_control``
  (avoid: ``omega_max sign(dV/dtheta)``; reach: its negative; ``sign(0) = 0`` as torch's);
* ``x_{k+1} = wrap(x_k + dt f(x_k, u_k))``, headings wrapped to ``[-pi, pi)`` as the class's
  ``equivalent_wrapped_state`` does; no early stop: all ``K`` steps;
* the outcome from ``min_k l(x_k)`` over the path (``k = 0 .. K``): avoid, a violation
  where it is below 0; reach, success where it is at most 0;
* marked: ``V(x_0, T) >= 0`` (avoid: safe), ``V <= 0`` (reach);
* float32 throughout (states, network, gradients), as DeepReach runs.

Classes: ``Dubins3D`` (avoid and reach) and ``MultiVehicleCollision``; neither has a
disturbance. Usage::

    python benchmarks/deepreach_loop.py RUN_DIR STATES.npy [--dt 0.0025] [--out FILE.csv]

prints the counts and writes one row per state (index, value, marked, outcome, min_l).
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

#: DeepReach's value normalisation of the published classes (value_mean, value_var,
#: value_normto) and the frequency of its sine layers.
VALUE_MEAN, VALUE_VAR, VALUE_NORMTO = 0.25, 0.5, 0.02
OMEGA0 = 30.0
DT = 0.0025
#: DeepReach's precision: states, network and gradients in float32.
DTYPE = torch.float32


@dataclass
class DeepReachRun:
    """A DeepReach run folder read for the loop: its network and its class's constants."""

    layers: list[tuple[torch.Tensor, torch.Tensor]]
    activation: str
    dynamics_class: str
    set_mode: str
    diff_model: bool
    state_mean: torch.Tensor
    state_var: torch.Tensor
    velocity: float
    omega_max: float
    radius: float
    tmax: float

    @property
    def state_dim(self) -> int:
        return int(self.state_var.numel())


def load_run(folder) -> DeepReachRun:
    """Read ``orig_opt.pickle`` (plain data only) and ``model_final.pth`` of a run folder."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from neural.io.deepreach.safe_pickle import load_namespace  # reads no code

    folder = Path(folder)
    opts = load_namespace(folder / "orig_opt.pickle")
    state = torch.load(folder / "training" / "checkpoints" / "model_final.pth",
                       map_location="cpu", weights_only=True)
    state = state.get("model", state)
    count = len({k.split(".")[2] for k in state if k.startswith("net.net.")})
    layers = [(state[f"net.net.{i}.0.weight"].to(DTYPE), state[f"net.net.{i}.0.bias"].to(DTYPE))
              for i in range(count)]
    cls = opts["dynamics_class"]
    alpha = float(opts.get("angle_alpha_factor", 1.2))
    if cls == "Dubins3D":
        var = [1.0, 1.0, alpha * math.pi]
        radius = float(opts["goalR"])
    elif cls == "MultiVehicleCollision":
        var = [1.0] * 6 + [alpha * math.pi] * 3
        radius = float(opts.get("collisionR", 0.25))
    else:
        raise ValueError(f"dynamics class {cls!r}: the loop knows Dubins3D and "
                         "MultiVehicleCollision")
    return DeepReachRun(layers, str(opts.get("model", "sine")), cls,
                        str(opts.get("set_mode", "avoid")), bool(opts.get("diff_model", False)),
                        torch.zeros(len(var), dtype=DTYPE),
                        torch.tensor(var, dtype=DTYPE), float(opts.get("velocity", 0.6)),
                        float(opts.get("omega_max", 1.1)), radius, float(opts.get("tMax", 1.0)))


def _act(name: str, z: torch.Tensor) -> torch.Tensor:
    if name == "sine":
        return torch.sin(OMEGA0 * z)
    return {"relu": torch.relu, "tanh": torch.tanh, "sigmoid": torch.sigmoid}[name](z)


def network(run: DeepReachRun, inputs: torch.Tensor) -> torch.Tensor:
    """The MLP's raw output at model inputs ``(N, 1 + n)``."""
    names = run.activation.split(",")
    z = inputs
    for i, (w, b) in enumerate(run.layers):
        z = z @ w.T + b
        if i < len(run.layers) - 1:
            z = _act(names[i % len(names)], z)
    return z[..., 0]


def boundary(run: DeepReachRun, x: torch.Tensor) -> torch.Tensor:
    """``l(x)``: distance to the goal (Dubins3D) or the closest pair (multi-vehicle) - R."""
    if run.dynamics_class == "Dubins3D":
        return torch.linalg.norm(x[..., :2], dim=-1) - run.radius
    pos = [x[..., 2 * i:2 * i + 2] for i in range(3)]
    pairs = [torch.linalg.norm(pos[i] - pos[j], dim=-1) for i, j in ((0, 1), (0, 2), (1, 2))]
    return torch.stack(pairs, -1).min(-1).values - run.radius


def model_input(run: DeepReachRun, t: float, x: torch.Tensor) -> torch.Tensor:
    """``coord_to_input``: ``(t, (x - state_mean) / state_var)``, time-to-go first."""
    return torch.cat([torch.full_like(x[..., :1], t), (x - run.state_mean) / run.state_var], -1)


def value(run: DeepReachRun, t: float, x: torch.Tensor) -> torch.Tensor:
    """``io_to_value``: ``V(x, t)`` alone (no gradient)."""
    with torch.no_grad():
        out = VALUE_VAR / VALUE_NORMTO * network(run, model_input(run, t, x))
        return out + (boundary(run, x) if run.diff_model else VALUE_MEAN)


def value_and_dvds(run: DeepReachRun, t: float, x: torch.Tensor):
    """``V(x, t)`` and ``dV/dx`` by autograd through the model input (``io_to_dv``)."""
    inputs = model_input(run, t, x).requires_grad_(True)
    out = network(run, inputs)
    (grad,) = torch.autograd.grad(out.sum(), inputs)
    scale = VALUE_VAR / VALUE_NORMTO
    dvds = scale * grad[..., 1:] / run.state_var
    value = scale * out.detach()
    if run.diff_model:
        xg = x.clone().requires_grad_(True)
        lx = boundary(run, xg)
        (dl,) = torch.autograd.grad(lx.sum(), xg)
        return value + lx.detach(), dvds + dl
    return value + VALUE_MEAN, dvds


def headings(run: DeepReachRun) -> list[int]:
    return [2] if run.dynamics_class == "Dubins3D" else [6, 7, 8]


def wrapped(run: DeepReachRun, x: torch.Tensor) -> torch.Tensor:
    """``equivalent_wrapped_state``: headings onto ``[-pi, pi)``."""
    x = x.clone()
    for i in headings(run):
        x[..., i] = torch.remainder(x[..., i] + math.pi, 2 * math.pi) - math.pi
    return x


def dsdt(run: DeepReachRun, x: torch.Tensor, dvds: torch.Tensor) -> torch.Tensor:
    """``f(x, u*(x, dV/dx))``: every heading's turn rate is a bang-bang control."""
    sign = 1.0 if run.set_mode == "avoid" else -1.0
    out = torch.zeros_like(x)
    for car, h in enumerate(headings(run)):
        px = 0 if run.dynamics_class == "Dubins3D" else 2 * car
        out[..., px] = run.velocity * torch.cos(x[..., h])
        out[..., px + 1] = run.velocity * torch.sin(x[..., h])
        out[..., h] = sign * run.omega_max * torch.sign(dvds[..., h])
    return out


def rollout(run: DeepReachRun, x0, dt: float = DT, horizon: float | None = None) -> dict:
    """DeepReach's loop from every state of ``x0`` (N, n): marked, outcome, min l, V at T.

    Every state is simulated (the loop rolls out what it is given; ``marked`` says which
    the model marks, as the verification code keeps only those).
    """
    horizon = run.tmax if horizon is None else float(horizon)
    steps = int(round(horizon / dt))
    x = wrapped(run, torch.as_tensor(np.asarray(x0, dtype=float), dtype=DTYPE))
    value0, _ = value_and_dvds(run, horizon, x)
    min_l = boundary(run, x)
    for k in range(steps):
        _, dvds = value_and_dvds(run, horizon - k * dt, x)
        x = wrapped(run, x + dt * dsdt(run, x, dvds))
        min_l = torch.minimum(min_l, boundary(run, x))
    value0, min_l = value0.double().numpy(), min_l.double().numpy()
    if run.set_mode == "avoid":
        marked, bad = value0 >= 0.0, min_l < 0.0
        words = np.where(bad, "violated", "safe")
    else:
        marked, bad = value0 <= 0.0, min_l > 0.0
        words = np.where(bad, "failed", "reached")
    outcome = np.where(marked, words, "not marked")
    return {"value": value0, "marked": marked, "outcome": outcome, "min_l": min_l,
            "steps": steps, "final": x.double().numpy()}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", help="a DeepReach run folder")
    parser.add_argument("states", help="a .npy of N x n states")
    parser.add_argument("--dt", type=float, default=DT)
    parser.add_argument("--out", help="write the per-state outcomes here (.csv)")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    run = load_run(args.run)
    res = rollout(run, np.load(args.states), dt=args.dt)
    marked = int(res["marked"].sum())
    bad = int(np.isin(res["outcome"], ("violated", "failed")).sum())
    print(f"{run.dynamics_class} ({run.set_mode}): {marked} of {len(res['value'])} states "
          f"marked, {bad} of them fail, dt {args.dt:g}, {res['steps']} steps")
    if args.out:
        with open(args.out, "w", encoding="utf-8") as fh:
            fh.write("index,value,marked,outcome,min_l\n")
            for i, (v, m, o, lm) in enumerate(zip(res["value"], res["marked"], res["outcome"],
                                                  res["min_l"])):
                fh.write(f"{i},{v!r},{int(m)},{o},{lm!r}\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
