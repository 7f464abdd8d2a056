"""The rollout suite (issue 27): a rollout step against its FLOP bound, and reachbench's
verification against the peer verifier, DeepReach's own loop, on the same states.

* ``test_rollout_step``: one Euler step of a 3 x 512 sine network is
  ``NeuralValue.gradient`` over the live states (what ``simulate`` calls). Its microseconds
  per state-step are held against the sgemm-bound time measured a moment before in the same
  process (:func:`rates.sgemm_gflops`, :func:`rates.flops_per_state`), on 1 and 2 threads;
  goal: within 1.2x.
* ``test_verification_against_the_peer``: the states the model marks safe among uniform
  draws, rolled out by reachbench (``simulate``: raw queries, early stop) and by
  :func:`deepreach_loop.time_rollout` (autograd with the graph kept at every step, every
  state to the end, the whole batch at once, float32), one thread, process CPU time;
  the ratio per simulated step and per verification; goal: the verification >= 4x.

The model is the published 9-D run folder (``../shared/models/deepreach-verification/
multivehiclecollisionavoidtube``, or the folder ``$DEEPREACH_RUN`` names), else a synthetic
Dubins3D 3 x 512 run folder (the cost does not depend on the weights). ``--size small``
(the default; benchmarks/conftest.py's option): 300 states, T = 0.25; ``--size paper``: 5,000 uniform states of the
9-D model, T = 1, dt 0.0025 (the issue's measurement)::

    OMP_NUM_THREADS=1 pytest benchmarks/test_peer_verifier.py --benchmark-enable -p no:cacheprovider

Every ratio, the load and the machine go into the benchmark's ``extra_info``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

import deepreach_loop  # noqa: E402  (benchmarks/ is on sys.path: pytest's rootdir insert)
from rates import flops_per_state, machine_info, sgemm_gflops  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
RUN_9D = Path(os.environ.get("DEEPREACH_RUN") or ROOT / ".." / "shared" / "models" /
              "deepreach-verification" / "multivehiclecollisionavoidtube")
SIZES = {"small": {"states": 300, "horizon": 0.25, "step_states": 4096},
         "paper": {"states": 5000, "horizon": 1.0, "step_states": 16_384}}
DT = 0.0025


@pytest.fixture(scope="session")
def sized(size) -> dict:
    """This suite's numbers for ``--size`` (benchmarks/conftest.py's ``size``)."""
    return {"name": size, **SIZES[size]}


@pytest.fixture(scope="module")
def run_folder(sized, tmp_path_factory) -> Path:
    """At the paper size the published 9-D run folder (when it is there), else a synthetic
    3 x 512 Dubins3D one: always at the small size, so that CI's compare against the committed
    baseline holds the same model whether or not ``../shared`` exists."""
    if sized["name"] == "paper" and RUN_9D.is_dir():
        return RUN_9D
    return deepreach_loop.synthetic_run_folder(tmp_path_factory.mktemp("run") / "dubins3d")


@pytest.fixture(scope="module")
def loaded(run_folder):
    """``(system, model, shapes)`` of the run folder as reachbench loads it."""
    from neural.io.deepreach.folder import load_run_folder
    from reachbench.core.systems import make_system

    run = load_run_folder(run_folder)
    shapes = [tuple(layer.weight.shape) for layer in run.model.net.linears]
    return make_system(run.system_name, run.overrides), run.model, shapes


def _cpu_sgemm(threads: int) -> float:
    """The sgemm rate in GFLOP per CPU second (comparable with process CPU times)."""
    return sgemm_gflops(threads, clock=time.process_time)


def _best(fn, repeats: int) -> tuple[float, float]:
    """Best wall and process-CPU seconds of ``fn()``."""
    fn()  # warm-up
    wall, cpu = [], []
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(wall), min(cpu)


@pytest.mark.parametrize("threads", [1, 2])
def test_rollout_step(benchmark, sized, loaded, threads):
    from neural.inference import NeuralValue

    size = sized
    system, model, shapes = loaded
    n = size["step_states"]
    x = np.random.default_rng(0).uniform(system.domain.lo, system.domain.hi,
                                         (n, system.state_dim))
    nv = NeuralValue(model, threads=threads)
    tau = 0.5 * system.horizon
    flops = flops_per_state(shapes)
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        rate = sgemm_gflops(threads)
        bound_wall = 1e6 * flops / (rate * 1e9)
        bound_cpu = 1e6 * flops / (_cpu_sgemm(threads) * 1e9)
        wall, cpu = _best(lambda: nv.gradient(x, tau), 3)
        benchmark.pedantic(nv.gradient, args=(x, tau), rounds=3, iterations=1, warmup_rounds=1)
    finally:
        torch.set_num_threads(before)
    step_wall, step_cpu = 1e6 * wall / n, 1e6 * cpu / n
    benchmark.extra_info.update({
        "size": size["name"], "threads": threads, "layers": shapes, "states": n,
        "flops_per_state_step": flops,
        "us_per_state_step_wall": step_wall, "us_per_state_step_cpu": step_cpu,
        "sgemm_bound_us_wall": bound_wall, "sgemm_bound_us_cpu": bound_cpu,
        "ratio_to_sgemm_wall": step_wall / bound_wall,
        "ratio_to_sgemm_cpu": step_cpu / bound_cpu, "goal_ratio": 1.2,
        # the columns every suite shares (tables.py, compare.py): this case's own threads
        "sgemm_gflops": rate, "x_sgemm_bound": step_wall / bound_wall,
        "machine": machine_info()})
    assert np.isfinite(step_wall) and step_wall > 0


def test_verification_against_the_peer(benchmark, sized, run_folder, loaded):
    from neural.inference import NeuralValue
    from reachbench.evaluation.rollouts.query import AsIs
    from reachbench.evaluation.rollouts.sampling import marked, sample_uniform
    from reachbench.evaluation.rollouts.simulation import simulate

    size = sized
    system, model, shapes = loaded
    horizon = size["horizon"]
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        bound_cpu = 1e6 * flops_per_state(shapes) / (_cpu_sgemm(1) * 1e9)
        ctrl = AsIs(NeuralValue(model, threads=1))
        x = sample_uniform(system, size["states"], np.random.default_rng(0))
        x0 = x[marked(ctrl.value(x, horizon))]  # the states both verifiers roll out
        out = {}

        def ours():
            c0 = time.process_time()
            out["res"] = simulate(system, x0, ctrl, ctrl, horizon=horizon, dt=DT,
                                  early_stop=True)
            out["cpu"] = time.process_time() - c0

        benchmark.pedantic(ours, rounds=1, iterations=1)
        res, cpu = out["res"], out["cpu"]
        peer = deepreach_loop.time_rollout(deepreach_loop.load_run(run_folder), x0, dt=DT,
                                           horizon=horizon, threads=1)
    finally:
        torch.set_num_threads(before)
    simulated = int(res.steps_simulated.sum())
    ours_step = 1e6 * cpu / simulated
    peer_step = 1e6 * peer["cpu_s"] / peer["state_steps"]
    peer_bad = np.isin(peer["result"]["outcome"], ("violated", "failed"))
    benchmark.extra_info.update({
        "size": size["name"], "model": str(run_folder.name), "threads": 1, "dt": DT,
        "horizon": horizon, "uniform_states": size["states"], "marked_states": len(x0),
        "ours_cpu_s": cpu, "peer_cpu_s": peer["cpu_s"], "peer_wall_s": peer["wall_s"],
        "steps_simulated_share": simulated / peer["state_steps"],
        "ours_us_per_simulated_step": ours_step, "peer_us_per_state_step": peer_step,
        "sgemm_bound_us_cpu": bound_cpu, "ours_step_ratio_to_sgemm": ours_step / bound_cpu,
        "peer_step_ratio_to_sgemm": peer_step / bound_cpu,
        "ratio_per_step": peer_step / ours_step, "ratio_per_verification": peer["cpu_s"] / cpu,
        "goal_ratio_per_verification": 4.0,
        "x_sgemm_bound": ours_step / bound_cpu, "x_peer": peer["cpu_s"] / cpu,
        "failures_ours": int(res.failed.sum()), "failures_peer": int(peer_bad.sum()),
        "verdict_disagreements": int((res.failed != peer_bad).sum()),
        "machine": machine_info()})
    assert len(x0) > 0 and simulated > 0
