"""``reachbench.verify``: the command line's verification, called from Python.

For notebooks and for networks that are not DeepReach's MLP::

    import reachbench

    result = reachbench.verify(model, "air3d", grid=51)
    result.metrics          # the tidy table of metrics.csv (a pandas DataFrame)
    result.figures          # {name: path} of the figures
    result.write("runs/mine")

One code path with ``reachbench run``: the call builds the same
:class:`~reachbench.harness.spec.RunSpec` (``options`` are the run options by their
long flag names, ``rollout_samples=`` for ``--rollout-samples``) and runs the same
:func:`reachbench.pipeline.run`: solvers, evaluation, report, run folder.

``model`` may be

* a path: a native checkpoint (``model.pt``), a DeepReach checkpoint file or run
  folder -- exactly what ``--checkpoint`` takes (``system=None`` reads the system
  from a DeepReach run folder, like ``reachbench verify RUN_DIR``);
* ``None`` with ``card="card.toml"``: the model card's weights file (a path with
  ``card=`` is the weights the card describes; :mod:`reachbench.core.card`);
* a ``torch.nn.Module`` called as ``model(t, x)`` with ``t`` the time-to-go of shape
  ``(N, 1)`` and ``x`` the states ``(N, n)``, returning ``V`` of shape ``(N,)`` or
  ``(N, 1)``; gradients by autograd;
* any other callable with the same convention on float64 numpy arrays; its gradients
  (for the controller and the rollouts' worst-case disturbance) are central finite
  differences (``fd_step`` times each axis's width), and the result says so: the
  metric ``gradient_finite_differences`` is 1, :attr:`Verification.finite_differences`
  is ``True`` and a note names the step.

Periodic axes reach the model wrapped into the domain's period. Neither torch nor
numba is imported before the call.
"""

from __future__ import annotations

import os
import shutil
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from reachbench.core.errors import UsageError
from reachbench.core.threads import apply_wait_policy

# Before torch or numba loads libgomp, which reads its wait policy only then (issue 27).
apply_wait_policy()

__all__ = ["Verification", "verify"]


@dataclass
class Verification:
    """What :func:`verify` returns: the run folder it wrote and what is in it.

    Attributes
    ----------
    folder : Path
        The run folder (``metrics.csv``, ``manifest.json``, figures, report).
    metrics : pandas.DataFrame
        ``metrics.csv`` as written (one row per solver, metric and key).
    manifest : dict
        ``manifest.json``.
    notes : list of str
        The lines ``reachbench run`` prints before its table.
    summary : str
        What ``reachbench run`` prints at the end.
    """

    folder: Path
    metrics: Any
    manifest: dict
    notes: list[str] = field(default_factory=list)
    summary: str = ""

    @property
    def figures(self) -> dict[str, Path]:
        """Every figure of the run by its path in the folder (``figures/rollouts.png``)."""
        return {p.relative_to(self.folder).as_posix(): p
                for p in sorted(self.folder.rglob("*.png"))}

    @property
    def report(self) -> Path:
        """The self-contained ``report.html``."""
        return self.folder / "report.html"

    @property
    def finite_differences(self) -> bool:
        """Whether the network's gradients were central finite differences (a callable)."""
        rows = self.metrics[self.metrics["metric"] == "gradient_finite_differences"]
        return bool(len(rows)) and bool(rows["value"].iloc[0] == 1)

    def write(self, path: str | os.PathLike) -> Path:
        """Copy the run folder (its report included) to ``path``, a new or empty folder.

        Raises
        ------
        UsageError
            When ``path`` exists and is not an empty folder.
        """
        path = Path(path)
        if path.exists() and not (path.is_dir() and not any(path.iterdir())):
            raise UsageError(f"write({str(path)!r}): exists and is not an empty folder; "
                             "choose a new path")
        if path.exists():
            path.rmdir()
        shutil.copytree(self.folder, path)
        return path

    def __repr__(self) -> str:
        return f"Verification({str(self.folder)!r}, {len(self.metrics)} metrics)"


def _is_module(model: Any) -> bool:
    torch = sys.modules.get("torch")  # a torch module implies torch is imported already
    return torch is not None and isinstance(model, torch.nn.Module)


def _checkpoint(model: Any, fd_step: float | None) -> tuple[str, str | None]:
    """``(checkpoint option, in-memory id or None)`` for ``model``."""
    from reachbench.harness.runners import foreign_model

    if isinstance(model, (str, os.PathLike)):
        if fd_step is not None:
            raise UsageError("fd_step applies to a plain callable; a checkpoint's network "
                             "has autograd gradients (drop fd_step)")
        return str(model), None
    if _is_module(model):
        if fd_step is not None:
            raise UsageError("fd_step applies to a plain callable; a torch module has autograd "
                             "gradients (drop fd_step)")
        ref = foreign_model.register(model, "module")
    elif callable(model):
        ref = foreign_model.register(model, "callable",
                                     foreign_model.FD_STEP if fd_step is None else fd_step)
    else:
        raise UsageError(f"model {type(model).__name__}: give a checkpoint path, a run folder, "
                         "a torch.nn.Module or a callable model(t, x)")
    return ref, ref


