"""The two sides of the BRT volume split, by the problem's sense, in tables read back.

:func:`reachbench.evaluation.scoring.metrics.brt_errors` names the sides by the sense
(``system.mode``): ``false_safe_pct`` / ``false_unsafe_pct`` for avoid,
``false_reach_pct`` / ``false_unreach_pct`` for reach and reach-avoid. Before issue 26
a reach problem's split carried the avoid names with the meaning of the sides
swapped (its ``false_safe_pct`` was truly able to reach, marked unable: the
conservative side); :func:`current_names` reads such run folders and baselines under
today's names, so that ``report``, ``compare`` and ``check`` keep working on them.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from reachbench.evaluation.scoring.metrics import VOLUME_SPLIT, split_names
from reachbench.evaluation.rollouts.outcomes import TERMS

#: A reach problem's split under its names before issue 26 -> today's names.
LEGACY_REACH = {"false_safe_pct": "false_unreach_pct", "false_unsafe_pct": "false_reach_pct"}
#: The 95 % bound a reach problem carried then: of the conservative side, which has none now.
LEGACY_REACH_BOUND = "false_safe_ucb95_pct"


#: What the split means, per sense (a bullet of the report's definitions).
SPLIT_DEFINITION = {
    "avoid": "BRT = {V <= 0}; a state is marked safe when V(x, T) > 0. False-safe: truly unsafe "
             "(reference V <= 0) but marked safe, the dangerous error; false-unsafe: the "
             "reverse. BRT volume error = false-safe + false-unsafe (the DeepReach paper's "
             "definition). IoU = |both BRTs| / |either BRT|.",
    "reach": "Reach set = {V <= 0}: the states that can reach the target in time (avoiding "
             "the obstacle, for reach-avoid); a state is marked able to reach it when "
             "V(x, T) <= 0. False-reach: marked able to reach it but truly unable (reference "
             "V > 0), the dangerous error; false-unreach: the reverse. Volume error = "
             "false-reach + false-unreach. IoU = |both sets| / |either set|.",
}


def frame_sense(frame, manifest: Mapping[str, Any] | None = None) -> str:
    """``"avoid"`` or ``"reach"``: the sense of the run a metric table comes from.

    Today's reach names, or the reach problem's rollout counts, say ``"reach"``;
    otherwise the manifest's system does (its ``mode`` parameter, or the built-in
    class's), for a folder written before the names followed the sense.
    """
    names = set(frame["metric"]) if len(frame) else set()
    if names & {*VOLUME_SPLIT["reach"], TERMS["reach"]["marked"]}:
        return "reach"
    system = (manifest or {}).get("system") or {}
    mode = (system.get("parameters") or {}).get("mode")
    if mode is None:
        from reachbench.core.systems import SYSTEMS

        mode = getattr(SYSTEMS.get(system.get("name")), "mode", None)
    return "reach" if mode == "reach" else "avoid"


def current_names(frame, sense: str):
    """``frame`` with a reach problem's split under today's names (see the module docstring).

    A frame that already has today's names, or is of an avoid problem, is returned as
    it is. The old conservative-side bound (``false_safe_ucb95_pct`` of a reach
    problem) is left out: no run writes it any more.
    """
    names = set(frame["metric"]) if len(frame) else set()
    if sense != "reach" or names & set(VOLUME_SPLIT["reach"]) or not names & set(LEGACY_REACH):
        return frame
    out = frame[frame["metric"] != LEGACY_REACH_BOUND].copy()
    out["metric"] = out["metric"].replace(LEGACY_REACH)
    return out


def split_legend(metrics: Iterable[str]) -> str | None:
    """One line saying which side of the split among ``metrics`` is the dangerous one.

    ``None`` when ``metrics`` hold neither side of any sense.
    """
    shown = set(metrics)
    parts = []
    for sense in VOLUME_SPLIT:
        danger, conservative, _ = split_names(sense)
        if shown & {danger, conservative}:
            parts.append(f"{danger} is the dangerous side of a{'n' * (sense == 'avoid')} "
                         f"{sense} problem, {conservative} the conservative one")
    return ("volume split: " + "; ".join(parts)) if parts else None
