"""A rollout step's gradient query (NeuralValue.gradient) of a DeepReach run folder's plain
value form: the network's input gradient scaled in closed form, the numbers of the
autograd head bit for bit, and the same rollout verdicts (issue 27); the peer loop's timing
entry (benchmarks/deepreach_loop.py time_rollout) gives the loop's own outcomes."""

import argparse
import importlib
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from neural.inference import NeuralValue
from neural.io.deepreach.folder import load_run_folder
from neural.network import fused
from reachbench.core.systems import make_system
from reachbench.evaluation.rollouts.query import AsIs
from reachbench.evaluation.rollouts.sampling import sample_uniform
from reachbench.evaluation.rollouts.simulation import simulate

ROOT = Path(__file__).resolve().parents[2]


def _run(root: Path, cls: str = "Dubins3D", width: int = 24, seed: int = 3) -> Path:
    """A small vanilla DeepReach run folder (V = 0.25 + 25 out), random sine weights."""
    dim = 3 if cls == "Dubins3D" else 9
    opts = {"dynamics_class": cls, "goalR": 0.25, "collisionR": 0.25, "velocity": 0.6,
            "omega_max": 1.1, "set_mode": "avoid", "angle_alpha_factor": 1.2,
            "diff_model": False, "model": "sine", "model_mode": "mlp", "num_hl": 1,
            "num_nl": width, "tMin": 0.0, "tMax": 1.0, "minWith": "target",
            "numpoints": 1000, "seed": 0, "experiment_name": "tiny"}
    gen = torch.Generator().manual_seed(seed)
    sizes, sd = [dim + 1, width, width, 1], {}
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:])):
        sd[f"net.net.{i}.0.weight"] = (torch.rand(n_out, n_in, generator=gen) - 0.5) * 2 / n_in
        sd[f"net.net.{i}.0.bias"] = torch.rand(n_out, generator=gen) - 0.5
    sd["net.net.2.0.weight"] *= 0.05
    sd["net.net.2.0.bias"].zero_()  # V near 0.25: most states marked, some of them violate
    (root / "training" / "checkpoints").mkdir(parents=True)
    (root / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(**opts)))
    torch.save(sd, root / "training" / "checkpoints" / "model_final.pth")
    return root


def _loaded(path):
    run = load_run_folder(path)
    return make_system(run.system_name, run.overrides), run.model


class AutogradHead:
    """The gradient as it was: derivatives()' third output (the autograd head)."""

    extrapolates = True

    def __init__(self, nv):
        self.nv = nv

    def gradient(self, x, tau, outside="clamp"):
        return self.nv.derivatives(x, tau, outside)[2]

    def value(self, x, tau, outside="nan"):
        return self.nv.value(x, tau, outside)


@pytest.mark.parametrize("cls", ["Dubins3D", "MultiVehicleCollision"])
def test_the_rollout_gradient_is_the_autograd_heads_without_running_it(tmp_path, monkeypatch,
                                                                       cls):
    system, model = _loaded(_run(tmp_path / "run", cls))
    nv = NeuralValue(model, threads=1, grad_batch=97)  # several chunks
    rng = np.random.default_rng(0)
    x = rng.uniform(-1.6, 1.6, (500, system.state_dim))  # some beyond the box
    expected = {(o, tau): nv.derivatives(x, tau, o)[2]
                for o in ("clamp", "extrapolate", "nan") for tau in (1.0, 0.3)}

    def refuse(*args, **kw):
        raise AssertionError("the autograd head ran")

    monkeypatch.setattr(fused, "derivatives_from_output", refuse)
    for (outside, tau), want in expected.items():
        got = nv.gradient(x, tau, outside)
        np.testing.assert_array_equal(got, want)
    assert np.isnan(nv.gradient(x, 1.0, "nan")).any()  # "nan" still marks the outside


def test_a_model_with_another_head_keeps_the_autograd_gradient():
    import neural

    system = make_system("dubins3d")
    config = neural.TrainingConfig(width=16, depth=2, activation="sine", form="exact",
                                   tau0_fraction=0.2)
    model = neural.build_model(system, system.default_problem, config, seed=5)
    assert not fused.plain_input_grad(model)
    nv = NeuralValue(model, threads=1)
    x = sample_uniform(system, 50, np.random.default_rng(1))
    np.testing.assert_array_equal(nv.gradient(x, 0.5), nv.derivatives(x, 0.5)[2])


def test_rollouts_with_the_closed_form_gradient_keep_every_verdict(tmp_path):
    system, model = _loaded(_run(tmp_path / "run", "MultiVehicleCollision", width=32))
    nv = NeuralValue(model, threads=1)
    x0 = sample_uniform(system, 400, np.random.default_rng(2))
    fast, slow = AsIs(nv), AsIs(AutogradHead(nv))
    a = simulate(system, x0, fast, fast, horizon=0.5, dt=0.01, early_stop=True)
    b = simulate(system, x0, slow, slow, horizon=0.5, dt=0.01, early_stop=True)
    for name in ("failed", "unverified", "target_time", "steps_simulated"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert 0 < a.violations < a.n


def _peer():
    """benchmarks/deepreach_loop.py (the same module object test_deepreach_loop loads)."""
    where = str(ROOT / "benchmarks")
    sys.path.insert(0, where)
    try:
        return importlib.import_module("deepreach_loop")
    finally:
        sys.path.remove(where)


def test_the_peer_timing_gives_the_loops_outcomes_whatever_the_batch(tmp_path):
    loop = _peer()
    run = loop.load_run(_run(tmp_path / "run", "MultiVehicleCollision"))
    x0 = np.random.default_rng(3).uniform(-1, 1, (80, 9))
    x0[:, 6:] *= np.pi
    ref = loop.rollout(run, x0, dt=0.02, horizon=0.4)
    timed = loop.time_rollout(run, x0, dt=0.02, horizon=0.4, batch=16, threads=1)
    res = timed["result"]
    assert timed["state_steps"] == 80 * 20 and timed["cpu_s"] > 0
    np.testing.assert_array_equal(res["outcome"], ref["outcome"])
    np.testing.assert_array_equal(res["min_l"], ref["min_l"])
    assert {"safe", "violated"} <= set(ref["outcome"])  # both verdicts are held
