"""The rollouts of one verification split over dask workers (issue 18): the same outcomes,
seeds and verdict as one process, the fields shipped as plain data, bad options refused."""

import importlib.util
import os
from types import SimpleNamespace

import numpy as np
import pytest

from conftest import exact_vf
from reachbench import ValueFunction, make_system
from reachbench.cli import main
from reachbench.core.bounds import BoundValue
from reachbench.core.errors import UsageError
from reachbench.core.nested import NestedValue
from reachbench.core.projection import ProjectedValue
from reachbench.evaluation.distributed import pool as distributed
from reachbench.evaluation.distributed.pool import RolloutPool, check_options, merge
from reachbench.evaluation.rollouts.sampling import sample_uniform
from reachbench.evaluation.rollouts.simulation import simulate
from reachbench.evaluation.settings import EvaluationSettings
from reachbench.evaluation.distributed.shipping import pack, unpack
from reachbench.evaluation.certify.controller import verify_solver

pytest.importorskip("distributed")

#: Metrics that time the run: the only rows one process and the workers may differ in.
TIMINGS = {"rollout_time"}


class _Ctx:
    """The slice of a run context that ``verify_solver`` uses."""

    def __init__(self, tmp_path, system, models, fields=None, options=None):
        self.system, self.models, self.values = system, models, dict(models)
        self.request = SimpleNamespace(reference="grid", options=options or {}, progress=False)
        self.staging = tmp_path
        self.rows, self.notes = [], []
        self.rollout_fields = fields or {}

    def add_metric(self, solver, metric, value, unit, **scope):
        self.rows.append((solver, metric, value, unit, tuple(sorted(scope.items()))))

    def note(self, text):
        self.notes.append(text)

    def table(self):
        return [r for r in self.rows if r[1] not in TIMINGS]


def _losing_2d():
    """A 2-D game the disturbance wins, its exact V, a wider solve, an optimistic solver."""
    system = make_system("integrator2d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
    ref = exact_vf(system, n=61)
    outer = exact_vf(system.enlarged(2.0), n=61)
    approx = ValueFunction(ref.values + 0.15 * ref.times[:, None, None], ref.times, ref.grid)
    return system, ref, outer, approx


def _npz(folder):
    out = {}
    for path in sorted((folder / "rollouts").glob("*.npz")):
        with np.load(path) as data:
            out[path.name] = {k: data[k] for k in data.files}
    return out


def _same_npz(a, b):
    assert a.keys() == b.keys() and a
    for name in a:
        assert a[name].keys() == b[name].keys()
        for key in a[name]:
            x, y = a[name][key], b[name][key]
            assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), (name, key)


def test_two_local_worker_processes_give_one_process_outcomes_and_verdict(tmp_path,
                                                                           monkeypatch):
    """The delta-level rounds (ICRA) of an optimistic solver against the reference's field
    nested in a wider solve, on two worker processes and in this process."""
    pools = []
    monkeypatch.setattr(distributed, "RolloutPool",
                        lambda **kw: pools.append(RolloutPool(**kw)) or pools[-1])
    system, ref, outer, approx = _losing_2d()
    settings = EvaluationSettings(samples=3000, dt=0.01, epsilon=0.05, beta=1e-3, rounds=4,
                                  record=4)
    runs = {}
    for label, options in (("one", {}), ("two", {"rollout_workers": 2})):
        check_options(options)
        folder = tmp_path / label
        ctx = _Ctx(folder, system, {"grid": ref, "approx": approx},
                   {"grid": NestedValue(ref, outer)}, options)
        summary = verify_solver(ctx, "approx", "reference", settings, 1.0)
        runs[label] = ctx, summary, _npz(folder)
    (one, s1, f1), (two, s2, f2) = runs["one"], runs["two"]
    assert one.table() == two.table()  # every metric row, verdict and delta level included
    assert {k: v for k, v in s1.items() if k != "time_s"} == \
        {k: v for k, v in s2.items() if k != "time_s"}
    _same_npz(f1, f2)  # every rollout's outcome, the recorded examples too
    (pool,) = pools  # the rollouts did run on the workers, in blocks
    assert pool.blocks >= 3 and pool.worker_pids and os.getpid() not in pool.worker_pids
    rows = {(s, m): v for s, m, v, *_ in one.rows}
    assert rows[("approx", "rollout_violations")] > 50  # the rounds had work to do
    assert rows[("approx", "delta_rounds")] >= 2 and rows[("approx", "delta_verified")] == 1


