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
from deepreach_checkout import state_dict, write_checkout, write_run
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
    n = len(SD) // 2
    for i in range(n):
        w, b = (SD[f"net.net.{i}.0.{k}"].double().numpy() for k in ("weight", "bias"))
        h = h @ w.T + b
        if i < n - 1:
            h = np.sin(30.0 * h)
    return h[:, 0] * 0.5 / 0.02


def _ran(folder: Path) -> pd.DataFrame:
    """The run's neural metrics; it read 8 channels in the diff form and rolled out 8 states."""
    frame = pd.read_csv(folder / "metrics.csv")
    assert set(frame["solver"]) == {"neural"} and set(frame["system"]) == {"rocket"}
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
    spec = json.loads(_ran(out)["parameters"].iloc[0])["spec"]
    assert spec["input_channels"] == CHANNELS and spec["form"] == "diff"
