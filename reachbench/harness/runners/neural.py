"""The ``neural`` solver in a run (DeepReach): train (or reuse, resume, load), then
sample V on the run's grid and record it like the grid solver's.

Training state never lives only in the run folder (that folder is assembled in a
staging directory and renamed at the end): checkpoints and the log stay in
``RESULTS/cache/neural/<key>``, where ``key`` hashes everything that determines
the trained weights. A finished model there is reused by an identical run once
its files match the sha256 recorded with them (a damaged entry is trained
again, with a warning); an unfinished one is continued with ``--resume`` or else
restarted. ``--no-cache`` trains in a private folder inside the staging
directory and leaves the cache alone. ``torch`` and the ``neural`` package are
imported inside the functions, so ``reachbench --help`` stays light.

Longer than most modules (about 630 lines): it is the one module outside ``neural`` that
may import it (``tests/unit/test_layers.py``), so every door of the harness into the
neural package -- training, checkpoints, a user's DeepReach class (``--dynamics``) --
lives here.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.seeds import check_seed
from reachbench.core.hashing import digest, source_hash, system_source_hash
from reachbench.harness.runners.training_size import check_training_size
from reachbench.harness.runners import foreign_model

log = logging.getLogger(__name__)


def _problem(request) -> str:
    problem = request.options.get("problem") or request.system.default_problem
    if problem == "brat" and not request.system.has_obstacle:
        raise UsageError(f"--problem brat: {request.system.name} has no obstacle; use brt or brs")
    return problem


def training_config(options, system=None):
    """The profile named in ``options`` with its ``--neural-set`` overrides applied."""
    from neural import resolve_profile

    return resolve_profile(options.get("profile") or "quick", options.get("neural_overrides") or {},
                           system=getattr(system, "name", None))


def checkpoint_format(options) -> str:
    """``--checkpoint-format``, or the format of ``--checkpoint`` when it is not given:
    a DeepReach run folder (or a ``.pth`` inside one) is ``deepreach``, else ``native``."""
    fmt = options.get("checkpoint_format")
    if fmt:
        return fmt
    if options.get("card"):  # a card describes a DeepReach state dict
        return "deepreach"
    if options.get("checkpoint") and _source(options).run is not None:
        return "deepreach"
    return "native"


def _source(options):
    """The :class:`neural.io.source.ModelSource` of ``--checkpoint``, resolved once per run
    (``orig_opt.pickle`` read and the weights loaded once, however often a run asks)."""
    from neural.io.source import resolve

    ref = options["checkpoint"]
    if foreign_model.is_memory(ref):  # a model handed to reachbench.verify
        return resolve(ref, foreign=lambda system, problem: foreign_model.load(ref, system,
                                                                                problem))
    return resolve(ref, options.get("checkpoint_epoch"), dynamics=options.get("dynamics"))


def model_card(options):
    """``--card`` read and checked (:func:`reachbench.core.card.read_card`), else ``None``."""
    from reachbench.core.card import read_card

    return read_card(options["card"]) if options.get("card") else None


def run_folder_card(path, epoch=None, weights_base=None) -> dict[str, Any]:
    """The card (TOML-ready tables) the DeepReach run folder ``path`` implies
    (:func:`neural.io.card.card_of_run`; ``weights_base``: the card's folder)."""
    from neural.io.card import card_of_run
    from neural.io.deepreach.folder import find_run_folder
    from neural.io.source import resolve

    if find_run_folder(path) is None:
        raise UsageError(f"reachbench card {path}: not a DeepReach run folder (no "
                         "orig_opt.pickle); a card describes the model of one")
    return card_of_run(resolve(path, epoch).run, weights_base)


def validate_options(request) -> None:
    """Reject bad neural options before any folder exists.

    Raises
    ------
    UsageError
        A one-line message naming the flag and the fix.
    ResourceError
        When V sampled on the run's grid would not fit in memory.
    """
    from neural.device import resolve_device
    from neural.inference import check_grid_memory

    opts = request.options
    _problem(request)
    config = training_config(opts, request.system)
    resolve_device(opts.get("device") or "cpu")
    check_seed(opts.get("seed"))
    fmt = checkpoint_format(opts)
    if fmt not in ("native", "deepreach"):
        raise UsageError(f"--checkpoint-format {fmt!r}: choose native or deepreach")
    checkpoint = opts.get("checkpoint")
    if opts.get("card") and fmt != "deepreach":
        raise UsageError(f"--checkpoint-format {fmt}: a card describes a DeepReach state dict; "
                         "drop --checkpoint-format (or pass deepreach)")
    _check_run_folder_options(opts, fmt)
    if opts.get("resume") and not request.use_cache:
        raise UsageError("--resume continues a cached training run; it cannot be combined "
                         "with --no-cache (drop one of them)")
    if config.prior_steps and checkpoint is None:
        _check_prior(request, config)
    if checkpoint is None:  # steps x points against --max-point-steps, with an estimate
        check_training_size(config, opts)
    if checkpoint is None:
        if _on_grid(request):
            check_grid_memory(request.grid, len(request.evaluation_times()), config.width)
        return
    if opts.get("resume"):
        raise UsageError("--resume continues a training run; it cannot be combined with "
                         "--checkpoint (which evaluates a trained model)")
    if opts.get("neural_overrides"):
        raise UsageError("--neural-set changes training settings; it has no effect with "
                         "--checkpoint (drop one of them)")
    # small files: a full load is the honest check, and a gross boundary error stops the run
    # here, before any solve (the run reuses the loaded model and its check)
    model = _load(request).model
    if _on_grid(request):
        check_grid_memory(request.grid, len(request.evaluation_times()), model.spec.width)


def _check_prior(request, config) -> None:
    """A warm start needs a reference built before training that is not the run's own grid."""
    plan = request.reference_plan
    if plan is None or plan.kind not in ("projection", "bounds"):
        given = "no --reference" if plan is None else f"--reference {plan.name}"
        raise UsageError(f"--neural-set prior_steps={config.prior_steps} warm-starts from the "
                         f"run's reference, and {given} is not a bound or a projection; "
                         "pass --reference NAME of one (see --help) or set prior_steps=0")


def warm_start_prior(ctx):
    """``(prior, identity)``: the run's reference as a prior and what its values depend on.

    The identity (the reference's name and its low solves' cache keys) enters the
    trained model's cache key: another reference grid gives another model.
    """
    from neural.training.warm_start import timed

    plan = ctx.request.reference_plan
    ref = ctx.models[plan.name]
    solves = ctx.manifest["reference"]["low_solves"]
    times = ctx.low_values[solves[0]["key"]].times
    identity = {"reference": plan.name, "low_solves": [s["cache_key"] for s in solves]}
    return timed(ref, times), identity


def _check_run_folder_options(opts, fmt: str) -> None:
    """``--checkpoint-epoch`` needs a run folder; a run folder is read as ``deepreach``."""
    epoch = opts.get("checkpoint_epoch")
    folder = _source(opts).run if opts.get("checkpoint") else None
    if epoch is not None and folder is None:
        raise UsageError(f"--checkpoint-epoch {epoch} picks a checkpoint of a DeepReach run "
                         "folder; pass --checkpoint RUN_DIR (with orig_opt.pickle)")
    if folder is not None and fmt != "deepreach":
        raise UsageError(f"--checkpoint-format {fmt}: {opts['checkpoint']} is a DeepReach run "
                         "folder; drop --checkpoint-format (or pass deepreach)")


def _load(request):
    """The ``--checkpoint`` model on the run's system and its boundary check (one load a run),
    read as ``--card`` describes it when one is given."""
    opts = request.options
    return _source(opts).load(request.system, opts.get("problem"), fmt=checkpoint_format(opts),
                              card=model_card(opts))


#: What ``--set`` may change on a system adapted from a user's class (its constructor
#: arguments are the training's: they come from the run folder only).
CLASS_SETTABLE = ("horizon", "dissipation_factor")


def class_system(system, overrides, checkpoint, epoch, dynamics):
    """The system of ``--dynamics``: the class the run folder names, from the user's checkout.

    Raises
    ------
    UsageError
        One line: no run folder, a system other than the class, a ``--set`` of anything
        but ``horizon`` / ``dissipation_factor``, or what the user's code gets wrong.
    """
    import dataclasses

    from neural.io.source import resolve

    if not isinstance(dynamics, (str, os.PathLike)) or not str(dynamics).strip():
        raise UsageError(f"--dynamics {dynamics!r}: give the path of your DeepReach checkout "
                         "or of its dynamics/dynamics.py")
    if checkpoint is None or foreign_model.is_memory(str(checkpoint)):
        raise UsageError(f"--dynamics {dynamics}: reads a DeepReach run folder through your "
                         "class; give it with --checkpoint RUN_DIR (or `reachbench verify "
                         "RUN_DIR --dynamics PATH`)")
    run = resolve(checkpoint, epoch, dynamics=dynamics).run
    adapted = run.system
    if system is not None and getattr(system, "name", system) != adapted.name:
        raise UsageError(f"--dynamics {dynamics}: the run folder's class is {adapted.name}, "
                         f"not {getattr(system, 'name', system)!r}; run `reachbench run "
                         f"{adapted.name} --checkpoint {checkpoint} --dynamics {dynamics}`")
    unknown = sorted(set(overrides) - set(CLASS_SETTABLE))
    if unknown:
        raise UsageError(f"--set {unknown[0]}: a class adapted with --dynamics takes "
                         f"{' and '.join(CLASS_SETTABLE)} only (its constructor arguments come "
                         "from the run folder's orig_opt.pickle)")
    try:
        given = {k: float(v) for k, v in overrides.items()}
        system = dataclasses.replace(adapted, **given)
        system.validate()
    except ValueError as exc:
        raise UsageError(f"--set {exc}") from None
    return system


def class_check(run_dir, dynamics, overrides) -> tuple[str, list[tuple[str, str]], list[str]]:
    """``check-system RUN_DIR --dynamics PATH``: the adapted class and its network checked.

    Returns the system's description, the ``(check, failure)`` lines of the contract and
    of the class's self-checks (:mod:`neural.io.deepreach.adapter_checks`), and the names
    of the self-checks.

    Raises
    ------
    UsageError
        One line, for what ``verify RUN_DIR --dynamics PATH`` would refuse.
    """
    from neural.io.deepreach.adapter_checks import CHECKS, run_class_checks
    from neural.io.source import resolve

    from reachbench.core.systems.contract import run_checks

    system = class_system(None, overrides, str(run_dir), None, dynamics)
    from neural.io.deepreach.adapter_model import build_class_model

    # no boundary refusal here: check-system reports it as the class-boundary failure
    model = build_class_model(resolve(str(run_dir), None, dynamics=dynamics).run, system)
    s = system
    lines = [f"{s.name}: {s.description}",
             f"  axes: {', '.join(s.axis_names)} on {s.domain.lo} .. {s.domain.hi}"
             + (f" (periodic: {', '.join(s.axis_names[i] for i in s.periodic_axes)})"
                if s.periodic_axes else ""),
             f"  mode {s.mode}; control box {s.control_box.lo} .. {s.control_box.hi}; "
             f"disturbance box {s.disturbance_box.lo} .. {s.disturbance_box.hi} (the hull of "
             "its optimal inputs); hamiltonian: "
             + ("its own" if s._own_hamiltonian else "p . dsdt(x, u*, d*)")]
    return "\n".join(lines), run_checks(system) + run_class_checks(system, model), list(CHECKS)


def run_folder_system(checkpoint, epoch=None) -> tuple[str, dict[str, Any]] | None:
    """``(system name, parameters)`` a DeepReach run folder ``checkpoint`` sets, else ``None``.

    What the command line builds the system from (``reachbench verify RUN_DIR``, and
    ``reachbench run SYSTEM --checkpoint RUN_DIR`` with the folder's ``--set`` values).
    The folder's options are read here once for the whole run.
    """
    from neural.io.deepreach.folder import find_run_folder
    from neural.io.source import resolve

    if find_run_folder(checkpoint) is None:
        return None
    run = resolve(checkpoint, epoch).run
    return run.system_name, dict(run.overrides)


#: The modules of ``neural/`` whose code decides the trained weights (``neural.network`` and
#: ``neural.training``). Inference, loading and checkpoint I/O are left out: editing them
#: must not throw away trained models.
TRAINING_MODULES = ("network.forms", "network.fused", "network.model", "network.scaling",
                    "training.config", "training.losses", "training.profiles",
                    "training.sampling", "training.schedule", "training.trainer",
                    "training.warm_start")


def cache_spec(request, config) -> dict[str, Any]:
    """Everything that determines the trained weights (the cache key is its digest)."""
    import neural

    opts = request.options
    package = Path(neural.__file__).parent
    training_sources = [package.joinpath(*name.split(".")).with_suffix(".py")
                        for name in TRAINING_MODULES]
    device = str(opts.get("device") or "cpu").split(":")[0]
    return {
        "solver": "neural",
        "neural_source": source_hash(training_sources),
        "system": request.system.name,
        "system_source": system_source_hash(request.system),
        "parameters": request.system.parameters(),
        "problem": _problem(request),
        "profile": opts.get("profile") or "quick",
        "overrides": dict(opts.get("neural_overrides") or {}),
        "training": config.to_dict(),
        "seed": int(opts.get("seed") or 0),
        "device": device,
    }


@contextlib.contextmanager
def _exclusive(workdir: Path):
    """Hold ``workdir/.lock`` so that two identical runs do not train into one folder.

    A second identical run waits for the first one's model and then reuses it (an
    ``flock``: the kernel drops it if its holder dies, so a killed run never blocks).
    """
    workdir.mkdir(parents=True, exist_ok=True)
    with open(workdir / ".lock", "w") as fh:
        try:
            fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            log.info("another run is training this model in %s; waiting for it to finish "
                     "(this run then reuses its model)", workdir)
            fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def _cached(workdir: Path, key: str, system):
    """The finished model in ``workdir`` and its config; ``None`` if absent; ``False`` if damaged.

    A damaged entry (any file off its recorded sha256, or not loadable) is never
    trusted: a warning says why, its model files are removed and it is trained again.
    """
    from neural.io.checkpoint import CONFIG, MODEL
    from neural.io.native import load_finished

    if not ((workdir / MODEL).is_file() and (workdir / CONFIG).is_file()):
        return None
    where = f"cached model {workdir}"
    try:
        model, info = load_finished(workdir, system, where)
        if info.get("cache_key") != key:
            raise UsageError(f"{where}: its {CONFIG} belongs to another cache key")
    except UsageError as exc:
        log.warning("ignoring a damaged cache entry: %s; training it again", exc)
        for name in (MODEL, CONFIG):
            (workdir / name).unlink(missing_ok=True)
        return False
    return model, info


def _train_or_reuse(ctx, config, folder: Path):
    """Train, reuse or resume the model, copy its files into ``folder``; report how."""
    req = ctx.request
    spec = cache_spec(req, config)
    prior = None
    if config.prior_steps:
        prior, spec["prior"] = warm_start_prior(ctx)
    key = digest(spec)
    if not req.use_cache:  # --no-cache: the cache is neither read nor written
        workdir = Path(tempfile.mkdtemp(prefix=".neural-training-", dir=ctx.staging))
        try:
            model, info = _train(ctx, config, workdir, spec, key, resume=False, prior=prior)
            _copy_outputs(workdir, folder)
        finally:  # only the finished files belong in the run folder
            shutil.rmtree(workdir, ignore_errors=True)
        return model, info, False
    workdir = ctx.store.root / "neural" / key
    with _exclusive(workdir):
        found = _cached(workdir, key, req.system)
        if found:
            ctx.note(f"neural: reused the trained model {key[:12]} ({workdir})")
            (model, info), hit = found, True
        else:
            model, info = _train(ctx, config, workdir, spec, key, damaged=found is False,
                                 resume=bool(req.options.get("resume")), prior=prior)
            hit = False
        _copy_outputs(workdir, folder)  # under the lock: no other run replaces them meanwhile
    return model, info, hit


def _train(ctx, config, workdir: Path, spec, key: str, resume: bool, damaged: bool = False,
           prior=None):
    """Train in ``workdir`` (``damaged``: its model was just discarded, not left unfinished)."""
    from neural import train
    from neural.io.checkpoint import CHECKPOINT, CONFIG, MODEL, read_config

    req, opts = ctx.request, ctx.request.options
    if (workdir / CHECKPOINT).exists() and not resume and not damaged:
        ctx.note(f"neural: an unfinished training run in {workdir} is restarted from scratch "
                 "(pass --resume to continue it)")
    for name in (MODEL, CONFIG):  # a stale model must never pass for this run's
        (workdir / name).unlink(missing_ok=True)
    result = train(req.system, config, workdir, problem=spec["problem"], seed=spec["seed"],
                   device=opts.get("device") or "cpu", threads=opts.get("threads"),
                   resume=resume, progress=req.progress, prior=prior,
                   metadata={"cache_key": key, "profile": spec["profile"]})
    if result.resumed_from is not None:
        ctx.note(f"neural: resumed training at step {result.resumed_from} of {result.steps}")
    elif resume:
        ctx.note("neural: nothing to resume (no checkpoint); trained from scratch")
    return result.model, read_config(workdir / CONFIG)


def _copy_outputs(workdir: Path, folder: Path) -> None:
    """The finished model, its config and log, as the run folder's ``neural/`` keeps them."""
    from neural.io.checkpoint import CONFIG, LOG, MODEL

    for name in (MODEL, CONFIG, LOG):
        shutil.copyfile(workdir / name, folder / name)


def run(ctx) -> None:
    """Train or load the model, write ``neural/`` in the run folder and record metrics."""
    from neural import NeuralValue
    from neural.io.checkpoint import save_model
    from neural.device import torch_threads
    from neural.training.trainer import model_config

    from reachbench.harness.context import SolverRecord

    req, opts = ctx.request, ctx.request.options
    folder = ctx.solver_dir("neural")
    if opts.get("checkpoint"):
        model, check = _load(req)  # loaded and checked by validate_options already
        fmt = checkpoint_format(opts)
        info: dict[str, Any] = {"checkpoint": opts["checkpoint"], "checkpoint_format": fmt}
        if opts.get("checkpoint_epoch") is not None:
            info["checkpoint_epoch"] = int(opts["checkpoint_epoch"])
        if getattr(model, "is_class_model", False):  # read through the user's class
            _record_class_model(ctx, folder, model)
        elif not foreign_model.record(ctx, folder, model):  # in-memory models describe themselves
            save_model(folder, model, model_config(model, **info))
            ctx.note(f"neural: evaluating {fmt} checkpoint {opts['checkpoint']} "
                     f"({model.spec.depth}x{model.spec.width} {model.spec.form})")
        from neural.boundary_check import GROSS

        ctx.add_metric("neural", "boundary_error_max", check.max, "")
        ctx.add_metric("neural", "boundary_error_rms", check.rms, "")
        ctx.note(f"neural: boundary condition V(x, 0) = l(x) on {check.samples} states: max "
                 f"error {check.max:.3g}, rms {check.rms:.3g} ({check.relative:.1%} of the range "
                 f"of l; a run stops above {GROSS:.0%})")
        source = _source(opts)
        run_folder = source.run
        if run_folder is not None:  # the training options, for the report
            from neural.io.card import card_of_run

            ctx.manifest["deepreach_run"] = run_folder.summary()
            if source.kind != "deepreach-class":  # a user's class normalises in its own code
                ctx.manifest["model_card"] = card_of_run(run_folder)
        elif opts.get("card"):
            ctx.manifest["model_card"] = {**model_card(opts).to_dict(), "weights": str(
                opts["checkpoint"]), "card_file": str(opts["card"])}
        hit = None
    else:
        config = training_config(opts, req.system)
        heavy = config.total_steps * config.points * config.width >= 1e11
        if heavy and str(opts.get("device") or "cpu") == "cpu":
            log.warning("this training (%d steps of %d points, %dx%d) is meant for a GPU; "
                        "on a CPU it runs for days (use --device cuda or --profile quick)",
                        config.total_steps, config.points, config.depth, config.width)
        model, info, hit = _train_or_reuse(ctx, config, folder)
        ctx.add_metric("neural", "training_time", info["training_time_s"], "s")
        ctx.add_metric("neural", "final_loss", info["final_loss"], "")
        ctx.add_metric("neural", "training_steps", info["steps_done"], "count")
        ctx.add_metric("neural", "cache_hit", float(hit), "bool")
    nv = NeuralValue(model, threads=opts.get("threads"), project=_projection(opts))
    if _on_grid(req):
        started = time.perf_counter()
        with torch_threads(opts.get("threads")):
            # only at the scored times: a 3 x 512 network takes 15 s a time on 101**3
            meta = {"solver": "neural", "projection": nv.project, **_summary(model, info)}
            vf = nv.on_grid(req.grid, req.evaluation_times(), meta, progress=req.progress)
        vf.save(folder / "value.npz")
        ctx.add_metric("neural", "grid_eval_time", time.perf_counter() - started, "s")
        ctx.add_metric("neural", "brt_volume_fraction", float((vf.final <= 0).mean()), "fraction")
        ctx.values["neural"] = vf
    ctx.add_metric("neural", "parameters", sum(p.numel() for p in model.parameters()), "count")
    ctx.models["neural"] = nv
    ctx.manifest["neural_solver"] = {**_summary(model, info), "cache_hit": hit,
                                     "projection": nv.project}
    params = {k: opts.get(k) for k in ("profile", "seed", "neural_overrides", "checkpoint")
              if opts.get(k) not in (None, {}, "")}
    params.update({k: v for k, v in _summary(model, info).items()
                   if k in ("spec", "problem", "steps_done")}, projection=nv.project)
    ctx.record(SolverRecord("neural", trained=True, parameters=params,
                            cache_key=info.get("cache_key")))


def _record_class_model(ctx, folder: Path, model) -> None:
    """``neural/model.json`` and the notes of a network read through the user's class."""
    import json

    system = model.system
    described = {"dynamics_class": system.class_name, "dynamics_file": system.dynamics_file,
                 "dynamics_source_sha256": system.source, **model.spec.to_dict()}
    (folder / "model.json").write_text(json.dumps(described, indent=2, default=str) + "\n")
    ctx.note(f"neural: the network read through {system.class_name} of "
             f"{system.dynamics_file} (coord_to_input, io_to_value; gradients by "
             f"{model.spec.gradients}; {model.spec.depth}x{model.spec.width})")
    bounds = ("its own dissipation_bounds" if not system._estimated else
              f"estimated: {system.dissipation_factor:g} x the largest |dsdt| at the optimal "
              "inputs of the +-unit costates, state by state")
    bounds += (" (largest per axis over a sample of the domain: "
               + ", ".join(f"{a:.4g}" for a in system.alpha_max) + ")")
    ham = ("its own hamiltonian" if system._own_hamiltonian else
           "H = p . dsdt(x, u*, d*) (its hamiltonian raises NotImplementedError)")
    ctx.note(f"system {system.class_name}: {ham}; Lax-Friedrichs bounds {bounds}; periodic "
             f"axes {list(system.periodic_axes)} (probed with equivalent_wrapped_state)")


#: Above this dimension the network is never sampled on the run's grid (it would not fit);
#: the evaluation scores it on sampled states instead.
MAX_GRID_DIM = 4


def _on_grid(request) -> bool:
    return request.system.state_dim <= MAX_GRID_DIM


def _projection(opts) -> bool:
    """``--projection``: auto clamps models trained here, not DeepReach's own files.

    A DeepReach checkpoint is judged the way its own code would use it (raw V); the
    clamp is part of this solver's output, documented in :class:`neural.NeuralValue`.
    """
    choice = opts.get("projection") or "auto"
    if choice == "auto":
        return checkpoint_format(opts) != "deepreach" or not opts.get("checkpoint")
    return choice == "on"


def _summary(model, info: dict[str, Any]) -> dict[str, Any]:
    keep = ("cache_key", "profile", "steps_done", "final_loss", "training_time_s", "device",
            "checkpoint", "checkpoint_format", "seed")
    return {"spec": model.spec.to_dict(), "problem": model.problem,
            **{k: info[k] for k in keep if k in info}}


# -- a network as plain data, for rollouts on other workers (reachbench.evaluation.distributed.shipping) ---
def plain_system(system) -> dict[str, Any] | None:
    """A user's DeepReach class adapted with ``--dynamics`` as the plain fields that
    re-create it (its file, class, constructor arguments, source digest); ``None`` for
    any other system."""
    from neural.io.deepreach.adapter import DeepReachSystem

    # the class itself: a subclass may change what from_spec would not rebuild
    return system.spec() if type(system) is DeepReachSystem else None


def system_from_plain(spec: dict[str, Any]):
    """The adapted system of :func:`plain_system`: the user's module imported here as in
    the lead process (same path, same source), the class built and probed again."""
    from neural.io.deepreach.adapter import from_spec

    return from_spec(spec)


def plain_network(nv) -> dict[str, Any] | None:
    """A :class:`neural.NeuralValue` of a reachbench model as its spec, problem and weights
    (numpy arrays), with its query settings; ``None`` for anything else (a model handed
    over in Python). A network read through a user's class (``--dynamics``) travels as
    its layers' weights and :class:`ClassModelSpec` (``class_spec``)."""
    from neural.network.forms import ValueModel
    from neural.inference import NeuralValue

    if type(nv) is not NeuralValue or not (type(nv.model) is ValueModel or
                                           getattr(nv.model, "is_class_model", False)):
        return None
    model = nv.model
    net = model.network if getattr(model, "is_class_model", False) else model
    if net is not model:  # only the layout network_from_plain rebuilds
        from neural.network.model import MLP

        if type(net) is not MLP:
            return None
    spec = {k: list(v) if isinstance(v, tuple) else v for k, v in model.spec.to_dict().items()}
    node = {"problem": model.problem, "dtype": str(nv.dtype).removeprefix("torch."),
            "state": {k: v.detach().cpu().numpy().copy() for k, v in net.state_dict().items()},
            "threads": nv.threads, "project": bool(nv.project), "batch_size": int(nv.batch_size),
            ("class_spec" if net is not model else "spec"): spec}
    if hasattr(nv, "grad_batch"):
        node["grad_batch"] = int(nv.grad_batch)
    return node


def network_from_plain(node: dict[str, Any], system):
    """The :class:`neural.NeuralValue` of :func:`plain_network`'s ``node``, on the CPU."""
    import numpy as np
    import torch

    from neural.network.forms import ModelSpec, ValueModel
    from neural.inference import NeuralValue

    state = {k: torch.from_numpy(np.array(v)) for k, v in node["state"].items()}
    if "class_spec" in node:  # read through the user's class: its layers, then the class
        from neural.io.deepreach.adapter_model import ClassModelSpec, ClassValueModel
        from neural.network.model import MLP

        spec = ClassModelSpec(**node["class_spec"])
        net = MLP(spec.input_dim, spec.width, spec.depth, spec.activation, 30.0)
        net = net.to(getattr(torch, node["dtype"]))
        net.load_state_dict(state)
        model = ClassValueModel(system, node["problem"], net.eval(), spec).eval()
    else:
        model = ValueModel(system, node["problem"], ModelSpec(**node["spec"]))
        model = model.to(getattr(torch, node["dtype"]))
        model.load_state_dict(state)
    extra = {"grad_batch": node["grad_batch"]} if "grad_batch" in node else {}
    return NeuralValue(model, batch_size=node["batch_size"], threads=node["threads"],
                       project=node["project"], **extra)