def test_the_one_pass_on_an_existing_scheduler_equals_one_process(tmp_path, monkeypatch):
    """L4DC's one uniform pass, its rollouts on the workers of a cluster given by address
    (``--scheduler``; worker threads here) and on local workers (threads)."""
    from dask.distributed import LocalCluster

    pools = []
    monkeypatch.setattr(distributed, "RolloutPool", lambda **kw: pools.append(
        RolloutPool(processes=False, **kw)) or pools[-1])
    system, ref, outer, approx = _losing_2d()
    settings = EvaluationSettings(samples=5000, dt=0.01, epsilon=0.05, beta=1e-3, rounds=1,
                                  record=0, delta_method="one-pass", outliers=0,
                                  sampling="uniform")
    tables = []
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster:
        address = {"rollout_scheduler": cluster.scheduler_address}
        for label, options in (("one", {}), ("address", address),
                               ("local", {"rollout_workers": 2})):
            check_options(options, system)
            ctx = _Ctx(tmp_path / label, system, {"grid": ref, "approx": approx},
                       options=options)
            verify_solver(ctx, "approx", "reference", settings, 1.0)
            tables.append(ctx.table())
    assert tables[0] == tables[1] == tables[2]
    assert [p.scheduler is not None for p in pools] == [True, False]
    assert all(p.blocks >= 2 for p in pools)
    assert dict(((s, m), v) for s, m, v, *_ in tables[0])[("approx", "delta_violators")] > 10


def test_blocks_join_in_the_original_order_with_recorded_rows_moved():
    system, ref, _, approx = _losing_2d()
    x0 = sample_uniform(system, 300, np.random.default_rng(3))
    whole = simulate(system, x0, approx, ref, horizon=1.0, dt=0.05, record=[5, 150, 299])
    parts = [simulate(system, x0[a:b], approx, ref, horizon=1.0, dt=0.05,
                      record=[i - a for i in (5, 150, 299) if a <= i < b])
             for a, b in ((0, 100), (100, 200), (200, 300))]
    joined = merge(parts)
    for name in ("x0", "failed", "unverified", "min_target", "target_time", "steps_simulated",
                 "recorded", "trajectories"):
        x, y = getattr(whole, name), getattr(joined, name)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), name


def test_the_fields_travel_as_plain_data_and_come_back_the_same():
    system, ref, outer, approx = _losing_2d()
    nested = NestedValue(ref, outer)
    bound = system.bounds()["slabs"]
    low = exact_vf(bound.members[0].system, n=81)
    slabs = BoundValue([ProjectedValue(low, m) for m in bound.members], bound.side,
                       [m.name for m in bound.members])
    payload = pack(system, ref, nested, slabs)
    _assert_plain(payload)
    system2, ref2, nested2, slabs2 = unpack(payload)
    assert system2 == system and nested2.inner is ref2  # shared objects stay shared
    x = sample_uniform(system, 200, np.random.default_rng(0))
    for a, b in ((ref, ref2), (nested, nested2), (slabs, slabs2)):
        assert np.array_equal(a.gradient(x, 0.7), b.gradient(x, 0.7))
        assert np.array_equal(a.value(x, 0.7), b.value(x, 0.7))


def test_the_pairwise_bound_of_the_9d_game_travels_recentred():
    """multivehicle9d's reference: a recentred bound over the pairs' projections."""
    from reachbench import Grid
    from reachbench.evaluation.rollouts.recentring import Recentred, recentred

    system = make_system("multivehicle9d")
    bound = system.bounds()["pairwise"]
    rng = np.random.default_rng(0)
    members = []
    for m in bound.members:
        grid = Grid.for_system(m.system, 9)
        values = rng.normal(size=(2, *grid.shape))
        members.append(ProjectedValue(ValueFunction(values, np.array([0.0, 1.0]), grid), m))
    field = recentred(system, BoundValue(members, bound.side, [m.name for m in bound.members]))
    payload = pack(system, field)
    _assert_plain(payload)
    _, field2 = unpack(payload)
    assert isinstance(field2, Recentred)
    x = sample_uniform(system, 100, np.random.default_rng(1))
    assert np.array_equal(field.gradient(x, 0.5), field2.gradient(x, 0.5))
    assert np.array_equal(field.extrapolated(x), field2.extrapolated(x))


