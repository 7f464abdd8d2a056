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

The peer verifier of the rollout suite (benchmarks/test_peer_verifier.py) is
:func:`time_rollout`: the same loop, timed as the published code runs it.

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


def value_and_dvds(run: DeepReachRun, t: float, x: torch.Tensor, create_graph: bool = False):
    """``V(x, t)`` and ``dV/dx`` by autograd through the model input (``io_to_dv``).

    ``create_graph=True`` keeps the graph of the gradient, as the published
    ``diff_operators.jacobian`` does at every step (the same numbers; what it costs is
    what :func:`time_rollout` measures).
    """
    inputs = model_input(run, t, x).requires_grad_(True)
    out = network(run, inputs)
    (grad,) = torch.autograd.grad(out.sum(), inputs, create_graph=create_graph)
    grad = grad.detach()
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


def _loop(run: DeepReachRun, x0, dt: float, horizon: float, create_graph: bool = False):
    """``(V(x_0, T), min_k l(x_k), x_K)`` of one batch, all ``K = T / dt`` steps, float32."""
    steps = int(round(horizon / dt))
    x = wrapped(run, torch.as_tensor(np.asarray(x0, dtype=float), dtype=DTYPE))
    value0, _ = value_and_dvds(run, horizon, x, create_graph)
    min_l = boundary(run, x)
    for k in range(steps):
        _, dvds = value_and_dvds(run, horizon - k * dt, x, create_graph)
        x = wrapped(run, x + dt * dsdt(run, x, dvds))
        min_l = torch.minimum(min_l, boundary(run, x))
    return value0.detach(), min_l, x


def rollout(run: DeepReachRun, x0, dt: float = DT, horizon: float | None = None,
            batch: int | None = None, create_graph: bool = False) -> dict:
    """DeepReach's loop from every state of ``x0`` (N, n): marked, outcome, min l, V at T.

    Every state is simulated (the loop rolls out what it is given; ``marked`` says which
    the model marks, as the verification code keeps only those). ``batch`` states are
    rolled out together (``None``: all at once, as the published code rolls out a whole
    scenario batch); a state's outcome does not depend on it, nor on ``create_graph``.
    """
    horizon = run.tmax if horizon is None else float(horizon)
    steps = int(round(horizon / dt))
    x0 = np.asarray(x0, dtype=float)
    size = len(x0) if batch is None else int(batch)
    parts = [_loop(run, x0[s:s + size], dt, horizon, create_graph)
             for s in range(0, len(x0), max(size, 1))]
    value0, min_l, x = (torch.cat(p) for p in zip(*parts))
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


def time_rollout(run: DeepReachRun, x0, dt: float = DT, horizon: float | None = None,
                 batch: int | None = None, threads: int = 1, create_graph: bool = True) -> dict:
    """Time :func:`rollout` as the peer verifier: process CPU and wall seconds, state-steps.

    The published loop's costs: autograd through the network at every Euler step with the
    graph kept (``create_graph=True``, its ``diff_operators.jacobian``), every state to the
    end, the whole batch at once (``batch=None``), float32, ``threads`` torch threads.

    Returns
    -------
    dict
        ``cpu_s``, ``wall_s``, ``state_steps`` (N K), ``steps`` (K) and ``result`` (what
        :func:`rollout` returns).
    """
    import time

    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        c0, t0 = time.process_time(), time.perf_counter()
        res = rollout(run, x0, dt=dt, horizon=horizon, batch=batch, create_graph=create_graph)
        cpu, wall = time.process_time() - c0, time.perf_counter() - t0
    finally:
        torch.set_num_threads(before)
    return {"cpu_s": cpu, "wall_s": wall, "state_steps": int(len(res["value"]) * res["steps"]),
            "steps": res["steps"], "result": res}


def synthetic_run_folder(root, width: int = 512, hidden: int = 4, seed: int = 0) -> Path:
    """A Dubins3D avoid run folder with a sine network of ``hidden`` layers ``width`` wide
    (``hidden = 4``: three ``width x width`` matmuls, as the published models), for when
    the published folders are absent: what a rollout step costs does not depend on the
    weights, and both verifiers read the same folder. SIREN-style initial weights."""
    import argparse as _argparse
    import pickle

    root = Path(root)
    opts = {"dynamics_class": "Dubins3D", "goalR": 0.25, "velocity": 0.6, "omega_max": 1.1,
            "set_mode": "avoid", "angle_alpha_factor": 1.2, "diff_model": False,
            "model": "sine", "model_mode": "mlp", "num_hl": hidden - 1, "num_nl": width,
            "tMin": 0.0, "tMax": 1.0, "minWith": "target", "numpoints": 1000, "seed": seed,
            "experiment_name": "synthetic"}
    gen = torch.Generator().manual_seed(seed)
    sizes, state = [4] + [width] * hidden + [1], {}
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:])):
        bound = 1.0 / n_in if i == 0 else math.sqrt(6.0 / n_in) / OMEGA0
        state[f"net.net.{i}.0.weight"] = (torch.rand(n_out, n_in, generator=gen) * 2 - 1) * bound
        state[f"net.net.{i}.0.bias"] = (torch.rand(n_out, generator=gen) * 2 - 1) / math.sqrt(n_in)
    (root / "training" / "checkpoints").mkdir(parents=True, exist_ok=True)
    (root / "orig_opt.pickle").write_bytes(pickle.dumps(_argparse.Namespace(**opts)))
    torch.save(state, root / "training" / "checkpoints" / "model_final.pth")
    return root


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
