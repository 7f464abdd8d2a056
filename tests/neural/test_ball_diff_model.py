"""A 6-D system with a disc control set and a diff model with an extra input channel
(issue 24, must-show), end to end on a small network: through a model card and
through the user's DeepReach dynamics class (``--dynamics``).

The system is the planar ``Rocket`` of :mod:`ball_systems` (thrust in a disc of radius
250, a gust on ``vx``; reach). The network (2 hidden layers of 16, sine) reads
``t, x, y, vx, vy, sin(theta), cos(theta), omega``: one channel more than the state.
Its output layer is small, so that ``V = l + scale * out`` stays near ``l``.
"""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from ball_systems import write_source
from deepreach_checkout import sine_by_hand, state_dict, write_checkout, write_run
from reachbench.cli import main

CHANNELS = ["t", "x", "y", "vx", "vy", "sin(theta)", "cos(theta)", "omega"]
MEAN = [0.0, 100.0, 0.0, 0.0, 0.0, 0.0]
VAR = [150.0, 100.0, 200.0, 200.0, math.pi, 10.0]  # the domain's centre and half-widths
SD = state_dict(width=16, num_hl=1, n_in=len(CHANNELS), seed=7, output_scale=0.01)
FAST = ["--solvers", "neural", "--reference", "none", "--times", "2",
        "--rollout-samples", "8", "--rollout-rounds", "0", "--rollout-dt", "0.05",
]

CARD = f"""system = "ball_systems.py:Rocket"
weights = "w.pth"
problem = "brt"

[network]
depth = 2
width = 16
activation = "sine"
input = {json.dumps(CHANNELS)}

[normalisation]
state_mean = {MEAN}
state_var = {VAR}
value_mean = 0.0
value_var = 0.5
value_normto = 0.02
form = "diff"
tmin = 0.0
tmax = 1.0
"""


def _states(n=64, seed=0):
    lo = np.array([-150, 0, -200, -200, -math.pi, -10.0])
    hi = np.array([150, 200, 200, 200, math.pi, 10.0])
    return lo + (hi - lo) * np.random.default_rng(seed).random((n, 6))


def _target(x):
    return np.maximum(np.abs(x[:, 0]) - 20.0, x[:, 1] - 20.0)


def _by_hand(x, t):
    """``scale * out``: the network on the card's channels, in numpy (float64)."""
    z = (x - np.array(MEAN)) / np.array(VAR)
    h = np.stack([t, z[:, 0], z[:, 1], z[:, 2], z[:, 3], np.sin(x[:, 4]), np.cos(x[:, 4]),
                  z[:, 5]], 1)
    return sine_by_hand(SD, h) * 0.5 / 0.02


def _ran(folder: Path) -> pd.DataFrame:
    """The run's neural metrics; it read 8 channels in the diff form and rolled out 8 states."""
    frame = pd.read_csv(folder / "metrics.csv")
    assert set(frame["solver"]) == {"neural"}
    value = dict(zip(frame["metric"], frame["value"]))
    assert value["rollout_marked_reach"] == 8 and value["nonfinite_values"] == 0
    return frame


def test_through_a_card(tmp_path):
    from neural.io.card import model_from_card
    from reachbench.core.card import read_card
    from reachbench.core.systems import Ball, make_system

    write_source(tmp_path)
    torch.save(SD, tmp_path / "w.pth")
    (tmp_path / "card.toml").write_text(CARD)
    card = read_card(tmp_path / "card.toml")
    system = make_system(card.system)
    assert system.state_dim == 6 and isinstance(system.control_set, Ball)
    model = model_from_card(card, system)
    # the network was read as the card says: 8 input channels (sin and cos of theta), the
    # diff form V = l(x) + scale * out, per-axis normalisation
    assert SD["net.net.0.0.weight"].shape[1] == len(CHANNELS) == system.state_dim + 2
    x, t = _states(), np.random.default_rng(1).random(64)
    with torch.no_grad():
        v = model(torch.tensor(x, dtype=torch.float32),
                  torch.tensor(t, dtype=torch.float32)).double().numpy()
    residual = _by_hand(x, t)
    assert np.abs(residual).max() > 1e-2  # the network counts, beside l
    # float32 on values of l up to ~180: a few ulps of |l|
    np.testing.assert_allclose(v - _target(x), residual, rtol=0, atol=1e-6 * (1 + np.abs(_target(x)).max()))
    out = tmp_path / "out"
    code = main(["run", f"{tmp_path / 'ball_systems.py'}:Rocket", "--card",
                 str(tmp_path / "card.toml"), "--out", str(out), "--results",
                 str(tmp_path / "results"), *FAST])
    assert code == 0
    frame = _ran(out)
    assert set(frame["system"]) == {"rocket"}
    spec = json.loads(frame["parameters"].iloc[0])["spec"]
    assert spec["input_channels"] == CHANNELS and spec["form"] == "diff"


