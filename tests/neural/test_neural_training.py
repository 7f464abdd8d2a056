"""Training: accuracy on a closed form, resume, the NaN guard and checkpoints."""

import csv
import math

import numpy as np
import pytest
import torch

import neural
import neural.training.trainer
from neural.io.checkpoint import CHECKPOINT, CONFIG, LOG, MODEL, load_checkpoint
from neural.training.losses import LossTerms
from reachbench.core.errors import TrainingDiverged, UsageError
from reachbench.core.systems import make_system

# Small but exercising every sampler branch (tau = 0, boundary, level and residual samples).
SMALL = {"steps": "60", "points": "256", "checkpoint_every": "20", "log_every": "10",
         "tau0_fraction": "0.1", "boundary_fraction": "0.2", "level_fraction": "0.2",
         "residual_fraction": "0.2"}


def _errors(model, system, tau):
    x = np.linspace(-2.0, 2.0, 401)[:, None]
    v = neural.NeuralValue(model).value(x, tau)
    err = np.abs(v - system.exact_value((x[:, 0],), tau, "brt", np))
    outside = np.abs(x[:, 0]) >= system.radius
    return err, outside


def test_ci_training_reaches_the_closed_form_outside_the_target(tmp_path):
    """integrator1d (reach, u=1, d=0.5): V = max(|x| - 0.5 tau, 0) - 0.5.

    Stated bound: with the ``ci`` profile (2x32, 200 steps) the exact form is within
    0.05 of the closed form wherever |x| >= r (outside the target, where the solution
    is smooth; measured about 0.02 at tau = T), and the BRT {V <= 0} matches the exact
    one except on nodes within 0.03 of its boundary |x| = r + 0.5 tau. Inside the
    target the exact form keeps the kink of l (V = l - 0.5 tau satisfies the PDE
    almost everywhere); the vanilla test below covers the interior.
    """
    system = make_system("integrator1d")
    result = neural.train(system, neural.resolve_profile("ci"), tmp_path, seed=0)
    assert result.steps == 200 and math.isfinite(result.final_loss)
    for tau in (0.5, 1.0):
        err, outside = _errors(result.model, system, tau)
        assert err[outside].max() < 0.05, (tau, err[outside].max())
        x = np.linspace(-2.0, 2.0, 401)
        v = neural.NeuralValue(result.model).value(x[:, None], tau)
        edge = system.radius + 0.5 * tau
        disagree = (v <= 0) != (np.abs(x) <= edge)
        assert np.all(np.abs(np.abs(x[disagree]) - edge) <= 0.03 + 1e-12)


def test_vanilla_form_with_pretraining_finds_the_viscosity_solution(tmp_path):
    """Stated bound: max error <= 0.1 on the whole domain, inside the target too."""
    system = make_system("integrator1d")
    config = neural.resolve_profile("ci", {"form": "vanilla", "tau0_fraction": "0.2",
                                           "pretrain_steps": "200", "steps": "800"})
    result = neural.train(system, config, tmp_path, seed=0)
    for tau in (0.5, 1.0):
        err, _ = _errors(result.model, system, tau)
        assert err.max() < 0.1, (tau, err.max())


class _Killed(Exception):
    pass


def _kill_at(step_to_die):
    def on_step(step, model):
        if step == step_to_die:
            raise _Killed
    return on_step


def _log_rows(folder):
    with open(folder / LOG, newline="") as fh:
        return [{k: v for k, v in row.items() if k != "elapsed_s"} for row in csv.DictReader(fh)]


def test_resume_after_a_kill_equals_an_uninterrupted_run(tmp_path):
    system = make_system("air3d")
    config = neural.resolve_profile("ci", SMALL)
    full = neural.train(system, config, tmp_path / "full", seed=5)
    with pytest.raises(_Killed):
        neural.train(system, config, tmp_path / "cut", seed=5, on_step=_kill_at(33))
    assert load_checkpoint(tmp_path / "cut" / CHECKPOINT)["step"] == 20
    assert not (tmp_path / "cut" / CONFIG).exists()  # unfinished runs have no config.json
    resumed = neural.train(system, config, tmp_path / "cut", seed=5, resume=True)
    assert resumed.resumed_from == 20
    for (name, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), name
    assert resumed.final_loss == full.final_loss
    assert _log_rows(tmp_path / "cut") == _log_rows(tmp_path / "full")
    # Without resume the same folder starts again from scratch.
    again = neural.train(system, config, tmp_path / "cut", seed=5)
    assert again.resumed_from is None and torch.equal(
        again.model.net.linears[0].weight, full.model.net.linears[0].weight)


def test_resume_refuses_a_checkpoint_of_another_configuration(tmp_path):
    system = make_system("integrator1d")
    config = neural.resolve_profile("ci", SMALL)
    with pytest.raises(_Killed):
        neural.train(system, config, tmp_path, seed=0, on_step=_kill_at(25))
    with pytest.raises(UsageError, match="different training configuration"):
        neural.train(system, config, tmp_path, seed=1, resume=True)