def _call(model: Any, system: Any, kwargs: dict[str, Any]) -> str:
    """``reachbench.verify(...)`` as it was called (what the manifest records as the command)."""
    def shown(value):
        if isinstance(value, (str, os.PathLike)):
            return repr(os.fspath(value))
        return repr(value) if isinstance(value, (int, float, tuple, list, dict, type(None))) \
            else f"<{type(value).__name__}>"

    args = [shown(model), shown(system)]
    args += [f"{k}={shown(v)}" for k, v in kwargs.items() if v is not None]
    return f"reachbench.verify({', '.join(args)})"


def verify(model: Any, system: Any = None, reference: str | None = None, *,
           solvers: str | tuple[str, ...] | None = None, grid: int | tuple[int, ...] | None = None,
           times: int | None = None, out: str | os.PathLike | None = None,
           results: str | os.PathLike | None = None, parameters: dict[str, Any] | None = None,
           use_cache: bool = True, overwrite: bool = False, fd_step: float | None = None,
           progress: bool = False, **options: Any) -> Verification:
    """Verify ``model`` on ``system`` like ``reachbench run SYSTEM --checkpoint ...``.

    Parameters
    ----------
    model : path, torch.nn.Module, callable or None
        See the module's docstring for the calling convention and shapes (``None``:
        the weights of ``card=``).
    system : str, AbstractSystem or None
        A built-in name, a ``FILE.py:CLASS`` / ``MODULE:CLASS`` spec, an entry point
        name, or an instance; ``None`` reads it from a DeepReach run folder ``model``.
    reference : str, optional
        ``--reference``: what the network is scored against (default: the grid where
        it runs, else the system's projection or bound).
    solvers : str or tuple of str, optional
        Default ``grid,neural`` up to 3-D, else ``neural`` (as ``reachbench verify``).
    grid, times, out, results, use_cache, overwrite
        ``--grid``, ``--times``, ``--out``, ``--results``, not ``--no-cache``,
        ``--overwrite``.
    parameters : dict, optional
        ``--set`` values of the system's parameters.
    fd_step : float, optional
        A callable's finite-difference step as a fraction of each axis's width
        (default 1e-3).
    progress : bool
        Progress bars on stderr.
    **options
        Every other run option by its long flag name (``rollout_samples=409``).

    Returns
    -------
    Verification

    Raises
    ------
    UsageError
        For a bad model, system or option, before anything is written.
    """
    from reachbench import pipeline
    from reachbench.harness.request import build_request
    from reachbench.harness.runners import foreign_model
    from reachbench.reporting.tables import summary

    if "checkpoint" in options:
        raise UsageError("checkpoint=: pass the checkpoint as the model argument")
    # a card names its weights file: the model may then be left out (None)
    checkpoint, ref = (None, None) if model is None and options.get("card") else \
        _checkpoint(model, fd_step)
    try:
        names = (",".join(map(str, solvers)) if isinstance(solvers, (tuple, list))
                 else solvers)  # anything else is read as the text of --solvers
        request = build_request(
            system, names, grid, times, parameters=parameters, out=out, results=results,
            options={**options, "checkpoint": checkpoint, "reference": reference},
            use_cache=use_cache, overwrite=overwrite, progress=progress,
            command=_call(model, system, {
                "reference": reference, "solvers": solvers, "grid": grid, "times": times,
                "out": out, "results": results, "parameters": parameters,
                "use_cache": use_cache if not use_cache else None,
                "overwrite": overwrite or None, "fd_step": fd_step, **options}),
            missing="system=None reads the system from a DeepReach run folder; give "
                    "system= (a name, FILE.py:CLASS or an AbstractSystem) for this model")
        if "neural" not in request.solvers:
            raise UsageError(f"solvers={solvers!r}: the model is the neural solver's; include "
                             "neural")
        ctx = pipeline.run(request)
    finally:
        if ref is not None:
            foreign_model.release(ref)
    import json

    import pandas as pd

    folder = Path(ctx.out)
    return Verification(folder=folder, metrics=pd.read_csv(folder / "metrics.csv"),
                        manifest=json.loads((folder / "manifest.json").read_text()),
                        notes=list(ctx.notes), summary=summary(ctx))
