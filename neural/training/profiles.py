"""The named training profiles: ``quick`` (CPU, minutes), ``paper`` (GPU) and ``ci``."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

from reachbench.core.errors import UsageError

from .config import TrainingConfig

PROFILES: dict[str, TrainingConfig] = {
    # Tuned on Air3D with 2 CPU threads (reports/BENCHMARKS.md, "Neural solver"): a
    # 3 x 128 sine net, the exact form, 5k uniform points a step, 12k steps with the
    # curriculum over the first 70 % (to 1.1 T), Adam 1e-4 with a cosine decay over the
    # last half, and negative residuals weighted 4x (1.5x once the curriculum is done):
    # the weight removes the spurious BRT "tails" a symmetric loss leaves; the lighter
    # final weight trades false-safe volume (and rollout violations) for false-unsafe.
    # A reach (or reach-avoid) problem keeps the 4x to the end (reach_weight_final): a
    # lighter weight lowers V there too, which grows the reach set, towards false-reach.
    # On dubins3d reach (sweep-profile screens against the 101^3 grid) false-reach fell
    # 0.166 -> 0.089 -> 0.039 % of the domain with the final weight 1.5 -> 2.5 -> 4, the
    # rollout failures 46 -> 24 -> 12 of 5,000 (issue 19, BENCHMARKS).
    "quick": TrainingConfig(
        steps=12000, curriculum_fraction=0.7, time_margin=0.1, lr=1e-4, lr_schedule="cosine",
        lr_decay_fraction=0.5, lr_final_ratio=0.05, negative_weight=4.0,
        negative_weight_until=0.7, negative_weight_final=1.5, reach_weight_final=4.0),
    # The DeepReach paper (Sec. V-A): 3 hidden 512-wide layers in DeepReach's count
    # (4 sine layers), 65k points a step, 10k pretraining + 100k curriculum steps,
    # Adam at lr 1e-4 (the paper's text; the released code used 2e-5), the vanilla
    # form with 10k of the 65k points at tau = 0 and the boundary and PDE terms
    # weighted as the master code does (PDE weight 65000 / (10000 * 65000 / 1500)).
    "paper": TrainingConfig(
        width=512, depth=4, form="vanilla", periodic_encoding="scale", angle_alpha=1.2,
        points=65000, tau0_fraction=10000 / 65000, pretrain_steps=10000, steps=100000,
        curriculum_fraction=1.0, lr=1e-4, lr_schedule="constant", pde_weight=0.15,
        checkpoint_every=1000, log_every=100),
    # Seconds, for tests and smoke runs.
    "ci": TrainingConfig(width=32, depth=2, points=512, steps=200, curriculum_fraction=0.8,
                         lr=1e-3, checkpoint_every=50, log_every=10),
    # One cell of a CPU sweep (reachbench sweep; the activation study of
    # reports/examples/activation-sweep): quick's network and schedule with 2,000 points
    # a step and 4,000 steps (a third of each). Measured: 372 s a cell (training 337 s)
    # with two one-thread workers alone on 2 cores, so 20 cells take about 62 minutes,
    # inside the 90 (reports/BENCHMARKS.md, "Sweeps"). Less accurate than
    # quick: compare settings with it.
    "sweep": TrainingConfig(
        points=2000, steps=4000, curriculum_fraction=0.7, time_margin=0.1, lr=1e-4,
        lr_schedule="cosine", lr_decay_fraction=0.5, lr_final_ratio=0.05, negative_weight=4.0,
        negative_weight_until=0.7, negative_weight_final=1.5, reach_weight_final=4.0,
        checkpoint_every=1000),
}


#: Per-system refinements of a profile, ``(profile, system name) -> settings``: a
#: profile tuned on Air3D is a poor fit for a 9-D game. Each entry is measured (the
#: benchmark that chose it is named beside it); a profile without an entry for a
#: system is used as it is.
SYSTEM_PROFILES: dict[tuple[str, str], dict] = {
    # The three-vehicle game (DeepReach Sec. V-C): the paper's schedule, 60k pretraining
    # + 100k curriculum steps, "training hyperparameters same as Sec. V-A" (the paper
    # profile's 3 x 512 net and 65k points). Taken from the paper, not tuned here (a GPU
    # job; the paper reports 20 hours).
    ("paper", "collision9d"): {"pretrain_steps": 60000, "steps": 100000},
    # No ("quick", "collision9d") entry: quick as it is measured best on the 9-D game so
    # far. A warm start from the pairwise bound (prior_steps=2000, curriculum 0.2, then
    # 4,000 of 6,000 PDE steps) left twice the certainly false-safe volume of quick's 12k
    # PDE steps (reports/BENCHMARKS.md, "The 9-D three-vehicle game, second session").
    # The 10-D narrow passage (issue 12): quick's 3 x 128 net and loss, started like the
    # 9-D game from its bound (2,000 warm-start steps fitting the single-car values
    # max(V_car1, V_car2); run with --reference single-car, the default) with a short
    # curriculum, then 7,000 PDE steps of 6,000 points. Sized by a timing: 0.44 s a PDE
    # step of 8,000 points on one thread sharing 2 cores with two others (the cost grows
    # with the points and the 10 input derivatives), so about 45 minutes there, within the
    # 60-minute budget. Measured in reports/BENCHMARKS.md.
    ("quick", "narrowpassage10d"): {"points": 6000, "steps": 7000, "prior_steps": 2000,
                                    "curriculum_fraction": 0.2},
    # The paper's schedule for Sec. V-D (60k pretraining + 100k, 3 x 512): a GPU job
    # (the paper reports 25 hours).
    ("paper", "narrowpassage10d"): {"pretrain_steps": 60000, "steps": 100000},
}


def resolve(profile: str, overrides: Mapping[str, str] | None = None,
            system: str | None = None) -> TrainingConfig:
    """The configuration of ``profile`` with ``--neural-set`` overrides applied.

    ``system`` (a registered system's name) applies that system's refinement of the
    profile (:data:`SYSTEM_PROFILES`) before the overrides.

    Raises
    ------
    UsageError
        For an unknown profile, setting name or value.
    """
    if profile not in PROFILES:
        raise UsageError(f"--profile {profile!r}: choose from {', '.join(PROFILES)}")
    base = PROFILES[profile]
    refinement = SYSTEM_PROFILES.get((profile, system or ""))
    if refinement:
        base = dataclasses.replace(base, **refinement)
    return base.replace(dict(overrides or {}))
