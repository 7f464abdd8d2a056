"""A user's reach-avoid DeepReach class (``loss_type = 'brat_hjivi'``) verified as a BRAT.

The checkout is ``deepreach_checkout.py``'s (our own code to DeepReach's public interface)
with ``MyReachAvoid``: the Dubins car of ``MyDubins3D`` reaching the goal disc while
avoiding a disc obstacle, written the way DeepReach writes reach-avoid classes
(``reach_fn``, ``avoid_fn``, ``boundary_fn = max(reach_fn, -avoid_fn)``, ``set_mode
'reach'``). Its grid reference must be reachbench's own BRAT of the same game (the built-in
Dubins car with that obstacle), and inconsistent classes are refused in one line.
"""

import argparse
import json
import math
import pickle
from dataclasses import dataclass

import numpy as np
import pandas as pd
import pytest

from deepreach_checkout import OPTIONS, state_dict, write_checkout, write_run
from reachbench.cli import main

SMALL = state_dict(output_scale=0.01)  # V = b + 25 out stays close to b: the check passes
FAST = ["--grid", "11", "--times", "2", "--accuracy", "low", "--rollout-samples", "20",
        "--rollout-rounds", "0", "--reference-check", "off", "--rollout-dt", "0.05"]
REACH = {"set_mode": "reach", "dynamics_class": "MyReachAvoid"}
OBSTACLE = (0.5, 0.0, 0.2)  # centre x, y and radius of the test class's obstacle disc

EXTRA = '''

class MyReachAvoid(MyDubins3D):
    """Reach the goal disc at the origin, avoiding the disc of radius 0.2 at (0.5, 0)."""

    LOSS = "brat_hjivi"

    def __init__(self, goalR, velocity, omega_max, angle_alpha_factor, set_mode, freeze_model,
                 diff_model=False):
        super().__init__(goalR, velocity, omega_max, angle_alpha_factor, set_mode,
                         freeze_model, diff_model)
        self.loss_type = self.LOSS

    def reach_fn(self, state):
        return torch.norm(state[..., :2], dim=-1) - self.goalR

    def avoid_fn(self, state):
        centre = torch.tensor([0.5, 0.0], dtype=state.dtype)
        return torch.norm(state[..., :2] - centre, dim=-1) - 0.2

    def boundary_fn(self, state):
        return torch.maximum(self.reach_fn(state), -self.avoid_fn(state))


class SignSlip(MyReachAvoid):
    def boundary_fn(self, state):  # avoid_fn without its minus: the goal region counts as blocked
        return torch.maximum(self.reach_fn(state), self.avoid_fn(state))


class Maximises(MyReachAvoid):
    def optimal_control(self, state, dvds):  # the avoid sign in a reach-avoid class
        return (self.omega_max * torch.sign(dvds[..., 2]))[..., None]


class NoAvoid(MyReachAvoid):
    avoid_fn = None


class AvoidRaises(MyReachAvoid):
    def avoid_fn(self, state):
        raise KeyError("obstacles")


class OtherBrat(MyReachAvoid):
    LOSS = "brat_ci_hjivi"


class AvoidOnly(MyReachAvoid):
    """DeepReach's avoid_only variant: reach_fn and avoid_fn, but the BRT loss."""

    LOSS = "brt_hjivi"
'''


@pytest.fixture
def checkout(tmp_path):
    return write_checkout(tmp_path / "deepreach", EXTRA)


def _run(tmp_path, name="run", **options):
    return write_run(tmp_path / name, dict(REACH, **options), SMALL)


def _refused(capsys, code, *needles):
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)


def _builtin_reach_avoid():
    """reachbench's own BRAT of the same game: the built-in car with the obstacle disc."""
    from reachbench.core.systems.dubins3d import Dubins3D

    @dataclass(frozen=True)
    class DubinsObstacle(Dubins3D):
        name = "dubins3d-obstacle"

        def obstacle(self, x, xp):
            cx, cy, r = OBSTACLE
            return r - xp.sqrt((x[0] - cx) ** 2 + (x[1] - cy) ** 2)

    return DubinsObstacle(set_mode="reach")


def test_a_reach_avoid_class_is_a_brat_with_reach_fn_and_minus_avoid_fn(checkout, tmp_path):
    from neural.io.deepreach.adapter_model import read_user_run

    run = read_user_run(_run(tmp_path), str(checkout))
    s = run.system
    assert (s.mode, s.has_obstacle, s.default_problem, run.problem()) == ("reach", True, "brat",
                                                                         "brat")
    x = (np.array([0.3, 0.5, -0.8]), np.array([0.1, 0.05, 0.9]), np.array([0.5, -2.0, 1.0]))
    np.testing.assert_allclose(s.target(x, np), np.hypot(x[0], x[1]) - 0.25)
    np.testing.assert_allclose(s.obstacle(x, np), 0.2 - np.hypot(x[0] - 0.5, x[1]))
    np.testing.assert_allclose(s.boundary_value(x, "brat", np),
                               np.maximum(np.hypot(x[0], x[1]) - 0.25,
                                          0.2 - np.hypot(x[0] - 0.5, x[1])))
    p = (np.array([1.0, -2.0, 0.3]), np.array([0.5, 0.5, 0.1]), np.array([-0.3, 0.7, 0.2]))
    np.testing.assert_allclose(s.optimal_control(x, p, np)[0], -1.1 * np.sign(p[2]))  # minimises
    assert "obstacle -avoid_fn" in run.summary()["problem"]
    # the avoid_only variant (BRT loss) is a BRT of its boundary_fn, as DeepReach trains it
    plain = read_user_run(_run(tmp_path, "avoid-only", dynamics_class="AvoidOnly"),
                          str(checkout)).system
    assert not plain.has_obstacle and plain.default_problem == "brt"
    np.testing.assert_allclose(plain.target(x, np), s.boundary_value(x, "brat", np))


