"""``--rollout-states FILE``: exactly the user's states are rolled out, each state's outcome
is written to the run folder, the statistics say the sample was given (issue 24)."""

import json

import numpy as np
import pandas as pd
import pytest

from reachbench import make_system
from reachbench.cli import main
from reachbench.core.errors import UsageError
from reachbench.core.state_file import read_states
from reachbench.evaluation.rollouts.given import read_outcomes

FAST = ["--grid", "15", "--times", "3", "--accuracy", "low", "--reference-check", "off",
        "--rollout-dt", "0.02"]


def _run(tmp_path, states, *extra, out="out"):
    return main(["run", "integrator2d", "--rollout-states", str(states), "--out",
                 str(tmp_path / out), "--results", str(tmp_path / "results"), *FAST, *extra])


def _states(tmp_path, array, name="states.npy"):
    path = tmp_path / name
    np.save(path, np.asarray(array, dtype=float))
    return path


@pytest.mark.parametrize("make, words", [
    (lambda d: d / "missing.npy", "no such file"),
    (lambda d: _states(d, np.zeros((4, 3))), "3 columns, but integrator2d has 2"),
    (lambda d: _states(d, np.zeros(4)), "shape (4,)"),
    (lambda d: _states(d, [[0.0, 0.0], [0.1, np.nan]]), "row 1 is not finite"),
    (lambda d: _states(d, [[0.0, 0.0], [0.0, 0.0], [2.5, 0.0]]), "row 2 (2.5, 0) lies outside"),
    (lambda d: (d / "s.txt").write_text("0,0\n") and d / "s.txt", "a .txt file"),
])
def test_a_bad_states_file_is_one_line_before_any_solve(tmp_path, capsys, make, words):
    code = _run(tmp_path, make(tmp_path))
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and words in err, err
    assert "--rollout-states" in err and not (tmp_path / "out").exists()


def test_states_with_a_draw_of_their_own_are_refused(tmp_path, capsys):
    code = _run(tmp_path, _states(tmp_path, np.zeros((3, 2))), "--rollout-samples", "5")
    err = capsys.readouterr().err
    assert code == 2 and "--rollout-samples 5 with --rollout-states" in err


def test_a_csv_with_a_header_reads_as_the_same_states(tmp_path):
    system = make_system("integrator2d")
    x = np.array([[0.5, -1.0], [1.25, 0.0]])
    (tmp_path / "s.csv").write_text("x,v\n0.5,-1\n1.25,0\n")
    assert np.array_equal(read_states(tmp_path / "s.csv", system), x)
    with pytest.raises(UsageError, match="2 columns, but dubins3d has 3"):
        read_states(tmp_path / "s.csv", make_system("dubins3d"))


def test_the_given_states_are_rolled_out_and_each_outcome_written(tmp_path):
    rng = np.random.default_rng(3)
    x = rng.uniform(-2.0, 2.0, size=(24, 2))
    assert _run(tmp_path, _states(tmp_path, x)) == 0
    folder = tmp_path / "out"
    rows = read_outcomes(folder / "rollout_states-grid-reference.csv")
    assert np.array_equal(rows["index"], np.arange(24))
    assert np.array_equal(rows["marked"], rows["value"] <= 0.0)  # reach: V <= 0 is marked
    assert 0 < rows["marked"].sum() < 24  # both kinds among the states
    assert set(rows["outcome"][~rows["marked"]]) == {"not marked"}
    assert set(rows["outcome"][rows["marked"]]) <= {"reached", "failed", "unverified"}
    assert np.all(rows["steps"][~rows["marked"]] == 0) and np.all(rows["steps"][rows["marked"]] >= 0)
    # exactly these states, in the file's order: the rollouts' own record agrees
    saved = np.load(folder / "rollouts" / "grid-reference.npz")
    assert np.array_equal(saved["x0"], x[rows["marked"]])
    assert np.array_equal(saved["failed"], rows["outcome"][rows["marked"]] == "failed")
    metrics = pd.read_csv(folder / "metrics.csv")
    ucb = metrics[(metrics.solver == "grid") & (metrics.metric == "rollout_failure_ucb_pct")]
    assert json.loads(ucb.details.iloc[0])["sample"] == "given"
    assert not (metrics.metric == "delta_level").any()  # it needs drawn samples: skipped
    manifest = json.loads((folder / "manifest.json").read_text())
    summary = manifest["evaluation"]["rollouts"]["grid/reference"]
    assert summary["sample"] == "given" and "skipped" in summary["delta"]
    report = (folder / "report.md").read_text()
    head = report.split("## ")[0]
    assert "given by --rollout-states, not drawn" in head and "delta-level recovery skipped" in report
