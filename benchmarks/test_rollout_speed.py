"""Closed-loop Air3D rollouts over T = 1: the grid's own controller, and a 3 x 512 network's.

* grid controller: marked-safe states of the WENO5 grid solution rolled out with control
  and disturbance both from the grid value function (the fused two-slice numba gradient
  kernel), forward Euler at dt = 0.0025 (small: 5,000 states from 21^3; paper: 100,000
  from 101^3, the old target of 100k in 60 s). numba's compile is kept out (a warm-up).
* 3 x 512 round: one scenario round of a DeepReach-layout 3 x 512 network, the states it
  marks safe rolled out against the grid reference's worst-case pursuer with early stop
  (small: 256 states at dt = 0.01 against 21^3; paper: 29,632 at dt = 0.0025 against
  101^3, what a δ-level round of the published Air3D checkpoint costs). Its FLOPs are the
  state-steps simulated x (forward + input gradient): ``x_sgemm_bound`` says how far a
  round is from the matmuls alone. ``benchmarks/bench_verify_checkpoint.py`` times the same
  round for a real checkpoint given by path (a trained network stops early elsewhere).

The grid solutions come from (or go to) the results cache (``results_dir``).
"""

from __future__ import annotations

import numpy as np

from bench_verify_checkpoint import reference
from conftest import layer_shapes
from rates import flops_per_state

GRID_CONTROLLER = {"small": (21, 5_000, 3), "paper": (101, 100_000, 1)}  # grid, states, rounds
ROUND = {"small": (21, 256, 0.01, 3), "paper": (101, 29_632, 0.0025, 1)}  # ... dt, rounds


def test_rollouts_grid_controller(benchmark, size, results_dir):
    from reachbench.evaluation.rollouts.sampling import sample_marked_safe
    from reachbench.evaluation.rollouts.simulation import simulate

    n, states, rounds = GRID_CONTROLLER[size]
    system, vf = reference(n, "very_high", 11, results_dir)
    x0, _, _ = sample_marked_safe(system, vf, states, vf.horizon, np.random.default_rng(0))
    simulate(system, x0[:100], vf, vf, horizon=vf.horizon, dt=0.1)  # compile the kernels
    dt = 0.0025
    res = benchmark.pedantic(simulate, args=(system, x0, vf, vf),
                             kwargs={"horizon": vf.horizon, "dt": dt},
                             rounds=rounds, iterations=1)
    benchmark.extra_info.update(grid=n, states=int(res.n), dt=dt, steps=round(vf.horizon / dt),
                                violations=int(res.violations))


def test_rollouts_3x512_round(benchmark, size, yardstick, results_dir, flops_recorder,
                              checkpoint_3x512):
    import torch

    import neural
    from neural.inference import NeuralValue
    from reachbench.evaluation.rollouts.sampling import sample_marked
    from reachbench.evaluation.rollouts.simulation import simulate

    n, states, dt, rounds = ROUND[size]
    system, ref = reference(n, "very_high", 11, results_dir)
    nv = NeuralValue(neural.load_deepreach(checkpoint_3x512, system),
                     threads=yardstick["threads"])
    x0, _, _ = sample_marked(system, nv, states, system.horizon, np.random.default_rng(0),
                             sense="avoid")
    result = benchmark.pedantic(simulate, args=(system, x0, nv, ref),
                                kwargs={"horizon": system.horizon, "dt": dt,
                                        "early_stop": True},
                                rounds=rounds, iterations=1,
                                warmup_rounds=1 if size == "small" else 0)
    steps = int(np.sum(result.steps_simulated))
    shapes = layer_shapes(torch.load(checkpoint_3x512, weights_only=True))
    benchmark.extra_info.update(grid=n, states=int(x0.shape[0]), dt=dt, state_steps=steps,
                                steps_simulated_pct=100 * steps / (x0.shape[0]
                                                                   * round(system.horizon / dt)),
                                failed=int(np.sum(result.failed)))
    flops_recorder(flops_per_state(shapes) * steps)
