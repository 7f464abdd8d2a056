"""The sweep engine: a tiny Air3D sweep's cells on a LocalCluster of one-thread workers.

Times :func:`reachbench.sweeps.engine.run` over freshly planned cells (every round a new
sweep folder, so nothing is skipped as finished) of the ``ci`` profile. The shared grid
reference is solved in the warm-up and read from the cache afterwards, the cluster is
started once outside the timing: what is timed is the engine (scheduling, transfers, the
shared reference's lookup) and the cells. small: 2 grid-only cells on 21^3 with 2
workers, so nearly all of it is the engine and a run's own bookkeeping (scoring, the
folder, the manifest); paper: 4 grid and neural cells on 51^3 with 400 training steps,
a few rollouts each.
``benchmarks/bench_sweep.py`` stays for what it does apart: it reads a finished sweep
folder and sets its wall time against the same cells run one after another here.
"""

from __future__ import annotations

import itertools

import pytest

SPEC = """
system = "air3d"
solvers = {solvers}
[options]
profile = "ci"
grid = {grid}
times = 3
steps = {steps}
rollout_samples = 20
rollout_rounds = 0
rollout_dt = 0.01
[parameters]
activation = {activations}
seed = {seeds}
"""
SIZE = {"small": (["grid"], 21, 30, ["sine", "relu"], [0], 2),
        "paper": (["grid", "neural"], 51, 400, ["sine", "relu"], [0, 1], 1)}  # ..., rounds
WORKERS = 2


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("dask.distributed", reason="the sweep engine runs on dask")
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=WORKERS, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=50) as c:
        yield c


def test_sweep_engine(benchmark, size, cluster, tmp_path):
    from reachbench.cli.run import run_command
    from reachbench.sweeps import cells, engine
    from reachbench.sweeps.spec import load

    solvers, grid, steps, activations, seeds, rounds = SIZE[size]
    spec_path = tmp_path / "bench.toml"
    text = SPEC.format(solvers=solvers, grid=grid, steps=steps, activations=activations,
                       seeds=seeds)
    spec_path.write_text(text.replace("'", '"'))  # Python's list repr -> TOML strings
    spec, command, results = load(spec_path), run_command(), tmp_path / "results"
    folders = (tmp_path / f"sweep-{i}" for i in itertools.count())

    def setup():
        out = next(folders)
        return (cells.plan(spec, out, results, command), out), {"scheduler":
                                                                cluster.scheduler_address,
                                                                "bar": False}

    done = benchmark.pedantic(engine.run, setup=setup, rounds=rounds, warmup_rounds=1)
    assert all(r.status == "finished" for r in done), [(r.name, r.status) for r in done]
    benchmark.extra_info.update(cells=len(done), workers=WORKERS, solvers=solvers, grid=grid,
                                steps=steps)