# -- through the user's DeepReach class ------------------------------------------------------
ROCKET = f'''

class Rocket6D(Dynamics):
    """The planar rocket of ball_systems.py in DeepReach's interface: thrust in a disc."""

    def __init__(self, thrust, gust, arm, gravity, set_mode, diff_model=False):
        self.thrust, self.gust, self.arm, self.gravity = thrust, gust, arm, gravity
        super().__init__(loss_type="brt_hjivi", set_mode=set_mode, state_dim=6, input_dim=8,
                         control_dim=2, disturbance_dim=1, state_mean={MEAN},
                         state_var={VAR}, value_mean=0.0, value_var=0.5, value_normto=0.02,
                         diff_model=diff_model)

    def state_test_range(self):
        return [[-150, 150], [0, 200], [-200, 200], [-200, 200], [-math.pi, math.pi], [-10, 10]]

    def equivalent_wrapped_state(self, state):
        wrapped = torch.clone(state)
        wrapped[..., 4] = (wrapped[..., 4] + math.pi) % (2 * math.pi) - math.pi
        return wrapped

    # the network reads t, x, y, vx, vy, sin(theta), cos(theta), omega: one channel more
    def coord_to_input(self, coord):
        base = super().coord_to_input(coord)
        theta = coord[..., 5:6]
        return torch.cat([base[..., :5], torch.sin(theta), torch.cos(theta), base[..., 6:]], -1)

    def input_to_coord(self, input):
        theta = torch.atan2(input[..., 5:6], input[..., 6:7])
        coord = super().input_to_coord(torch.cat([input[..., :5], theta, input[..., 7:]], -1))
        return torch.cat([coord[..., :5], theta, coord[..., 6:]], -1)

    def io_to_dv(self, input, output):
        dodi = diff_operators.jacobian(output.unsqueeze(dim=-1), input)[0].squeeze(dim=-2)
        scale, var = self.value_var / self.value_normto, self.state_var.to(input)
        sin, cos = input[..., 5], input[..., 6]
        dvds = torch.stack([dodi[..., 1] / var[0], dodi[..., 2] / var[1], dodi[..., 3] / var[2],
                            dodi[..., 4] / var[3], dodi[..., 5] * cos - dodi[..., 6] * sin,
                            dodi[..., 7] / var[5]], -1) * scale
        if self.diff_model:
            state = self.input_to_coord(input)[..., 1:]
            dvds = dvds + torch.autograd.grad(self.boundary_fn(state).sum(), state,
                                              create_graph=True)[0]
        return torch.cat(((scale * dodi[..., 0]).unsqueeze(dim=-1), dvds), dim=-1)

    def dsdt(self, state, control, disturbance):
        c, s = torch.cos(state[..., 4]), torch.sin(state[..., 4])
        u, v = control[..., 0], control[..., 1]
        return torch.stack([state[..., 2], state[..., 3], c * u - s * v + disturbance[..., 0],
                            s * u + c * v - self.gravity, state[..., 5], self.arm * v], -1)

    def boundary_fn(self, state):
        return torch.maximum(torch.abs(state[..., 0]) - 20.0, state[..., 1] - 20.0)

    def hamiltonian(self, state, dvds):
        raise NotImplementedError

    def _switching(self, state, dvds):
        c, s = torch.cos(state[..., 4]), torch.sin(state[..., 4])
        return torch.stack([c * dvds[..., 2] + s * dvds[..., 3],
                            -s * dvds[..., 2] + c * dvds[..., 3] + self.arm * dvds[..., 5]], -1)

    def optimal_control(self, state, dvds):
        sign = 1.0 if self.set_mode == "avoid" else -1.0
        sw = self._switching(state, dvds)
        return sign * self.thrust * sw / sw.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    def optimal_disturbance(self, state, dvds):
        sign = -1.0 if self.set_mode == "avoid" else 1.0
        return (sign * self.gust * torch.sign(dvds[..., 2]))[..., None]
'''
OPTIONS = {"dynamics_class": "Rocket6D", "thrust": 250.0, "gust": 5.0, "arm": 0.3,
           "gravity": 9.81, "set_mode": "reach", "diff_model": True, "num_hl": 1, "num_nl": 16}


