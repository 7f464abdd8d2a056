"""Warm start: the prior's time interpolation, fitting it, and the run's refusals."""

import numpy as np
import pytest

import neural
from neural.training.warm_start import timed
from reachbench.cli import main
from reachbench.core.errors import UsageError
from reachbench.core.systems import make_system


class _Linear:
    """value(x, t) = t * x0: linear in time, so interpolation is exact."""

    def value(self, x, tau):
        return tau * x[:, 0]


def test_the_prior_interpolates_between_saved_times_and_clamps_outside():
    prior = timed(_Linear(), [0.0, 1.0, 2.0])
    x = np.array([[1.0], [2.0], [3.0], [1.0]])
    got = prior(x, np.array([0.5, 1.25, 2.0, 3.0]))
    np.testing.assert_allclose(got, [0.5, 2.5, 6.0, 2.0])  # the last is clamped to t = 2
    with pytest.raises(ValueError, match="increasing"):
        timed(_Linear(), [1.0, 0.5])


def _target(system):
    """A smooth guess unlike l: the closed form of the 1-D reach game."""
    def prior(x, tau):
        return system.exact_value((x[:, 0],), tau, "brt", np)
    return prior


def _fit_error(model, prior, seed=7):
    """Mean |V - prior| on fresh uniform states and times."""
    import torch

    rng = np.random.default_rng(seed)
    x, tau = rng.uniform(-2.0, 2.0, (2000, 1)), rng.uniform(0.0, 1.0, 2000)
    with torch.no_grad():
        v = model(torch.as_tensor(x, dtype=torch.float32),
                  torch.as_tensor(tau, dtype=torch.float32)).double().numpy()
    return float(np.mean(np.abs(v - prior(x, tau))))


def test_warm_start_steps_fit_the_prior(tmp_path):
    system = make_system("integrator1d")
    prior = _target(system)
    config = neural.resolve_profile("ci", {"prior_steps": "300", "steps": "1",
                                           "form": "vanilla", "tau0_fraction": "0.1"})
    before = neural.build_model(system, "brt", config, 0)
    result = neural.train(system, config, tmp_path, seed=0, threads=1, prior=prior)
    start, end = _fit_error(before, prior), _fit_error(result.model, prior)
    # measured: 3.15 -> 0.081 on one CPU, 0.114 on another (2026-12-20; the prior spans
    # [-0.5, 1.5]); 300 steps of a 2 x 32 net. Without the warm start the error stays ~3.
    assert end < 0.2 * start, (start, end)
    assert end < 0.15


def test_prior_steps_without_a_prior_are_refused(tmp_path):
    config = neural.resolve_profile("ci", {"prior_steps": "5"})
    with pytest.raises(UsageError, match="prior_steps=5 warm-starts from a prior"):
        neural.train(make_system("integrator1d"), config, tmp_path, seed=0, threads=1)


def test_a_run_warm_starts_only_from_a_bound_or_projection(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "integrator2d", "--solvers", "neural", "--profile", "ci",
                 "--neural-set", "prior_steps=5", "--reference", "none", "--out", str(out),
                 "--results", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "prior_steps=5 warm-starts from the run's reference" in err
    assert not out.exists()


def test_a_run_warm_started_from_a_bound_records_it_in_the_cache_key(tmp_path):
    common = ["run", "integrator2d", "--solvers", "neural", "--profile", "ci",
              "--reference", "slabs", "--reference-grid", "21", "--eval-samples", "2000",
              "--rollout-samples", "0", "--threads", "1", "--results", str(tmp_path / "r")]
    assert main([*common, "--neural-set", "prior_steps=20", "--out", str(tmp_path / "a")]) == 0
    assert main([*common, "--out", str(tmp_path / "b")]) == 0
    import json
    cfg_a = json.loads((tmp_path / "a" / "neural" / "config.json").read_text())
    cfg_b = json.loads((tmp_path / "b" / "neural" / "config.json").read_text())
    assert cfg_a["training"]["prior_steps"] == 20 and cfg_a["steps_done"] == 220
    assert cfg_a["cache_key"] != cfg_b["cache_key"]


def test_a_run_killed_during_the_warm_start_resumes_to_the_same_weights(tmp_path):
    import torch

    system = make_system("integrator1d")
    prior = _target(system)
    config = neural.resolve_profile("ci", {"prior_steps": "30", "steps": "20",
                                           "checkpoint_every": "10"})
    full = neural.train(system, config, tmp_path / "full", seed=3, prior=prior)

    def die(step, model):
        if step == 25:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        neural.train(system, config, tmp_path / "cut", seed=3, prior=prior, on_step=die)
    resumed = neural.train(system, config, tmp_path / "cut", seed=3, prior=prior, resume=True)
    assert resumed.resumed_from == 20  # inside the warm start: the pool is rebuilt alike
    for (name, a), b in zip(full.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), name