def test_the_grid_reference_is_reachbench_s_own_brat_of_the_same_game(checkout, tmp_path):
    from gridsolver.settings import SolverSettings
    from gridsolver.solver import solve
    from neural.io.deepreach.adapter import adapted_system
    from reachbench.core.grid import Grid

    args = {k: OPTIONS[k] for k in ("goalR", "velocity", "omega_max", "angle_alpha_factor",
                                    "freeze_model", "diff_model")}
    mine = adapted_system(str(checkout), "MyReachAvoid", dict(args, set_mode="reach"), 1.0,
                          dissipation_factor=1.0)  # the built-in's bounds: |f| at u*
    builtin = _builtin_reach_avoid()
    settings = SolverSettings(scheme="eno2", rk_order=2, threads=1)
    grid = Grid.for_system(builtin, 15)
    a = solve(builtin, grid, [0.0, 0.5], settings).values[-1]
    b = solve(mine, grid, [0.0, 0.5], settings).values[-1]
    np.testing.assert_allclose(b, a, rtol=0, atol=1e-9)
    without = solve(mine, grid, [0.0, 0.5], settings, problem="brt").values[-1]
    assert np.abs(without - a).max() > 0.05  # the obstacle matters in this game


def test_verify_a_reach_avoid_class_end_to_end(checkout, tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["verify", str(_run(tmp_path)), "--dynamics", str(checkout), "--out", str(out),
                 "--results", str(tmp_path / "results"), *FAST])
    assert code == 0, capsys.readouterr().err
    metrics = pd.read_csv(out / "metrics.csv")
    mse = metrics[(metrics.solver == "neural") & (metrics.metric == "mse")].value
    assert len(mse) == 2 and all(math.isfinite(v) for v in mse)
    marked = metrics[metrics.metric == "rollout_marked_reach"]
    assert set(marked.solver) == {"grid", "neural"} and (marked.value > 0).all()
    assert "rollout_violations" not in set(metrics.metric)  # reach wording, not avoid
    manifest = json.loads((out / "manifest.json").read_text())
    assert "brat" in json.dumps(manifest).lower()
    assert "obstacle -avoid_fn" in (out / "manifest.json").read_text()


def test_check_system_runs_the_self_checks_on_a_reach_avoid_class(checkout, tmp_path, capsys):
    assert main(["check-system", str(_run(tmp_path)), "--dynamics", str(checkout)]) == 0
    out = capsys.readouterr().out
    assert "10 of 10 checks passed" in out and "obstacle -avoid_fn" in out, out
    wrong = _run(tmp_path, "wrong", dynamics_class="Maximises")
    assert main(["check-system", str(wrong), "--dynamics", str(checkout)]) == 1
    out = capsys.readouterr().out
    assert "FAIL class-inputs: Maximises.optimal_control" in out and "must minimise" in out, out


@pytest.mark.parametrize("change,needles", [
    ({"dynamics_class": "SignSlip"}, ["SignSlip.boundary_fn differs from max(reach_fn, "
                                      "-avoid_fn)", "of 2048 states"]),
    ({"dynamics_class": "NoAvoid"}, ["brat_hjivi", "has no avoid_fn"]),
    ({"dynamics_class": "AvoidRaises"}, ["AvoidRaises.avoid_fn raised KeyError"]),
    ({"dynamics_class": "OtherBrat"}, ["'brat_ci_hjivi'", "brt_hjivi (BRT) and brat_hjivi"]),
    ({"set_mode": "avoid"}, ["reach-avoid class", "set_mode 'avoid'", "set_mode 'reach'"]),
    ({"minWith": "none"}, ["minWith='none'", "solved no BRAT"]),
])
def test_an_inconsistent_reach_avoid_class_is_refused_in_one_line(checkout, tmp_path, capsys,
                                                                  change, needles):
    run = _run(tmp_path)
    (run / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(
        **{**OPTIONS, **REACH, **change})))
    code = main(["verify", str(run), "--dynamics", str(checkout), "--out", str(tmp_path / "o"),
                 "--results", str(tmp_path / "r"), *FAST])
    _refused(capsys, code, *needles)
    assert not (tmp_path / "o").exists()