def test_through_the_users_dynamics_class(tmp_path):
    from neural.io.card import model_from_card
    from neural.io.deepreach.adapter_model import build_class_model, read_user_run
    from reachbench.core.card import read_card
    from reachbench.core.systems import Ball, Box

    checkout = write_checkout(tmp_path / "deepreach", ROCKET)
    run = write_run(tmp_path / "run", OPTIONS, SD)
    user = read_user_run(run, str(checkout))
    system = user.system
    # the disc is found from the class's optimal inputs; the gust stays a box
    disc = system.control_set
    assert isinstance(disc, Ball) and disc.radius == pytest.approx(250.0, rel=1e-12)
    assert disc.centre == pytest.approx((0.0, 0.0), abs=1e-12)
    assert system.control_box == disc.box
    assert system.disturbance_set == Box((-5.0,), (5.0,))
    assert system.periodic_axes == (4,) and system.mode == "reach"
    # the class's network is the card's network, value and gradient
    write_source(tmp_path)
    torch.save(SD, tmp_path / "w.pth")
    (tmp_path / "card.toml").write_text(CARD)
    card = read_card(tmp_path / "card.toml")
    from reachbench.core.systems import make_system

    by_card = model_from_card(card, make_system(card.system))
    by_class = build_class_model(user)
    x = torch.tensor(_states(32, seed=3), dtype=torch.float32)
    t = torch.rand(32, generator=torch.Generator().manual_seed(0))
    xg, tg = x.clone().requires_grad_(True), t.clone().requires_grad_(True)
    v_card = by_card(xg, tg)
    g_card, dt_card = torch.autograd.grad(v_card.sum(), (xg, tg))
    v_class, dt_class, g_class = by_class.derivatives(x, t)
    torch.testing.assert_close(v_class.float(), v_card.detach().float(), rtol=0, atol=1e-3)
    torch.testing.assert_close(dt_class.float(), dt_card.float(), rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(g_class.float(), g_card.float(), rtol=1e-4, atol=1e-4)
    out = tmp_path / "out"
    code = main(["verify", str(run), "--dynamics", str(checkout), "--out", str(out),
                 "--results", str(tmp_path / "results"), *FAST])
    assert code == 0
    frame = _ran(out)
    assert set(frame["system"]) == {"Rocket6D"}


def test_check_system_holds_the_adapted_disc_player(tmp_path, capsys):
    """Every contract and class check passes on the disc (inputs drawn from the ball); read
    as its hull box, the box's corners would beat the disc's optimum."""
    checkout = write_checkout(tmp_path / "deepreach", ROCKET)
    run = write_run(tmp_path / "run", OPTIONS, SD)
    code = main(["check-system", str(run), "--dynamics", str(checkout)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "FAIL" not in out


def test_a_ball_is_found_only_on_a_sphere_off_the_corners():
    from neural.io.deepreach.adapter import _ball_of

    gen = torch.Generator().manual_seed(0)
    s = torch.randn(500, 2, generator=gen, dtype=torch.float64)
    disc = s / s.norm(dim=1, keepdim=True)
    found = _ball_of(torch.tensor([1.0, -2.0]) + 3 * disc, torch.tensor([1.0, -2.0]) - 3 * disc)
    assert found.centre == pytest.approx((1.0, -2.0)) and found.radius == pytest.approx(3.0)
    corners = torch.sign(s)  # bang-bang in a square: equally far from the centre, not a disc
    assert _ball_of(corners, -corners) is None
    assert _ball_of(disc * (1 + s[:, :1].abs()), -disc * (1 + s[:, :1].abs())) is None  # radii vary
    assert _ball_of(disc + s, -disc + s) is None  # the centre moves with the state
    assert _ball_of(disc[:, :1].sign(), -disc[:, :1].sign()) is None  # one input: a box
