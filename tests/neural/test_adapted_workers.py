"""A user's DeepReach class (``--dynamics``) beyond one process: rollouts on dask workers,
sweep cells, the CFL step count of a torch-only class, and what hj_reachability says.

The workers re-create the adapted system from its spec (the user's file, class, options and
source digest), importing ``dynamics.py`` as the lead process does; nothing of the user's
travels as a pickle. The checkout is ``deepreach_checkout.py``'s (our own code to DeepReach's
public interface).
"""

import dataclasses
import os
import pickle
from typing import ClassVar

import numpy as np
import pandas as pd
import pytest
import torch

from deepreach_checkout import state_dict, write_checkout, write_run
from reachbench.cli import main
from reachbench.core.errors import UsageError

SMALL = state_dict(output_scale=0.01)
FAST = ["--grid", "11", "--times", "2", "--accuracy", "low", "--rollout-rounds", "0",
        "--reference-check", "off", "--rollout-dt", "0.05"]


@pytest.fixture
def adapted(tmp_path):
    """``(run folder, checkout, adapted system, its network as a NeuralValue)``."""
    from neural.inference import NeuralValue
    from neural.io.deepreach.adapter_model import build_class_model, read_user_run

    checkout = write_checkout(tmp_path / "deepreach")
    run_dir = write_run(tmp_path / "run", None, SMALL)
    run = read_user_run(run_dir, str(checkout))
    return run_dir, checkout, run.system, NeuralValue(build_class_model(run), project=False)


def _states(system, n, seed=0):
    lo, hi = np.array(system.domain.lo), np.array(system.domain.hi)
    return lo + (hi - lo) * np.random.default_rng(seed).random((n, system.state_dim))


def test_the_adapted_system_and_its_network_travel_as_their_spec(adapted):
    from reachbench.evaluation.distributed.shipping import kinds, pack, unpack
    from reachbench.evaluation.rollouts.query import AsIs

    _, _, system, nv = adapted
    payload = pack(system, AsIs(nv))
    assert kinds(payload) == {"adapted", "raw", "neural"}
    blob = pickle.dumps(payload)
    assert b"reachbench_deepreach_dynamics" not in blob  # no object of the user's module
    system2, field2 = unpack(pickle.loads(blob))
    assert system2 == system and system2 is not system and system2.dyn is not None
    x = _states(system, 200)
    np.testing.assert_array_equal(field2.gradient(x, 0.6), AsIs(nv).gradient(x, 0.6))
    np.testing.assert_array_equal(field2.value(x, 0.6), AsIs(nv).value(x, 0.6))
    # a pickle of the system itself (a sweep's cell) is its spec too
    assert b"reachbench_deepreach_dynamics" not in pickle.dumps(system)
    assert pickle.loads(pickle.dumps(system)) == system


def test_two_local_workers_give_the_in_process_outcomes(adapted):
    pytest.importorskip("distributed")
    from reachbench.evaluation.distributed.pool import RolloutPool, check_options
    from reachbench.evaluation.rollouts.query import AsIs
    from reachbench.evaluation.rollouts.simulation import simulate

    _, _, system, nv = adapted
    check_options({"rollout_workers": 2}, system)  # an adapted class is no longer refused
    field = AsIs(nv)
    x0 = _states(system, 600, seed=1)
    here = simulate(system, x0, field, field, horizon=1.0, dt=0.05, problem="brt")
    with RolloutPool(workers=2) as pool:
        there = pool.simulate(system, x0, field, field, horizon=1.0, dt=0.05, problem="brt")
        pids = set(pool.worker_pids)
    assert pids and os.getpid() not in pids  # the user's module was imported over there
    for f in dataclasses.fields(here):
        a, b = getattr(here, f.name), getattr(there, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), f.name
        else:
            assert a == b, f.name
    assert here.x0.shape[0] == 600


def test_a_scheduler_whose_workers_see_another_file_is_refused_in_one_line(adapted):
    pytest.importorskip("distributed")
    from dask.distributed import LocalCluster

    from reachbench.evaluation.distributed.pool import check_options

    _, checkout, system, _ = adapted
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        options = {"rollout_scheduler": cluster.scheduler_address}
        check_options(options, system)  # the same file: fine
        with open(checkout / "dynamics" / "dynamics.py", "a") as fh:
            fh.write("\n# edited after the run loaded it\n")
        with pytest.raises(UsageError, match="has another") as err:
            check_options(options, system)
    text = str(err.value)
    assert "\n" not in text and "dynamics.py" in text and "same checkout" in text


