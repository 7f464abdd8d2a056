"""A foreign model is asked about the state itself in the rollouts (``--query raw``, its
default), as DeepReach's code asks its network; ``--query recentred`` keeps the old way
(issue 24)."""

import numpy as np
import pytest

import reachbench
from reachbench import make_system
from reachbench.evaluation.rollouts.query import AsIs, query_mode, queried
from reachbench.evaluation.rollouts.recentring import Recentred

SIZE = {"reference": "none", "rollout_samples": 12, "rollout_rounds": 0, "rollout_dt": 0.05,
        "eval_samples": 200, "rollout_record": 0}


def _probe_run(tmp_path, **options):
    """Verify a probe on multivehicle9d (V = l, its gradients by finite differences) that
    records every state it is asked about; returns them and the run's rollouts."""
    system = make_system("multivehicle9d")
    seen = []

    def probe(t, x):
        seen.append(np.array(x))
        return np.asarray(system.target(tuple(x.T), np), dtype=float)

    out = tmp_path / f"out-{options.get('query', 'default')}"
    reachbench.verify(probe, "multivehicle9d", out=out, results=tmp_path / "results",
                      **SIZE, **options)
    return np.concatenate(seen), np.load(out / "rollouts" / "neural-own.npz"), out


def test_a_foreign_model_is_asked_about_raw_states_and_recentred_on_request(tmp_path):
    raw, rolled, _ = _probe_run(tmp_path)
    assert rolled["left_domain"].any()  # some cars leave the box together ...
    # ... and the probe is asked about them there: beyond the box by more than its
    # finite-difference step (1e-3 of the width 2), neither clamped nor recentred
    assert np.abs(raw[:, :6]).max() > 1.0 + 0.01
    again, rolled_again, out = _probe_run(tmp_path, query="recentred")
    assert np.abs(again[:, :6]).max() <= 1.0 + 2e-3 + 1e-12  # the box plus one FD step
    assert np.array_equal(rolled["x0"], rolled_again["x0"])  # the same marked states
    manifest = (out / "manifest.json").read_text()
    assert '"rollout_queries": {\n    "neural": "recentred"' in manifest
    assert "Rollout queries (--query): neural recentred" in (out / "report.md").read_text()


def test_the_default_query_is_raw_for_foreign_models_only():
    assert query_mode({"checkpoint": "memory:module-0123"}, "neural") == "raw"
    assert query_mode({}, "neural") == "recentred"  # trained here: today's behaviour
    assert query_mode({"checkpoint": "memory:module-0123"}, "grid") == "recentred"
    assert query_mode({"checkpoint": "memory:x", "query": "recentred"}, "neural") == "recentred"
    assert query_mode({"query": "raw"}, "grid") == "raw"
    system = make_system("multivehicle9d")
    assert isinstance(queried(system, object(), "recentred"), Recentred)
    assert isinstance(queried(system, _Network(), "raw"), AsIs)
    grid = object()  # a model that cannot answer beyond its box keeps its own rule
    assert queried(system, grid, "raw") is grid
    with pytest.raises(ValueError, match="query='clamped'"):
        queried(system, object(), "clamped")


class _Network:
    """A model that can answer beyond its box, recording the rule it is asked with."""

    outside = "nan"
    extrapolates = True

    def __init__(self):
        self.rules, self.states = [], []

    def value(self, x, tau, outside="nan"):
        self.rules.append(outside)
        return np.zeros(x.shape[:-1])

    def gradient(self, x, tau, outside="clamp"):
        self.rules.append(outside)
        self.states.append(np.array(x))
        return np.ones_like(x)


def test_raw_queries_ask_a_network_to_extrapolate_and_the_simulation_not_to_clamp():
    from reachbench.evaluation.rollouts.simulation import simulate

    system = make_system("dubins3d")
    net = _Network()
    x0 = np.array([[0.99, 0.5, 0.0]])  # heads out of the box at once
    steer = AsIs(net)
    simulate(system, x0, steer, steer, horizon=0.1, dt=0.05)
    assert set(net.rules) == {"extrapolate"} and net.states[-1][0, 0] > 1.0
    clamped = _Network()
    simulate(system, x0, clamped, clamped, horizon=0.1, dt=0.05)  # not raw: clamped
    assert net.states[0][0, 0] == 0.99 and clamped.states[-1][0, 0] == 1.0
