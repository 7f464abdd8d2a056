"""The rollout section of a run's report, worded for the problem's sense.

Avoid problems claim that a state marked safe stays out of the target; reach (and
reach-avoid) problems claim that a state marked able to reach gets there within T (for
a BRAT: without touching the obstacle first). The metric names differ per sense
(:data:`reachbench.evaluation.rollouts.outcomes.TERMS`); so do the table's headings, the claim the
delta-level guarantees and the sentence that states it.
"""

from __future__ import annotations

from typing import Any

from reachbench.evaluation.rollouts.outcomes import TERMS
from reachbench.reporting.blocks import Bullets, Heading, Paragraph, Table, fmt

#: Columns every sense shows after its own (metric, heading).
_COMMON_TAIL = (("rollout_unverified", "unverified"),
                ("rollout_unverified_as_failed_ucb_pct", "95 % UCB, unverified as failed %"),
                ("conservatism_pct", "conservatism %"), ("rollout_left_domain_pct", "left box %"),
                ("rollout_time", "time s"))
WORDS = {
    "avoid": {"marked": "marked safe", "failures": "violations", "extra": (
        ("rollout_start_in_target", "of which at t=0"),),
        "claim": "A violation is entering the target within T.",
        "start": "initial states the solver marks safe (V > 0)", "bad": "is unsafe",
        "set": "{{V > {}}}"},
    "reach": {"marked": "marked able to reach", "failures": "failures", "extra": (
        ("rollout_obstacle_hits", "of which obstacle"),),
        "claim": "A failure is not reaching the target within T (reach-avoid: or touching "
                 "the obstacle first).",
        "start": "initial states the solver marks able to reach the target (V <= 0)",
        "bad": "fails to reach the target", "set": "{{V <= {}}}"},
}


def _columns(sense: str):
    t, w = TERMS[sense], WORDS[sense]
    return ((t["marked"], w["marked"]), (t["failures"], w["failures"]), *w["extra"],
            (t["rate"], "rate %"), (t["ucb"], "95 % UCB %"), *_COMMON_TAIL)


def _delta_columns(sense: str):
    t = TERMS[sense]
    return (("delta_level", "delta"), ("delta_verified", "verified"), ("delta_rounds", "rounds"),
            ("delta_samples", "N / round"), ("delta_epsilon", "epsilon"), ("delta_beta", "beta"),
            (t["volume"], "recovered volume %"), (t["false"], "of it wrong by the reference %"))


def rollout_section(lookup, solvers, ev) -> list[Any]:
    """Blocks of the rollout section (none when the run rolled nothing out)."""
    out: list[Any] = []
    settings = ev.get("settings") or {}
    for sense in ("avoid", "reach"):
        marked = TERMS[sense]["marked"]
        keys = sorted({(s, d) for (s, m, _, d) in lookup if m == marked},
                      key=lambda k: (solvers.index(k[0]) if k[0] in solvers else 99, k[1]))
        if not keys:
            continue
        w, cols, dcols = WORDS[sense], _columns(sense), _delta_columns(sense)
        out += [Heading("Rollout verification"), Paragraph(
            f"Closed-loop rollouts over [0, T] with forward Euler, dt = {settings.get('dt')}, "
            f"from {w['start']} ({settings.get('sampling')} sampling). Each solver steers with "
            "its own gradient; the disturbance plays the worst case of the value function in "
            f"brackets. {w['claim']} Unverified: a good outcome reached after leaving the "
            "disturbance field's box while the outcome was still open.")]
        rows = [[f"{s} [{d}]"] + [fmt(lookup.get((s, m, "", d))) for m, _ in cols]
                for s, d in keys]
        out.append(Table(["controller [disturbance]"] + [h for _, h in cols], rows))
        drows = [[f"{s} [{d}]"] + [fmt(lookup.get((s, m, "", d))) for m, _ in dcols]
                 for s, d in keys if (s, "delta_level", "", d) in lookup]
        if not drows:
            continue
        out.append(Paragraph("Scenario-optimisation delta-level recovery (Lin & Bansal): the "
                             f"level beyond which no sampled state {w['bad']}, and the volume "
                             "of the set it leaves."))
        out.append(Table(["controller [disturbance]"] + [h for _, h in dcols], drows))
        lines = []
        for s, d in keys:
            delta = lookup.get((s, "delta_level", "", d))
            if delta is None:
                continue
            eps, beta = lookup.get((s, "delta_epsilon", "", d)), lookup.get((s, "delta_beta", "", d))
            where = w["set"].format(fmt(delta))
            if lookup.get((s, "delta_verified", "", d)) == 1:
                lines.append(f"{s} [{d}]: with confidence 1 - {fmt(beta)}, at most "
                             f"{fmt(100 * eps)} % of {where} {w['bad']}.")
            else:
                lines.append(f"{s} [{d}]: no guarantee; {w['failures']} remained after the last "
                             f"round (delta {fmt(delta)}).")
        out.append(Bullets(lines))
    return out
