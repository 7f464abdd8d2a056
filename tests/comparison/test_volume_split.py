"""The volume split is named by the problem's sense (issue 26).

For a reach problem the set ``{V <= 0}`` is the states that can reach the target, so
the dangerous error is a state marked able to reach it that cannot (``false_reach_pct``);
under the avoid names it was filed as ``false_unsafe_pct``, "truly safe states marked
unsafe", and the headline showed the conservative side as "false-safe".
"""

import json
import shutil

import pandas as pd
import pytest

from conftest import exact_vf
from reachbench import ValueFunction, make_system
from reachbench.cli import main
from reachbench.evaluation.scoring.values import score_samples
from reachbench.harness.context import RunContext
from reachbench.harness.spec import RunSpec
from test_evaluation import _value, make_run

AVOID = {"false_safe_pct", "false_unsafe_pct", "false_safe_ucb95_pct"}
#: The names a reach run wrote before issue 26.
OLD = {"false_reach_pct": "false_unsafe_pct", "false_unreach_pct": "false_safe_pct"}


@pytest.fixture(scope="module")
def reach_run(tmp_path_factory):
    # V shifted down grows the solver's set: every disagreement is a false reach
    return make_run(tmp_path_factory.mktemp("split"), "reach", shift=-0.05, mode="reach",
                    options={"rollout_samples": 0})


def test_a_reach_run_names_its_split_by_the_problem(reach_run):
    ctx, folder = reach_run
    frame = pd.read_csv(folder / "metrics.csv")
    assert not set(frame.metric) & AVOID
    danger = _value(frame, "shifted", "false_reach_pct", 1.0)
    assert danger > 0 and _value(frame, "shifted", "false_unreach_pct", 1.0) == 0
    assert _value(frame, "shifted", "volume_error_pct", 1.0) == pytest.approx(danger)
    notes = " ".join(ctx.manifest["evaluation"]["notes"])
    assert f"(false-reach {danger:.3g} %, the dangerous side; false-unreach 0 %)" in notes
    md = (folder / "report.md").read_text()
    assert "false-reach % (dangerous)" in md and "false-safe" not in md
    assert "False-reach: marked able to reach it but truly unable" in md


def _legacy_copy(ctx, folder, where):
    """``folder`` as a run written before issue 26 left it: the avoid names on a reach run,
    whose manifest names its system as ``reachbench run`` writes it."""
    shutil.copytree(folder, where)
    manifest = json.loads((where / "manifest.json").read_text())
    manifest["system"] = {"name": ctx.system.name, "parameters": ctx.system.parameters()}
    (where / "manifest.json").write_text(json.dumps(manifest))
    frame = pd.read_csv(where / "metrics.csv")
    frame["metric"] = frame["metric"].replace(OLD)
    frame.to_csv(where / "metrics.csv", index=False)
    return where


def test_compare_and_report_read_a_reach_folder_with_the_old_names(reach_run, tmp_path, capsys):
    ctx, folder = reach_run
    old = _legacy_copy(ctx, folder, tmp_path / "old")
    assert main(["compare", str(old), str(folder)]) == 0
    out = capsys.readouterr().out
    assert "only in" not in out and "false_reach_pct @ tau=1" in out
    assert ("volume split: false_reach_pct is the dangerous side of a reach problem, "
            "false_unreach_pct the conservative one") in out
    assert main(["report", str(old)]) == 0
    assert "false-reach % (dangerous)" in (old / "report.md").read_text()


def test_check_reads_a_baseline_with_the_old_names(reach_run, tmp_path, capsys):
    _, folder = reach_run
    base = tmp_path / "base.csv"
    assert main(["check", str(folder), "--baseline", str(base), "--update"]) == 0
    frame = pd.read_csv(base)
    assert {"false_reach_pct", "false_unreach_pct"} <= set(frame.metric)
    frame["metric"] = frame["metric"].replace(OLD)
    frame.to_csv(base, index=False)
    capsys.readouterr()
    assert main(["check", str(folder), "--baseline", str(base), "--all"]) == 0
    out = capsys.readouterr().out
    assert "0 worse" in out and "false_reach_pct @ tau=1" in out
    assert "false_reach_pct is the dangerous side" in out
    assert main(["check", str(folder), "--baseline", str(base), "--update"]) == 0
    assert not set(pd.read_csv(base).metric) & AVOID  # rewritten under today's names


def test_an_avoid_run_keeps_its_names(tmp_path, capsys):
    _, folder = make_run(tmp_path, "avoid", options={"rollout_samples": 0})
    frame = pd.read_csv(folder / "metrics.csv")
    assert _value(frame, "shifted", "false_safe_pct", 1.0) > 0
    assert not set(frame.metric) & {"false_reach_pct", "false_unreach_pct"}
    assert "false-safe % (dangerous)" in (folder / "report.md").read_text()
    assert main(["compare", str(folder), str(folder)]) == 0
    assert "false_safe_pct is the dangerous side of an avoid problem" in capsys.readouterr().out


def test_sampled_scores_bound_the_dangerous_side_of_a_reach_problem(tmp_path):
    system = make_system("integrator2d", {"mode": "reach"})
    ref = exact_vf(system, n=21, times=(0.0, 1.0))
    app = ValueFunction(ref.values - 0.05, ref.times, ref.grid)  # a larger set: false reach
    spec = RunSpec.build(system, ("grid",), 21, 2, tmp_path / "run", results_dir=tmp_path / "r")
    ctx = RunContext(spec, tmp_path)
    score_samples(ctx, "x", app, ref, ref.grid.states().reshape(-1, 2), (1.0,), 0.05)
    rows = {r["metric"]: r["value"] for r in ctx.rows}
    assert rows["false_reach_pct"] > 0 and rows["false_unreach_pct"] == 0
    assert rows["false_reach_ucb95_pct"] > rows["false_reach_pct"]
    assert not AVOID & set(rows)