def test_a_sweep_of_adapted_cells_gives_the_in_process_verdict(tmp_path, adapted):
    pytest.importorskip("distributed")
    run_dir, checkout, _, _ = adapted
    common = ["--checkpoint", str(run_dir), "--dynamics", str(checkout), "--solvers",
              "neural", "--reference", "none", "--rollout-samples", "300", "--threads", "1"]
    assert main(["run", "MyDubins3D", *common, *FAST, "--rollout-seed", "3", "--out",
                 str(tmp_path / "alone"), "--results", str(tmp_path / "res")]) == 0
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'system = "MyDubins3D"\nsolvers = ["neural"]\n[options]\n'
        f'checkpoint = "{run_dir}"\ndynamics = "{checkout}"\nreference = "none"\n'
        'rollout_samples = 300\ngrid = 11\ntimes = 2\naccuracy = "low"\nrollout_rounds = 0\n'
        'reference_check = "off"\nrollout_dt = 0.05\n[parameters]\nrollout_seed = [3]\n')
    assert main(["sweep", str(spec), "--workers", "1", "--out", str(tmp_path / "sweep"),
                 "--results", str(tmp_path / "res")]) == 0
    cell = tmp_path / "sweep" / "cells" / "rollout_seed-3"
    a, b = (pd.read_csv(f / "metrics.csv").set_index(["solver", "metric"])
            for f in (tmp_path / "alone", cell))
    rows = [k for k in a.index if k[1].startswith("rollout_") and k[1] != "rollout_time"]
    assert ("neural", "rollout_marked_safe") in rows
    for key in rows:
        assert b.loc[key, "value"] == pytest.approx(a.loc[key, "value"], rel=1e-12), key


# -- the CFL step count of a class that takes tensors only --------------------------------------
def test_the_cfl_count_of_a_torch_only_adapted_class(adapted):
    from neural.io.deepreach.adapter import DeepReachSystem

    from reachbench import Grid
    from reachbench.core.cfl import count_steps, max_cfl_rate

    @dataclasses.dataclass(frozen=True)
    class TensorsOnly(DeepReachSystem):
        array_module: ClassVar[str] = "torch"

        def dissipation_bounds(self, x, xp):
            if xp is not torch or not all(isinstance(c, torch.Tensor) for c in x):
                raise TypeError("tensors only")
            return super().dissipation_bounds(x, xp)

    _, _, system, _ = adapted
    torch_only = TensorsOnly(**system.spec())
    grid = Grid.for_system(system, 21)
    # MyDubins3D's estimated bounds: 1.5 x |dsdt| at u* (0.6 |cos|, 0.6 |sin|, 1.1)
    theta = grid.axes[2]
    by_hand = np.max(0.9 * np.abs(np.cos(theta)) / grid.spacings[0]
                     + 0.9 * np.abs(np.sin(theta)) / grid.spacings[1]) + 1.65 / grid.spacings[2]
    assert max_cfl_rate(torch_only, grid) == pytest.approx(by_hand, rel=1e-12)
    times = [0.0, 0.5, 1.0]
    assert count_steps(torch_only, grid, times, 0.75) == count_steps(system, grid, times, 0.75)
    assert count_steps(torch_only, grid, times, 0.75) >= 2


# -- hj_reachability ------------------------------------------------------------------------------
def test_hj_refuses_an_adapted_class_in_one_line_naming_the_fix(tmp_path, capsys, adapted,
                                                                monkeypatch):
    from reachbench.harness import solvers

    real = solvers.module_available  # as if jax were installed: the class itself is refused
    monkeypatch.setattr(solvers, "module_available",
                        lambda name: name in ("jax", "hj_reachability") or real(name))
    run_dir, checkout, _, _ = adapted
    code = main(["run", "MyDubins3D", "--checkpoint", str(run_dir), "--dynamics",
                 str(checkout), "--solvers", "grid,hj", *FAST, "--out", str(tmp_path / "o"),
                 "--results", str(tmp_path / "r")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "MyDubins3D is not control-affine" in err and "drop hj from --solvers" in err
    assert not (tmp_path / "o").exists()


def test_a_sweep_on_a_scheduler_whose_workers_lack_the_file_is_refused_first(tmp_path, capsys,
                                                                            adapted,
                                                                            monkeypatch):
    pytest.importorskip("distributed")
    from dask.distributed import LocalCluster

    from reachbench.harness import cluster as dask_cluster

    run_dir, checkout, _, _ = adapted
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        'system = "MyDubins3D"\nsolvers = ["neural"]\n[options]\n'
        f'checkpoint = "{run_dir}"\ndynamics = "{checkout}"\nreference = "none"\n'
        '[parameters]\nrollout_seed = [0, 1]\n')
    # worker threads of this process: as if their machine had no checkout at that path
    monkeypatch.setattr(dask_cluster, "file_digest", lambda path: None)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        code = main(["sweep", str(spec), "--scheduler", cluster.scheduler_address, "--out",
                     str(tmp_path / "sweep"), "--results", str(tmp_path / "res")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert "has no" in err and "dynamics.py" in err and "same checkout" in err
    assert not (tmp_path / "sweep").exists()