def test_a_network_travels_as_its_spec_and_weights():
    torch = pytest.importorskip("torch")
    from neural.network.forms import ModelSpec, ValueModel
    from neural.inference import NeuralValue

    torch.manual_seed(0)
    system = make_system("air3d")
    nv = NeuralValue(ValueModel(system, "brt", ModelSpec(width=16, depth=2)), threads=1)
    payload = pack(system, nv, nv)
    _assert_plain(payload)
    _, a, b = unpack(payload)
    assert a is b
    x = sample_uniform(system, 300, np.random.default_rng(0))
    assert np.array_equal(nv.gradient(x, 0.4), a.gradient(x, 0.4))
    assert np.array_equal(nv.value(x, 0.4), a.value(x, 0.4))


def _assert_plain(obj):
    """Only dicts, lists, strings, numbers, None and numeric numpy arrays."""
    if isinstance(obj, dict):
        assert all(isinstance(k, str) for k in obj)
        for v in obj.values():
            _assert_plain(v)
    elif isinstance(obj, (list, tuple)):
        for v in obj:
            _assert_plain(v)
    elif isinstance(obj, np.ndarray):
        assert obj.dtype.kind in "biuf", obj.dtype
    else:
        assert obj is None or isinstance(obj, (str, int, float, bool)), type(obj)


def test_a_model_handed_over_in_python_is_refused_in_one_line():
    system = make_system("integrator2d")

    class Mine:
        def gradient(self, x, tau):
            return np.zeros_like(x)

    with pytest.raises(UsageError, match="--rollout-workers") as err:
        pack(system, Mine())
    assert "\n" not in str(err.value)


def test_what_workers_cannot_rebuild_is_refused_before_any_solve():
    from dataclasses import dataclass

    from reachbench.core.systems.analytic import Integrator2D

    @dataclass(frozen=True)
    class Unnamed(Integrator2D):  # handed over in Python: no name or spec re-creates it
        pass

    for options, system, says in (
            ({"rollout_workers": 2, "checkpoint": "memory:module-0123"}, None, "in Python"),
            ({"rollout_workers": 2}, Unnamed(), "no name or spec")):
        with pytest.raises(UsageError, match=says) as err:
            check_options(options, system)
        assert "\n" not in str(err.value) and "--rollout-workers" in str(err.value)
    check_options({"rollout_workers": 2}, make_system("integrator2d"))  # a built-in is fine


def test_without_dask_the_option_is_one_line_and_exit_2_before_any_solve(tmp_path, capsys,
                                                                          monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("dask", "distributed") else
                        real(name, *a))
    argv = ["run", "integrator2d", "--solvers", "grid", "--grid", "21", "--rollout-workers",
            "2", "--results", str(tmp_path / "results"), "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--rollout-workers" in err[0] and "reachbench[sweeps]" in err[0]
    assert not (tmp_path / "run").exists() and not (tmp_path / "results").exists()


@pytest.mark.parametrize("flags, says", [
    (["--rollout-workers", "0"], "--rollout-workers 0"),
    (["--rollout-workers", "2", "--scheduler", "tcp://127.0.0.1:8786"], "drop one"),
    (["--scheduler", "tcp://127.0.0.1"], "cannot connect"),
])
def test_bad_values_are_one_line_and_exit_2_before_any_solve(tmp_path, capsys, flags, says):
    argv = ["run", "integrator2d", "--solvers", "grid", "--grid", "21", *flags,
            "--results", str(tmp_path / "results"), "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0]
    assert not (tmp_path / "run").exists() and not (tmp_path / "results").exists()
