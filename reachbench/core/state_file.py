"""A user's own initial states (``--rollout-states FILE``): read and checked before any solve.

The file is a ``.npy`` array or a ``.csv`` table (comma-separated numbers, an optional
header line of names) of ``N x n`` states in the system's units. Every problem is one
:class:`~reachbench.core.errors.UsageError` line naming the file, the problem and the fix.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from reachbench.core.errors import UsageError

FLAG = "--rollout-states"
#: Periodic coordinates may lie a hair beyond their period's ends (they are wrapped).
TOLERANCE = 1e-9


def read_states(path, system=None) -> np.ndarray:
    """The states of ``path`` as a float64 array ``(N, n)``, checked against ``system``.

    Parameters
    ----------
    path : str or Path
        A ``.npy`` or ``.csv`` file.
    system : AbstractSystem, optional
        When given: ``n`` must be its state dimension and every state must lie in its
        domain box (periodic axes are wrapped, so any finite angle is in).

    Raises
    ------
    UsageError
        Missing or unreadable file, another suffix, not two-dimensional, no rows, the
        wrong number of columns, a non-finite value, a state outside the domain.
    """
    where = f"{FLAG} {path}"
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"{where}: no such file; give a .npy or .csv of N x n states")
    suffix = p.suffix.lower()
    if suffix not in (".npy", ".csv"):
        raise UsageError(f"{where}: a {suffix or 'suffix-less'} file; give a .npy or .csv "
                         "of N x n states")
    states = _load(p, suffix, where)
    if states.ndim == 1 and states.size and system is not None and system.state_dim == 1:
        states = states[:, None]
    if states.ndim != 2 or states.shape[0] == 0:
        raise UsageError(f"{where}: holds an array of shape {states.shape}; give N x n states "
                         "(one row per state), N >= 1")
    if system is None:
        return states
    n = system.state_dim
    if states.shape[1] != n:
        raise UsageError(f"{where}: {states.shape[1]} columns, but {system.name} has "
                         f"{n} state coordinates; give N x {n} states")
    bad = ~np.isfinite(states).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise UsageError(f"{where}: row {i} is not finite ({_row(states[i])}); "
                         f"{int(bad.sum())} such rows in all")
    lo, hi = np.array(system.domain.lo, float), np.array(system.domain.hi, float)
    per = list(system.periodic_axes)
    lo[per], hi[per] = -np.inf, np.inf
    out = np.any((states < lo - TOLERANCE) | (states > hi + TOLERANCE), axis=1)
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise UsageError(f"{where}: row {i} ({_row(states[i])}) lies outside {system.name}'s "
                         f"domain {_box(system)}; {int(out.sum())} such rows in all")
    return states


def _load(p: Path, suffix: str, where: str) -> np.ndarray:
    try:
        if suffix == ".npy":
            data = np.load(p, allow_pickle=False)  # plain numbers only: no code from a file
        else:
            data = _read_csv(p)
        return np.asarray(data, dtype=np.float64)
    except (ValueError, OSError, TypeError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise UsageError(f"{where}: not a readable array of numbers ({first})") from None


def _read_csv(p: Path) -> np.ndarray:
    lines = [ln for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip()]
    if lines and not _numeric(lines[0]):
        lines = lines[1:]  # a header of names
    rows = [[float(v) for v in ln.split(",")] for ln in lines]
    if len({len(r) for r in rows}) > 1:
        raise ValueError("rows of different lengths")
    return np.array(rows, dtype=np.float64).reshape(len(rows), -1 if rows else 0)


def _numeric(line: str) -> bool:
    try:
        [float(v) for v in line.split(",")]
    except ValueError:
        return False
    return True


def _row(x: np.ndarray) -> str:
    return ", ".join(f"{v:.6g}" for v in x)


def _box(system) -> str:
    dom = system.domain
    return " x ".join(f"[{a:g}, {b:g}]" for a, b in zip(dom.lo, dom.hi))
