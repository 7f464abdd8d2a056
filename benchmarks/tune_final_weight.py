"""Tuning study: the ``quick`` profile's weight of negative residuals after the curriculum.

Trains the profile once up to the end of its curriculum (``negative_weight_until``),
keeps that checkpoint, then finishes one branch per final weight from it (each branch
is exactly the run the profile with that ``negative_weight_final`` would make: the
sampler and the schedules are functions of the step). Every finished network is scored
at tau = T against the 101^3 ``very_high`` grid solution, with the value clamped to
``min(V, l)`` (what a run reports) and as is, and its controller is rolled out from the
states it marks safe against the reference's worst-case pursuer, the way the example
run does. The last column repeats the rollouts with the gradient of the clamped
function (grad l where ``min(V, l)`` binds), to show why :class:`neural.NeuralValue`
clamps values only.

    python benchmarks/tune_final_weight.py --weights 2.5,2.0,1.5 --json tune.json

Results: reports/BENCHMARKS.md, "Final weight, clamp and controller".
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_neural_air3d import ground_truth, scores  # noqa: E402


class _Stop(Exception):
    pass


def _trunk(system, config, workdir: Path, threads: int) -> Path:
    """Train to the end of the curriculum once; the checkpoint there (cached in workdir)."""
    import neural

    split = round(config.negative_weight_until * config.total_steps)
    saved = workdir / f"checkpoint-{split}.pt"
    if saved.exists():
        return saved
    trunk = workdir / "trunk"
    shutil.rmtree(trunk, ignore_errors=True)
    trunk.mkdir(parents=True)

    def on_step(step, model):
        if step == split:
            shutil.copyfile(trunk / "checkpoint.pt", saved)
            raise _Stop

    try:
        neural.train(system, config.replace({"checkpoint_every": split}), trunk, seed=0,
                     threads=threads, on_step=on_step)
    except _Stop:
        pass
    return saved


def _branch(system, config, start: Path, workdir: Path, threads: int):
    """Finish the run from ``start`` with ``config``: a model and its training seconds."""
    import torch

    import neural

    shutil.rmtree(workdir, ignore_errors=True)
    workdir.mkdir(parents=True)
    state = torch.load(start, weights_only=True)
    state["config"]["training"] = config.to_dict()  # same run up to here: only the tail differs
    torch.save(state, workdir / "checkpoint.pt")
    result = neural.train(system, config, workdir, seed=0, threads=threads, resume=True)
    return result.model, result.training_time


class _ClampedGradient:
    """The controller of the clamped function: grad l wherever min(V, l) binds."""

    def __init__(self, nv):
        self.nv, self.system = nv, nv.system

    def value(self, x, tau, outside="nan"):
        return self.nv.value(x, tau, outside=outside)

    def gradient(self, x, tau, outside="clamp"):
        v, _, p = self.nv.derivatives(x, tau, outside=outside)
        x = np.asarray(x, dtype=float)
        h = 1e-6
        bound = self.system.target(tuple(x.T), np)
        grad_l = np.stack([(self.system.target(tuple((x + h * e).T), np)
                            - self.system.target(tuple((x - h * e).T), np)) / (2 * h)
                           for e in np.eye(x.shape[1])], axis=1)
        return np.where((bound < v)[:, None], grad_l, p)


def _rollouts(system, controller, reference, n: int, horizon: float) -> dict:
    from reachbench.evaluation.rollouts.sampling import sample_marked_safe
    from reachbench.evaluation.rollouts.simulation import simulate
    from reachbench.evaluation.certify.statistics import clopper_pearson_upper

    x0, _, _ = sample_marked_safe(system, controller, n, horizon, np.random.default_rng(0))
    res = simulate(system, x0, controller, reference, horizon=horizon, dt=0.0025,
                   progress=False)
    truly_unsafe = reference.value(x0[res.violated], horizon, outside="clamp") <= 0
    return {"violations": res.violations, "marked_safe": res.n,
            "ucb_pct": 100 * clopper_pearson_upper(res.violations, res.n),
            "truly_unsafe": int(truly_unsafe.sum())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--weights", default="2.5,2.0,1.5", help="final weights, comma-separated")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--samples", type=int, default=29632, help="marked-safe rollout states")
    p.add_argument("--workdir", type=Path, default=Path("results/tune-final-weight"))
    p.add_argument("--results", type=Path, default=Path("results"))
    p.add_argument("--json", type=Path, default=None)
    args = p.parse_args(argv)

    import torch

    import neural
    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system

    torch.set_num_threads(args.threads)
    system = make_system("air3d")
    grid = Grid.for_system(system, 101)
    reference = ground_truth(system, grid, args.results)
    base = neural.resolve_profile("quick")
    start = _trunk(system, base, args.workdir, args.threads)
    rows = []
    for w in (float(v) for v in args.weights.split(",")):
        config = base.replace({"negative_weight_final": w})
        model, seconds = _branch(system, config, start, args.workdir / f"w{w:g}", args.threads)
        clamped, raw = neural.NeuralValue(model), neural.NeuralValue(model, project=False)
        row = {"final_weight": w, "training_time_s": seconds}
        for tag, nv in (("clamped", clamped), ("unclamped", raw)):
            s = scores(reference.final, nv.on_grid(grid, [system.horizon]).final)
            row[tag] = {k: s[k] for k in ("mse", "volume_error_pct", "false_safe_pct",
                                          "false_unsafe_pct")}
        started = time.perf_counter()
        row["rollouts"] = _rollouts(system, clamped, reference, args.samples, system.horizon)
        row["rollouts_clamped_gradient"] = _rollouts(system, _ClampedGradient(clamped),
                                                     reference, args.samples, system.horizon)
        row["rollout_time_s"] = time.perf_counter() - started
        rows.append(row)
        c, r = row["clamped"], row["rollouts"]
        print(f"w={w:g}: MSE {c['mse']:.3g}, volume error {c['volume_error_pct']:.3f} % "
              f"(false-safe {c['false_safe_pct']:.3f} %), violations {r['violations']} / "
              f"{r['marked_safe']} (UCB {r['ucb_pct']:.3f} %, {r['truly_unsafe']} truly unsafe), "
              f"with grad l where clamped {row['rollouts_clamped_gradient']['violations']}",
              flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
