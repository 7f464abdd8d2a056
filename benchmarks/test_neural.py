"""The network's costs on Air3D: a training step, and the network sampled on a grid.

* training step: the profile's model and sampler, mid-curriculum (the full time window),
  one Adam step (small: the ``quick`` profile, 3 x 128 on 5,000 points; paper: the
  ``paper`` profile, 4 x 512 on 65,000). Its FLOPs are counted as 3 x (forward + input
  gradient) per point: the backward pass through both costs about twice their forward.
  ``benchmarks/bench_neural_step.py`` stays for what a suite cannot do in one process:
  the step with and without the allocator setting (each in a fresh process).
* network on the grid: V of a 3 x 512 DeepReach network at every node of an n^3 grid at
  T/2 and T, what ``reachbench run ... --checkpoint`` does before scoring (small: 25^3;
  paper: 101^3). Forward passes only.
"""

from __future__ import annotations

import numpy as np

from conftest import layer_shapes
from rates import flops_per_state

TRAIN = {"small": ("quick", 5, 10), "paper": ("paper", 3, 2)}  # profile, rounds, warm-up
ON_GRID = {"small": (25, 3), "paper": (101, 1)}  # nodes per axis, rounds


def test_training_step(benchmark, size, flops_recorder, tmp_path):
    import torch

    import neural
    from neural.training.trainer import _Run
    from reachbench.core.systems import make_system

    profile, rounds, warmup = TRAIN[size]
    system = make_system("air3d")
    config = neural.resolve_profile(profile)
    run = _Run(system, "brt", config, tmp_path, 0, torch.device("cpu"), {})
    run.step = config.total_steps // 2  # mid-curriculum: the full time window
    benchmark.pedantic(run._one_step, rounds=rounds, iterations=1, warmup_rounds=warmup)
    shapes = [tuple(p.shape) for p in run.model.parameters() if p.ndim == 2]
    benchmark.extra_info.update(profile=profile, points=config.points,
                                layers=[list(s) for s in shapes])
    flops_recorder(3 * flops_per_state(shapes) * config.points)


def test_network_on_grid(benchmark, size, yardstick, flops_recorder, checkpoint_3x512):
    import torch

    import neural
    from neural.inference import NeuralValue
    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system

    n, rounds = ON_GRID[size]
    system = make_system("air3d")
    nv = NeuralValue(neural.load_deepreach(checkpoint_3x512, system),
                     threads=yardstick["threads"])
    grid = Grid.for_system(system, n)
    times = np.array([system.horizon / 2, system.horizon])
    vf = benchmark.pedantic(nv.on_grid, args=(grid, times), rounds=rounds, iterations=1,
                            warmup_rounds=1 if size == "small" else 0)
    assert np.isfinite(vf.values).all()
    shapes = layer_shapes(torch.load(checkpoint_3x512, weights_only=True))
    forward = sum(2 * o * i for o, i in shapes)
    benchmark.extra_info.update(grid=n, times=len(times), layers=[list(s) for s in shapes])
    flops_recorder(forward * int(np.prod(grid.shape)) * len(times))