def test_nan_loss_stops_training_and_keeps_the_last_good_checkpoint(tmp_path, monkeypatch):
    system = make_system("integrator1d")
    config = neural.resolve_profile("ci", SMALL)
    real = neural.training.trainer.training_loss
    calls = []

    def poisoned(*args, **kwargs):
        terms = real(*args, **kwargs)
        calls.append(1)
        if len(calls) > 45:
            return LossTerms(terms.total * float("nan"), terms.pde, terms.boundary)
        return terms

    monkeypatch.setattr(neural.training.trainer, "training_loss", poisoned)
    with pytest.raises(TrainingDiverged, match=r"step 46: the loss is nan.*\(step 40\)"):
        neural.train(system, config, tmp_path, seed=0)
    state = load_checkpoint(tmp_path / CHECKPOINT)
    assert state["step"] == 40
    assert all(torch.isfinite(t).all() for t in state["model"].values())
    assert not (tmp_path / MODEL).exists()
    monkeypatch.setattr(neural.training.trainer, "training_loss", real)
    finished = neural.train(system, config, tmp_path, seed=0, resume=True)
    assert finished.resumed_from == 40 and finished.steps == 60


def test_diverged_error_exits_with_code_3():
    assert TrainingDiverged.exit_code == 3


def test_finished_model_round_trips_through_model_pt(tmp_path):
    system = make_system("air3d")
    config = neural.resolve_profile("ci", {"steps": "20", "periodic_encoding": "scale"})
    result = neural.train(system, config, tmp_path, seed=2)
    loaded = neural.load_native(tmp_path / MODEL)
    assert loaded.spec == result.model.spec and loaded.system == system
    x = np.random.default_rng(0).uniform(-1, 1, (500, 3)) * [1, 1, math.pi]
    a, b = neural.NeuralValue(result.model), neural.NeuralValue(loaded)
    np.testing.assert_array_equal(a.value(x, 0.7), b.value(x, 0.7))
    np.testing.assert_array_equal(a.gradient(x, 0.7), b.gradient(x, 0.7))
    state = torch.load(tmp_path / MODEL, weights_only=True)
    assert all(isinstance(v, torch.Tensor) for v in state.values())  # a plain state dict
    with pytest.raises(UsageError, match="trained with omega_max=3.0"):
        neural.load_native(tmp_path / MODEL, make_system("air3d", {"omega_max": "2"}))
    with pytest.raises(UsageError, match="trained with extent=1.0"):  # config.json has the domain
        neural.load_native(tmp_path / MODEL, make_system("air3d", {"extent": "1.05"}))
    shorter = neural.load_native(tmp_path / MODEL, make_system("air3d", {"horizon": "0.5"}))
    assert shorter.spec.time_scale == 1.0  # time keeps the scale it was trained with


def test_inference_queries_shapes_and_the_safety_controller(tmp_path):
    system = make_system("air3d")
    result = neural.train(system, neural.resolve_profile("ci", {"steps": "10"}), tmp_path)
    nv = neural.NeuralValue(result.model, batch_size=100)
    x = np.random.default_rng(1).uniform(-1, 1, (7, 30, 3))
    assert nv.value(x, 0.5).shape == (7, 30)
    v, dt, p = nv.derivatives(x, np.full((7, 30), 0.5))
    assert dt.shape == (7, 30) and p.shape == (7, 30, 3)
    u = nv.optimal_control(x, 0.5)
    d = nv.optimal_disturbance(x, 0.5)
    s = p[..., 0] * x[..., 1] - p[..., 1] * x[..., 0] - p[..., 2]
    np.testing.assert_array_equal(u[..., 0], 3.0 * np.sign(s))  # evader maximises
    np.testing.assert_array_equal(d[..., 0], -3.0 * np.sign(p[..., 2]))  # pursuer minimises
    far = np.array([[5.0, 0.0, 0.0]])
    assert np.isnan(nv.value(far, 0.5)[0])
    assert nv.value(far, 0.5, outside="clamp")[0] == nv.value([[1.0, 0.0, 0.0]], 0.5)[0]


@pytest.mark.parametrize("name", ["air3d", "reachavoid1d"])
def test_projection_is_the_grid_clamp_of_the_value_only(name):
    """project=True: V <- min(V, l) (BRAT: max(min(V, l), g)); derivatives stay the net's."""
    system = make_system(name)
    config = neural.TrainingConfig(width=16, depth=2)
    model = neural.build_model(system, system.default_problem, config, seed=1).to(torch.float64)
    with torch.no_grad():  # a large output makes the bounds bind on part of the domain
        model.net.linears[-1].weight.mul_(10.0)
    lo, hi = np.asarray(system.domain.lo), np.asarray(system.domain.hi)
    x = np.random.default_rng(2).uniform(lo, hi, (4000, system.state_dim))
    tau = 0.6 * system.horizon
    raw, proj = neural.NeuralValue(model, project=False), neural.NeuralValue(model)
    v_raw, v = raw.value(x, tau), proj.value(x, tau)
    expected = np.minimum(v_raw, system.target(tuple(x.T), np))
    if system.default_problem == "brat":
        expected = np.maximum(expected, system.obstacle(tuple(x.T), np))
    np.testing.assert_allclose(v, expected, rtol=0, atol=1e-12)
    changed = v != v_raw
    assert 0.05 < changed.mean() < 0.95, "the test needs active and inactive bounds"
    # the controller's derivatives are the network's own, clamp or not
    for a, b in zip(proj.derivatives(x, tau), raw.derivatives(x, tau)):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(proj.derivatives(x, tau)[0], v_raw)
    brs = neural.build_model(system, "brs", config, seed=1)
    assert not neural.NeuralValue(brs).project  # a BRS has no bound to clamp to
