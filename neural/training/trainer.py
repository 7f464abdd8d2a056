"""The training loop: Adam, curriculum, checkpoints, resume, NaN guard, CSV log.

A run lives in a working directory::

    checkpoint.pt       training state every ``checkpoint_every`` steps (atomic, with
                        its own sha256 and that of the log it saw)
    training_log.csv    step, loss, pde, boundary, tau_max, lr, elapsed_s
    model.pt            the finished weights (plain state dict) ...
    config.json         ... how to rebuild them and the sha256 of every file; written
                        last, so its presence marks a finished run

``resume=True`` continues from ``checkpoint.pt``; because every step draws its
samples from a generator seeded by ``(seed, step)`` and the learning rate is a
function of the step, the resumed run ends with the same weights, bit for bit on
CPU, as an uninterrupted one.

One module over 300 lines: the loop, its checkpoints, resume and NaN guard share the
state of one run (``_Run``); apart, each half would reach into the other's fields.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from reachbench.core.errors import TrainingDiverged, UsageError
from reachbench.core.hashing import file_sha256
from reachbench.core.io import atomic_open

from ..network import fused
from ..io.checkpoint import (CHECKPOINT, CONFIG, LOG, LOG_HASH, DamagedFile, append_log,
                         load_checkpoint, logged_rows, save_checkpoint,
                         save_model, sha256_bytes, start_log)
from .config import TrainingConfig
from ..device import keep_freed_memory, resolve_device, torch_threads
from ..network.forms import ModelSpec, ValueModel, value_and_derivatives
from .losses import hji_residual, sense, step_weights, training_loss
from .sampling import Sampler
from .schedule import learning_rate
from .warm_start import Prior, PriorPool, supervised_step

log = logging.getLogger(__name__)

FORMAT = "reachbench-neural/1"


@dataclass(frozen=True)
class TrainResult:
    """What a finished training run produced."""

    model: ValueModel
    config: TrainingConfig
    steps: int
    final_loss: float
    training_time: float
    resumed_from: int | None
    workdir: Path


def build_model(system, problem: str, config: TrainingConfig, seed: int,
                device: str | torch.device = "cpu") -> ValueModel:
    """A freshly initialised model; the same seed gives the same weights."""
    spec = ModelSpec.from_config(config, time_scale=system.horizon)
    with torch.random.fork_rng(devices=[]):  # leave the caller's global RNG alone
        torch.manual_seed(int(seed))
        model = ValueModel(system, problem, spec)
    return model.to(device)


def _outside(system) -> dict:
    """``{"system_spec": ...}`` for a system from outside the package (how to re-create it)."""
    from reachbench.core.systems import spec_entry

    return {f"system_{k}": v for k, v in spec_entry(system).items()}


def model_config(model: ValueModel, config: TrainingConfig | None = None, seed: int | None = None,
                 **extra: Any) -> dict:
    """The ``config.json`` content that rebuilds ``model`` (see :func:`neural.load_native`).

    ``config`` and ``seed`` describe how it was trained (``None`` for a model
    loaded from elsewhere); ``extra`` adds entries.
    """
    system = model.system
    return {"format": FORMAT, "system": system.name, **_outside(system),
            "parameters": system.parameters(),
            "problem": model.problem, "spec": model.spec.to_dict(),
            "training": None if config is None else config.to_dict(),
            "seed": None if seed is None else int(seed), **extra}


def train(system, config: TrainingConfig, workdir: str | os.PathLike, *, problem: str | None = None,
          seed: int = 0, device: str = "cpu", threads: int | None = None, resume: bool = False,
          progress: bool = False, metadata: dict[str, Any] | None = None,
          on_step: Callable[[int, ValueModel], None] | None = None,
          prior: Prior | None = None) -> TrainResult:
    """Train a value model of ``system`` in ``workdir`` and return it.

    Parameters
    ----------
    system : AbstractSystem
        The shared problem definition.
    config : TrainingConfig
        Network, form, sampling and optimiser settings.
    workdir : path
        Holds the checkpoint, the log and the finished model.
    problem : str, optional
        ``brt``, ``brs`` or ``brat`` (default: the system's).
    seed : int
        Seeds the initial weights and every step's samples.
    device : str
        ``cpu`` or ``cuda``.
    threads : int, optional
        Intra-op CPU threads for the duration of training.
    resume : bool
        Continue from ``workdir/checkpoint.pt`` if it exists (else start afresh).
    progress : bool
        Show a tqdm bar (it also hides itself when stderr is not a terminal).
    metadata : dict, optional
        Extra entries for ``config.json`` (e.g. a cache key).
    on_step : callable, optional
        Called as ``on_step(completed_steps, model)`` after each step (tests use it
        to simulate a kill, benchmarks to score the model on the way); its time
        does not count as training time.
    prior : callable, optional
        ``prior(x, tau) -> values`` on numpy arrays: the value the first
        ``config.prior_steps`` steps fit (:mod:`neural.training.warm_start`). Required when
        ``prior_steps > 0``; a resumed run must be given the same one.

    Raises
    ------
    TrainingDiverged
        When the loss or the weights become non-finite; the last good checkpoint
        stays in ``workdir``.
    """
    problem = problem or system.default_problem
    if config.prior_steps and prior is None:
        raise UsageError(f"--neural-set prior_steps={config.prior_steps} warm-starts from a "
                         "prior value; pass --reference NAME (a bound or a projection) or "
                         "set prior_steps=0")
    dev = resolve_device(device)
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    keep_freed_memory()  # a third less wall time on a CPU; numerics unchanged
    with torch_threads(threads):
        return _Run(system, problem, config, workdir, seed, dev, metadata or {},
                    prior).execute(resume, progress, on_step)


class _Run:
    """State of one training run (split out of :func:`train` to keep each part short)."""

    def __init__(self, system, problem, config, workdir, seed, device, metadata,
                 prior=None) -> None:
        self.system, self.problem, self.config, self.prior = system, problem, config, prior
        self.sense = sense(system)  # which sign rule of the residual weight applies
        self.pool: PriorPool | None = None  # the prior's samples, at the first warm-start step
        self.workdir, self.seed, self.device, self.metadata = workdir, int(seed), device, metadata
        self.model = build_model(system, problem, config, seed, device)
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=config.lr)
        self.fused = config.engine == "fused" and fused.supports(self.model)
        self.sampler = Sampler(self.model, config, system.horizon, device, torch.float32,
                               residual=self._residual)
        self.identity = {"system": system.name, **_outside(system),
                         "parameters": system.parameters(),
                         "problem": problem, "training": config.to_dict(), "seed": self.seed}
        self.step, self.elapsed = 0, 0.0
        self.last_good: int | None = None  # the step of the newest checkpoint written
        # Loss accumulated since the last log row; saved in checkpoints so that a
        # resumed run writes the same rows (and final loss) as an uninterrupted one.
        self.acc = [0.0, 0.0, 0.0, 0]
        self.final_loss = math.nan

    def _residual(self, x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
        """The current model's HJI residual at candidate samples (no training graph)."""
        if self.fused:
            v, dvdt, dvdx = fused.closed_form_derivatives(self.model, x, tau)
        else:
            with torch.enable_grad():
                v, dvdt, dvdx = value_and_derivatives(self.model, x, tau, create_graph=False)
        return hji_residual(self.system, self.problem, x, v.detach(), dvdt.detach(), dvdx.detach())

    # -- checkpoints and log --------------------------------------------------------
    def _restore(self) -> int | None:
        path = self.workdir / CHECKPOINT
        if not path.exists():
            log.info("no checkpoint in %s; starting from scratch", self.workdir)
            return None
        try:
            state = load_checkpoint(path, self.device)
            if state["config"] != self.identity:
                raise UsageError(f"checkpoint {path} belongs to a different training "
                                 "configuration; remove it or run without --resume")
            log_rows = logged_rows(self.workdir / LOG, state, path)
        except DamagedFile as exc:
            # Resuming from it would publish (and cache) a model no training run made.
            raise UsageError(f"cannot resume: {exc}; run without --resume to train from "
                             "scratch") from None
        with atomic_open(self.workdir / LOG) as fh:  # drop rows logged after the checkpoint
            fh.write(log_rows)
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.step = self.last_good = int(state["step"])
        self.elapsed = float(state["elapsed"])
        self.acc = [float(v) for v in state["acc"][:3]] + [int(state["acc"][3])]
        self.final_loss = float(state["loss"])
        log.info("resumed training at step %d of %d", self.step, self.config.total_steps)
        return self.step

    def _checkpoint(self) -> None:
        for p in self.model.parameters():
            if not torch.isfinite(p).all():
                self._diverged("the weights became non-finite")
        rows = (self.workdir / LOG).read_bytes()
        save_checkpoint(self.workdir / CHECKPOINT, model=self.model, optimizer=self.optimizer,
                        step=self.step, elapsed=self.elapsed, loss=self.final_loss,
                        config=self.identity, acc=list(self.acc), log_bytes=len(rows),
                        log_sha256=sha256_bytes(rows))
        self.last_good = self.step

    def _log_row(self, lr: float) -> None:
        total, pde, bnd, n = self.acc
        self.final_loss = total / max(n, 1)
        row = {"step": self.step, "loss": f"{self.final_loss:.6e}", "pde": f"{pde / max(n, 1):.6e}",
               "boundary": f"{bnd / max(n, 1):.6e}",
               "tau_max": f"{self.sampler.window(self.step - 1):.6g}", "lr": f"{lr:.6g}",
               "elapsed_s": f"{self.elapsed:.3f}"}
        append_log(self.workdir / LOG, row)
        self.acc = [0.0, 0.0, 0.0, 0]

    def _diverged(self, what: str) -> None:
        if self.last_good is None:
            first = min(self.config.checkpoint_every, self.config.total_steps)
            kept = f"no checkpoint was written yet (the first is due at step {first})"
        else:
            kept = f"the last good checkpoint (step {self.last_good}) is kept in {self.workdir}"
        raise TrainingDiverged(f"training diverged at step {self.step + 1}: {what}; {kept}; "
                               f"lower the learning rate, e.g. --neural-set "
                               f"lr={self.config.lr / 2:g}")

    # -- the loop ---------------------------------------------------------------------
    def _one_step(self) -> tuple[float, float, float]:
        c = self.config
        if self.step < c.prior_steps:
            return self._warm_start_step()
        pde_active = self.step >= c.prior_steps + c.pretrain_steps
        x, tau = self.sampler.sample(self.step, self.seed)
        b = self.model.boundary(x) if c.form == "vanilla" else None
        negative, positive = step_weights(c, self.sense, self.step)

        def loss_fn(v, dvdt, dvdx):
            return training_loss(self.system, self.problem, c.form, x, tau, v, dvdt, dvdx, b,
                                 pde_active=pde_active, pde_weight=c.pde_weight, kind=c.loss,
                                 negative_weight=negative, positive_weight=positive)

        self.optimizer.zero_grad(set_to_none=True)
        if pde_active and self.fused:
            terms = fused.loss_and_gradients(self.model, x, tau, loss_fn)
        else:
            if pde_active:
                v, dvdt, dvdx = value_and_derivatives(self.model, x, tau, create_graph=True)
            else:  # pretraining: the boundary term needs V only
                v, dvdt, dvdx = self.model(x, tau), None, None
            terms = loss_fn(v, dvdt, dvdx)
            terms.total.backward()
        value = float(terms.total.detach())
        if not math.isfinite(value):
            self._diverged(f"the loss is {value}")
        self.optimizer.step()
        return value, float(terms.pde.detach()), float(terms.boundary.detach())

    def _warm_start_step(self) -> tuple[float, float, float]:
        """One supervised step towards the prior (logged in the boundary column)."""
        if self.pool is None:
            self.pool = PriorPool(self.prior, self.sampler, self.seed, self.config.points)
        value = supervised_step(self.model, self.optimizer, self.pool, self.seed, self.step,
                                self.config)
        if not math.isfinite(value):
            self._diverged(f"the loss is {value}")
        return value, 0.0, value

    def execute(self, resume: bool, progress: bool, on_step) -> TrainResult:
        from reachbench.core.progress import progress as make_progress

        c = self.config
        resumed = self._restore() if resume else None
        if resumed is None:
            for name in (CHECKPOINT, CONFIG):
                with contextlib.suppress(FileNotFoundError):
                    (self.workdir / name).unlink()
            start_log(self.workdir / LOG)
        total = c.total_steps
        log.info("training %s (%s, %s form, %dx%d %s) for %d steps on %s", self.system.name,
                 self.problem, c.form, c.depth, c.width, c.activation, total, self.device)
        # a bar on a terminal, a log line every 30 s elsewhere (CI logs, nohup)
        bar = make_progress(total, "neural training", "step", bar=bool(progress),
                            initial=self.step)
        self.model.train()
        started = time.perf_counter() - self.elapsed
        try:
            while self.step < total:
                lr = learning_rate(c, self.step)
                for group in self.optimizer.param_groups:
                    group["lr"] = lr
                loss, pde, bnd = self._one_step()
                self.step += 1
                self.elapsed = time.perf_counter() - started
                w = self.acc
                self.acc = [w[0] + loss, w[1] + pde, w[2] + bnd, w[3] + 1]
                if self.step % c.log_every == 0 or self.step == total:
                    self._log_row(lr)
                    bar.set_postfix(loss=f"{self.final_loss:.3e}",
                                    tau=f"{self.sampler.window(self.step - 1):.3f}", refresh=False)
                if self.step % c.checkpoint_every == 0 or self.step == total:
                    self._checkpoint()
                bar.update(1)
                if on_step is not None:
                    paused = time.perf_counter()
                    on_step(self.step, self.model)
                    started += time.perf_counter() - paused  # callbacks are not training time
        finally:
            bar.close()
        self.model.eval()
        meta = {**self.metadata, "steps_done": self.step, "final_loss": self.final_loss,
                "training_time_s": self.elapsed, "device": str(self.device),
                LOG_HASH: file_sha256(self.workdir / LOG)}
        save_model(self.workdir, self.model, model_config(self.model, c, self.seed, **meta))
        return TrainResult(self.model, c, self.step, self.final_loss, self.elapsed, resumed,
                           self.workdir)
