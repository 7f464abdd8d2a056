"""Each given state's outcome (``--rollout-states``), one row per state of the user's file.

``rollout_states-SOLVER-DISTURBANCE.csv`` in the run folder lets a user hold the verdict
state by state against another tool's (DeepReach's own verification code above all):

``index`` (the row of the file), ``value`` (the solver's V at the horizon), ``marked``
(1 where the solver claims its good outcome: V > 0 avoid, V <= 0 reach), ``outcome``
(``not marked``; avoid: ``safe``, ``violated``, ``unverified``; reach: ``reached``,
``failed``, ``unverified``), ``min_target`` (the least l(x) along the steps simulated) and
``steps`` (Euler steps simulated: a trajectory stops once its outcome is decided, which
leaves the outcome as the full simulation's).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

#: Outcome words per sense: (good, bad).
WORDS = {"avoid": ("safe", "violated"), "reach": ("reached", "failed")}
COLUMNS = ("index", "value", "marked", "outcome", "min_target", "steps")


def file_name(name: str, disturbance: str) -> str:
    """The outcomes file of solver ``name`` under disturbance ``disturbance``."""
    return f"rollout_states-{name}-{disturbance}.csv"


def outcomes(result, keep: np.ndarray, n: int) -> list[str]:
    """The outcome word of each of the ``n`` given states (``keep``: those rolled out)."""
    good, bad = WORDS[result.sense]
    words = np.where(result.failed, bad, np.where(result.unverified, "unverified", good))
    out = np.full(n, "not marked", dtype=object)
    out[np.flatnonzero(keep)] = words
    return out.tolist()


def write_outcomes(folder: Path, name: str, disturbance: str, states: np.ndarray,
                   values: np.ndarray, keep: np.ndarray, result) -> str:
    """Write the outcomes file into the run folder ``folder``; returns its name.

    Parameters
    ----------
    folder : Path
        The run folder (being assembled).
    name, disturbance : str
        The solver and where its rollouts' disturbance came from.
    states : ndarray (N, n)
        The given states, in the file's order.
    values : ndarray (N,)
        The solver's V at the horizon at each.
    keep : ndarray of bool (N,)
        The states it marks (rolled out, in order: ``result``'s rows).
    result : RolloutResult
        The rollouts of ``states[keep]``.
    """
    from reachbench.core.io import atomic_open

    n = int(states.shape[0])
    keep = np.asarray(keep, dtype=bool)
    words = outcomes(result, keep, n)
    min_l = np.full(n, np.nan)
    steps = np.zeros(n, dtype=np.int64)
    min_l[keep], steps[keep] = result.min_target, result.steps_simulated
    lines = [",".join(COLUMNS)]
    for i in range(n):
        lines.append(f"{i},{float(values[i])!r},{int(keep[i])},{words[i]},"
                     f"{float(min_l[i])!r},{int(steps[i])}")
    fname = file_name(name, disturbance)
    with atomic_open(Path(folder) / fname, "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return fname


def read_outcomes(path) -> dict[str, np.ndarray]:
    """The columns of an outcomes file (tests, and a user holding it against another tool)."""
    import csv

    with open(path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    return {"index": np.array([int(r["index"]) for r in rows]),
            "value": np.array([float(r["value"]) for r in rows]),
            "marked": np.array([r["marked"] == "1" for r in rows]),
            "outcome": np.array([r["outcome"] for r in rows]),
            "min_target": np.array([float(r["min_target"]) for r in rows]),
            "steps": np.array([int(r["steps"]) for r in rows])}
