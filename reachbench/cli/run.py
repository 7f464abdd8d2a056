"""``reachbench run`` and ``reachbench verify``: their flags and how they become a run.

The request itself is built by :func:`reachbench.harness.request.build_request`, the
path :func:`reachbench.verify` takes too.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from reachbench.core.errors import UsageError

ACCURACIES = ("low", "medium", "high", "very_high")
PROFILES = ("quick", "paper", "ci", "sweep")

EPILOG_VERIFY = """examples:
  reachbench verify ../shared/models/deepreach-verification/dubins3dexpertavoidtube
  reachbench verify RUN_DIR --checkpoint-epoch 4000 --grid 51
"""

EPILOG_RUN = """examples:
  reachbench run air3d --solvers grid,neural
  reachbench run air3d --solvers grid --grid 101 --accuracy very_high --horizon 1.0 --out runs/air3d
  reachbench run integrator2d --set u_max=2 --set d_max=0.5 --grid 201 --accuracy low
"""


def add_run(sub, verify: bool = False) -> None:
    """``run``'s parser; ``verify=True``: ``verify RUN_DIR``'s, with the same options."""
    if verify:
        p = sub.add_parser(
            "verify", help="verify a DeepReach run folder (the system is read from it)",
            description="Verify the model of a DeepReach run folder: the same run as "
                        "`reachbench run SYSTEM --solvers grid,neural --checkpoint RUN_DIR`, "
                        "with SYSTEM and its parameters read from RUN_DIR/orig_opt.pickle "
                        "(--solvers neural with the system's bound or projection where no "
                        "grid fits). Takes every option of `run`.",
            epilog=EPILOG_VERIFY, formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("run_dir", type=Path, metavar="RUN_DIR",
                       help="a DeepReach run folder (orig_opt.pickle, training/checkpoints/), "
                            "or a .pth file in its training/checkpoints")
    else:
        p = sub.add_parser(
            "run", help="solve a system with one or more solvers and write a run folder",
            description="Solve SYSTEM with the chosen solvers and write a run folder: value "
                        "files, figures, metrics.csv and manifest.json.",
            epilog=EPILOG_RUN, formatter_class=argparse.RawDescriptionHelpFormatter)
        p.add_argument("system", help="system name (see `reachbench list systems`), or your "
                                      "own as FILE.py:CLASS or MODULE:CLASS")
    p.add_argument("--solvers", default=None if verify else "grid",
                   help="comma-separated solvers, e.g. grid,neural. Default: "
                        + ("grid,neural up to 3-D, else neural" if verify else "%(default)r"))
    p.add_argument("--grid", default="101", metavar="N[,N...]",
                   help="nodes per axis: one number for every axis or one per axis. Default: %(default)r")
    p.add_argument("--accuracy", choices=ACCURACIES, default="very_high",
                   help="grid scheme preset: low=first/RK1, medium=ENO2/RK2, high=WENO3/RK3, "
                        "very_high=WENO5/RK3. Default: %(default)r")
    p.add_argument("--horizon", type=float, default=None,
                   help="time horizon T (default: the system's)")
    p.add_argument("--times", type=int, default=11,
                   help="number of equally spaced saved times in [0, T]. Default: %(default)r")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a system parameter (repeatable), e.g. --set omega_max=2.5")
    p.add_argument("--problem", choices=("brt", "brs", "brat"), default=None,
                   help="BRT (clamp with the target), BRS (no clamp) or BRAT (needs an obstacle); "
                        "default: the system's")
    p.add_argument("--out", default=None,
                   help="run folder: a new path or an empty folder (default: "
                        "RESULTS/runs/SYSTEM-YYYYmmdd-HHMMSS-xxxxxx)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an existing run folder at --out (only one written by "
                        "`reachbench run`, holding nothing else)")
    p.add_argument("--results", default=None,
                   help="results folder holding the cache (default: $REACHBENCH_RESULTS or ./results)")
    p.add_argument("--no-cache", action="store_true", help="neither read nor write cached results")
    g = p.add_argument_group("grid solver")
    g.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                   help="working precision. Default: %(default)r")
    g.add_argument("--dissipation", choices=("global", "local"), default="global",
                   help="Lax-Friedrichs dissipation bound. Default: %(default)r")
    g.add_argument("--cfl", type=float, default=0.75, help="CFL number. Default: %(default)r")
    g.add_argument("--save", choices=("all", "last"), default="all",
                   help="keep the values at every saved time or only at the horizon. Default: %(default)r")
    g.add_argument("--threads", type=int, default=None,
                   help="CPU threads for numba and torch (default: all cores)")
    g.add_argument("--max-steps", type=int, default=None, metavar="N",
                   help="refuse a solve whose CFL rule needs more time steps than this "
                        "(the estimate comes with the refusal). Default: 100000")
    n = p.add_argument_group("neural solver")
    n.add_argument("--profile", choices=PROFILES, default="quick",
                   help="training profile: quick (CPU, minutes), paper (GPU), ci (seconds), "
                        "sweep (a cell of a CPU sweep, a few minutes on one core). "
                        "Default: %(default)r")
    n.add_argument("--device", default="cpu", help="torch device, cpu or cuda. Default: %(default)r")
    n.add_argument("--seed", type=_seed, default=0,
                   help="seed of the training (0 <= SEED < 2**63). Default: %(default)r")
    n.add_argument("--resume", action="store_true", help="continue an interrupted training run")
    n.add_argument("--max-point-steps", type=int, default=None, metavar="N",
                   help="refuse a training whose steps x points exceed this (the estimate "
                        "comes with the refusal). Default: 1e11")
    if not verify:
        n.add_argument("--checkpoint", type=Path, default=None,
                       help="evaluate this trained model instead of training one: a model.pt, "
                            "a DeepReach .pth, or a DeepReach run folder (system parameters, "
                            "network and normalisation read from its orig_opt.pickle)")
    n.add_argument("--checkpoint-format", choices=("native", "deepreach"), default=None,
                   help="layout of --checkpoint. Default: deepreach for a DeepReach run folder "
                        "(or a .pth in one), else native")
    n.add_argument("--checkpoint-epoch", type=int, default=None, metavar="N",
                   help="a DeepReach run folder's training/checkpoints/model_epoch_NNNN.pth "
                        "instead of model_final.pth")
    n.add_argument("--projection", choices=("auto", "on", "off"), default="auto",
                   help="clamp the network's V like the grid's solution, min(V, l) for a BRT "
                        "(max(min(V, l), g) for a BRAT), a bound the exact value obeys; auto: "
                        "on for models trained here, off for --checkpoint-format deepreach "
                        "(judged as DeepReach's code would use it). Default: %(default)r")
    n.add_argument("--neural-set", action="append", default=[], metavar="NAME=VALUE",
                   help="override a training setting of the profile (repeatable), e.g. --neural-set steps=5000")
    n.add_argument("--deepreach-angle-alpha", type=float, default=None, metavar="A",
                   help="DeepReach checkpoint: headings enter as angle/(A*pi). Default: 1.2")
    n.add_argument("--deepreach-value-scale", type=float, default=None, metavar="S",
                   help="DeepReach checkpoint: V = S*out + offset (value_var/value_normto). Default: 25")
    n.add_argument("--deepreach-value-offset", type=float, default=None, metavar="O",
                   help="DeepReach checkpoint: value_mean. Default: 0.25")
    n.add_argument("--deepreach-tmin", type=float, default=None, metavar="T",
                   help="DeepReach checkpoint: start of its time range. Default: 0")
    n.add_argument("--deepreach-tmax", type=float, default=None, metavar="T",
                   help="DeepReach checkpoint: end of its time range (tMax). Default: 1.1")
    n.add_argument("--deepreach-form", choices=("vanilla", "exact"), default=None,
                   help="DeepReach checkpoint: value form, vanilla (master) or exact "
                        "(V = l + S*t*out). Default: vanilla")
    e = p.add_argument_group("reference and evaluation set")
    e.add_argument("--reference", default=None, metavar="NAME",
                   help="what the solvers are scored against: a solver of the run (exact: grid, "
                        "hj, neural), a projection of the system (collision6d: "
                        "air3d-projection), a bound (collision9d: pairwise; narrowpassage10d: "
                        "single-car), or none. Default: grid when it runs, else the "
                        "system's projection, else its bound")
    e.add_argument("--reference-grid", type=int, default=None, metavar="N",
                   help="nodes per axis of a projection reference's grid. Default: --grid")
    e.add_argument("--reference-check", choices=("auto", "on", "off"), default="auto",
                   help="estimate the grid reference's own error from a solve on 2/3 of its "
                        "nodes per axis (Richardson, cached); auto: on for grid references. "
                        "Default: %(default)r")
    e.add_argument("--score-finite-part", action="store_true",
                   help="score a solver that is NaN or infinite on part of the evaluation set "
                        "on the rest, labelled partial (default: such a solver is refused, "
                        "exit 3)")
    e.add_argument("--eval-samples", type=int, default=None, metavar="N",
                   help="score on N seeded uniform states instead of the grid's nodes. "
                        "Default: the nodes, or 200,000 states above 4-D or without a "
                        "reference on the run's grid")
    r = p.add_argument_group("rollout verification (the comparison after the solvers)")
    r.add_argument("--rollout-samples", type=int, default=None, metavar="N",
                   help="initial states marked safe to roll out per solver; 0 switches rollouts off. "
                        "Default: the scenario size N(eps, beta): 29,632 (paper: 75,683, ci: 409)")
    r.add_argument("--rollout-dt", type=float, default=None, metavar="DT",
                   help="forward-Euler step in seconds; T/DT must be an integer. Default: 0.0025")
    r.add_argument("--rollout-sampling", choices=("safe", "uniform"), default=None,
                   help="draw states the solver marks safe (safe) or roll out a uniform sample and "
                        "score its marked-safe part (uniform). Default: 'safe'")
    r.add_argument("--rollout-disturbance", choices=("reference", "own", "both"), default=None,
                   help="worst-case disturbance from the grid reference, from the solver's own "
                        "value function, or both. Default: 'reference'")
    r.add_argument("--rollout-box", type=float, default=None, metavar="SCALE",
                   help="the grid reference's worst-case disturbance also covers a box SCALE "
                        "times the domain's width (a second, coarser solve), so rollouts that "
                        "leave the domain stay verified; 1: the domain only. Default: 2")
    r.add_argument("--filter-margin", type=float, default=None, metavar="M",
                   help="systems with a nominal controller (narrowpassage10d): the safety "
                        "filter applies the solver's optimal input once V > -M, else the "
                        "nominal one. Default: 0.1")
    r.add_argument("--rollout-epsilon", type=float, default=None, metavar="EPS",
                   help="delta-level recovery: guaranteed violation rate. Default: 1e-3 (ci: 0.05)")
    r.add_argument("--rollout-beta", type=float, default=None, metavar="BETA",
                   help="delta-level recovery: confidence 1 - BETA. Default: 1e-6 (paper: 1e-16, ci: 1e-4)")
    r.add_argument("--rollout-rounds", type=int, default=None, metavar="R",
                   help="delta-level recovery: most rounds; 0 switches it off. Default: 5 (ci: 2)")
    r.add_argument("--delta-method", choices=("rounds", "one-pass"), default=None,
                   help="delta-level recovery: rounds of samples from the recovered set (a rate "
                        "within it) or one uniform pass (a share of the domain; avoid problems). "
                        "Default: 'rounds'")
    r.add_argument("--verification", choices=("icra2023", "l4dc2024"), default=None,
                   help="a paper's protocol as one bundle (explicit options that contradict it "
                        "are refused): icra2023, rounds at eps 1e-3, beta 1e-16 (N = 75,683), "
                        "then volumes on 1e6 uniform states and a mass-sampled violation rate; "
                        "l4dc2024, one uniform pass of N = 116,485 (--rollout-samples), beta "
                        "1e-16, k outliers (--outliers) -> certified eps, assured volume, the "
                        "eps-against-volume curve")
    r.add_argument("--outliers", type=int, default=None, metavar="K",
                   help="one pass: outliers allowed, fixed beforehand; eps is then certified "
                        "from the samples, beta and K. Default: 0 under l4dc2024")
    r.add_argument("--volume-samples", type=int, default=None, metavar="S",
                   help="--verification: uniform states of the volume estimates. Default: 1e6")
    r.add_argument("--mass-samples", type=int, default=None, metavar="M",
                   help="--verification icra2023: recovered states rolled out for the "
                        "mass-sampled violation rate. Default: 100,000")
    r.add_argument("--rollout-seed", type=_seed, default=None,
                   help="seed of the rollout sampling (0 <= SEED < 2**63), independent of "
                        "--seed. Default: 0")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS", dest="rollout_scheduler",
                   help="split the rollouts over an existing dask cluster's workers (same "
                        "states, seeds and verdict; needs reachbench[sweeps])")
    r.add_argument("--rollout-workers", type=int, default=None, metavar="N",
                   help="split the rollouts over N local dask worker processes (like "
                        "`reachbench sweep --workers`). Default: this process alone")


def _seed(text: str) -> int:
    """An argparse type: a seed that torch, numpy and the rollouts all accept."""
    from reachbench.core.seeds import check_seed

    try:
        value = int(text)
        check_seed(value, "")
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    except UsageError:
        raise argparse.ArgumentTypeError(f"{text!r} must lie in 0 .. 2**63 - 1") from None
    return value


def cmd_run(args) -> int:
    from reachbench import pipeline
    from reachbench.reporting.tables import summary

    ctx = pipeline.run(request_from_args(args))  # validates every option before it writes anything
    print(summary(ctx))
    return 0


def request_from_args(args):
    """The :class:`~reachbench.harness.spec.RunSpec` of parsed ``reachbench run`` arguments.

    Raises
    ------
    UsageError
        For a bad flag value (nothing is written; the solvers' own checks come later).
    """
    from reachbench.harness.request import build_request, parse_grid, parse_overrides

    run_dir = getattr(args, "run_dir", None)
    checkpoint = run_dir if run_dir is not None else args.checkpoint
    options = {
        "accuracy": args.accuracy, "dtype": args.dtype, "dissipation": args.dissipation,
        "cfl": args.cfl, "threads": args.threads, "problem": args.problem, "save": args.save,
        "max_steps": args.max_steps,
        "profile": args.profile, "device": args.device, "seed": args.seed, "resume": args.resume,
        "checkpoint": str(checkpoint) if checkpoint else None,
        "checkpoint_format": args.checkpoint_format, "projection": args.projection,
        "checkpoint_epoch": args.checkpoint_epoch,
        "neural_overrides": parse_overrides(args.neural_set, "--neural-set"),
        **{f"deepreach_{k}": getattr(args, f"deepreach_{k}")
           for k in ("angle_alpha", "value_scale", "value_offset", "tmin", "tmax", "form")},
        "rollout_samples": args.rollout_samples, "rollout_dt": args.rollout_dt,
        "rollout_sampling": args.rollout_sampling, "rollout_disturbance": args.rollout_disturbance,
        "rollout_epsilon": args.rollout_epsilon, "rollout_beta": args.rollout_beta,
        "rollout_rounds": args.rollout_rounds, "rollout_seed": args.rollout_seed,
        "reference": args.reference, "reference_grid": args.reference_grid,
        "eval_samples": args.eval_samples, "reference_check": args.reference_check,
        "score_finite_part": args.score_finite_part or None,
        "max_point_steps": args.max_point_steps,
        "delta_method": args.delta_method, "rollout_box": args.rollout_box,
        "filter_margin": args.filter_margin, "verification": args.verification,
        "outliers": args.outliers, "volume_samples": args.volume_samples,
        "mass_samples": args.mass_samples,
        "rollout_scheduler": args.rollout_scheduler, "rollout_workers": args.rollout_workers,
    }
    missing = (f"reachbench verify {run_dir}: not a DeepReach run folder (no orig_opt.pickle); "
               "for another model use `reachbench run SYSTEM --checkpoint FILE`")
    parameters = parse_overrides(args.set, "--set")
    return build_request(None if run_dir is not None else args.system, args.solvers,
                         parse_grid(args.grid), args.times, parameters=parameters,
                         horizon=args.horizon, out=args.out, results=args.results,
                         options=options, use_cache=not args.no_cache,
                         overwrite=args.overwrite, missing=missing,
                         progress=sys.stderr.isatty() and not getattr(args, "quiet", False))


class _RaisingParser(argparse.ArgumentParser):
    """argparse whose errors are :class:`UsageError` (for callers other than the shell)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        raise UsageError(message)


def run_command():
    """``reachbench run``'s parser (raising :class:`UsageError`) and RunSpec builder.

    A sweep builds each cell through it, so a cell takes exactly the flags of
    ``reachbench run``, checked the same way.
    """
    from reachbench.sweeps.cells import RunCommand

    root = _RaisingParser(prog="reachbench")
    sub = root.add_subparsers(dest="command", parser_class=_RaisingParser)
    add_run(sub)
    return RunCommand(sub.choices["run"], request_from_args)
