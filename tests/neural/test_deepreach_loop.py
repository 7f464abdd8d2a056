"""reachbench's per-state rollout outcomes (``--rollout-states``) held state by state against
a re-implementation of DeepReach's own rollout loop (benchmarks/deepreach_loop.py: raw
queries, the network's input gradient at every forward-Euler step, headings wrapped, no early
stop, the outcome from the least l along the path), issue 24.

Where the two could differ, and why they do not here:

* early stop: reachbench stops a trajectory once its outcome is decided (in the target, or
  l above what the target rate bound lets it lose in the time left); the outcome is the full
  simulation's by construction, only ``steps`` differ (the loop always runs ``T / dt``);
* the disturbance field: Dubins3D and MultiVehicleCollision have none, so reachbench's
  default field (the reference's worst case) plays no part; a class with a disturbance
  (Air3D) would differ by design unless ``--rollout-disturbance own``;
* the query: reachbench asks a foreign model about the state itself (``--query raw``), as
  the loop does; with ``--query recentred`` multi-vehicle states that leave the box would be
  asked about other states (no different outcome among these states, measured);
* precision: the loop runs float32 throughout as DeepReach does, reachbench float64 states
  with the network in float32; V agrees to ~2e-7, and a bang-bang control could flip only
  where dV/dtheta is within rounding of 0 (not met among these states);
* the marking: the loop keeps V >= 0, reachbench V > 0 (equal off a null set).
"""

import argparse
import importlib.util
import pickle
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from reachbench.cli import main
from reachbench.evaluation.rollouts.given import read_outcomes

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT / ".." / "shared" / "models" / "deepreach-verification"
FAST = ["--solvers", "neural", "--reference", "none", "--grid", "11", "--times", "3",
        "--eval-samples", "300"]


def _loop():
    spec = importlib.util.spec_from_file_location("deepreach_loop",
                                                  ROOT / "benchmarks" / "deepreach_loop.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass looks its module up while it is built
    spec.loader.exec_module(module)
    return module


def _synthetic_run(root: Path) -> Path:
    """A tiny Dubins3D diff model (V = l + 25 out): its heading gradient comes from the
    network alone, so the controls are the network's, and some marked states violate."""
    opts = {"dynamics_class": "Dubins3D", "goalR": 0.25, "velocity": 0.6, "omega_max": 1.1,
            "set_mode": "avoid", "angle_alpha_factor": 1.2, "diff_model": True, "model": "sine",
            "model_mode": "mlp", "num_hl": 1, "num_nl": 16, "tMin": 0.0, "tMax": 1.0,
            "minWith": "target", "numpoints": 1000, "seed": 0, "experiment_name": "tiny"}
    gen = torch.Generator().manual_seed(4)
    sizes, sd = [4, 16, 16, 1], {}
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:])):
        sd[f"net.net.{i}.0.weight"] = (torch.rand(n_out, n_in, generator=gen) - 0.5) / n_in
        sd[f"net.net.{i}.0.bias"] = torch.rand(n_out, generator=gen) - 0.5
    sd["net.net.2.0.weight"] *= 1e-3  # V(x, 0) stays near l: the boundary check passes
    sd["net.net.2.0.bias"].zero_()
    (root / "training" / "checkpoints").mkdir(parents=True)
    (root / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(**opts)))
    torch.save(sd, root / "training" / "checkpoints" / "model_final.pth")
    return root


def _both(tmp_path, run, states, dt, *extra):
    """reachbench's outcomes file and the loop's result for the same states."""
    path = tmp_path / "states.npy"
    np.save(path, states)
    out = tmp_path / "out"
    code = main(["verify", str(run), "--out", str(out), "--results", str(tmp_path / "results"),
                 "--rollout-states", str(path), "--rollout-dt", str(dt), *FAST, *extra])
    assert code == 0
    (name,) = [p.name for p in out.glob("rollout_states-neural-*.csv")]
    loop = _loop()
    return read_outcomes(out / name), loop.rollout(loop.load_run(run), states, dt=dt)


def _agree(ours, theirs):
    assert np.allclose(ours["value"], theirs["value"], atol=1e-5)
    assert np.array_equal(ours["marked"], theirs["marked"])
    differ = np.flatnonzero(ours["outcome"] != theirs["outcome"])
    assert differ.size == 0, [(int(i), ours["outcome"][i], theirs["outcome"][i]) for i in differ]
    marked = ours["marked"]
    # the least l agrees where the loop and reachbench both ran to the end
    full = marked & (ours["steps"] == theirs["steps"])
    assert np.allclose(ours["min_target"][full], theirs["min_l"][full], atol=1e-4)


def test_a_synthetic_model_gets_deepreachs_verdict_state_by_state(tmp_path):
    run = _synthetic_run(tmp_path / "run")
    states = np.random.default_rng(2).uniform([-1, -1, -np.pi], [1, 1, np.pi], (120, 3))
    ours, theirs = _both(tmp_path, run, states, 0.01)
    _agree(ours, theirs)
    kinds = set(ours["outcome"][ours["marked"]])
    assert kinds == {"safe", "violated"}, kinds  # both verdicts are held against the loop


def _near_boundary(run_dir, lo, hi, rng, near=70, uniform=30):
    """States the model marks safe by a small margin (where violations live), and some more."""
    loop = _loop()
    run = loop.load_run(run_dir)
    pool = rng.uniform(lo, hi, (8000, len(lo)))
    v, _ = loop.value_and_dvds(run, 1.0, torch.tensor(pool, dtype=loop.DTYPE))
    v = v.numpy()
    idx = np.flatnonzero((v > 0) & (v < 0.05))[:near]
    return np.concatenate([pool[idx], pool[-uniform:]])


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/models/deepreach-verification absent")
@pytest.mark.parametrize("name, dim", [("dubins3dexpertavoidtube", 3),
                                       ("multivehiclecollisionavoidtube", 9)])
def test_the_published_models_get_deepreachs_verdict_state_by_state(tmp_path, name, dim):
    lo = [-1.0] * (dim - (1 if dim == 3 else 3)) + [-np.pi] * (1 if dim == 3 else 3)
    hi = [-v for v in lo]
    states = _near_boundary(SHARED / name, lo, hi, np.random.default_rng(5))
    ours, theirs = _both(tmp_path, SHARED / name, states, 0.0025)  # DeepReach's dt
    _agree(ours, theirs)
