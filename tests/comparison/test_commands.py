"""``reachbench report / compare / check`` and ``run`` end to end through the CLI."""

import shutil

import pandas as pd
import pytest

from reachbench.cli import main
from test_evaluation import make_run


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("cmd")
    _, a = make_run(root, "a", shift=0.05)
    _, b = make_run(root, "b", shift=0.02)
    return root, a, b


def _one_line_error(capsys, code, argv, needle):
    assert main(argv) == code
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and needle in err, err


def test_report_rebuilds_from_the_saved_folder_alone(runs, tmp_path, capsys):
    _, a, _ = runs
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("metrics.csv", "manifest.json"):
        shutil.copy(a / name, copy / name)
    shutil.copytree(a / "figures", copy / "figures")
    assert main(["report", str(copy)]) == 0
    assert "report.html" in capsys.readouterr().out
    md = (copy / "report.md").read_text()
    assert "volume_error_pct" in md and "figures/value_comparison_shifted.png" in md
    page = (copy / "report.html").read_text()
    assert page.count("data:image/png;base64,") == len(list((copy / "figures").glob("*.png")))
    assert md == (a / "report.md").read_text()  # same numbers as the run wrote


def test_check_passes_on_the_true_baseline_and_fails_on_a_doctored_one(runs, tmp_path, capsys):
    _, a, _ = runs
    base = tmp_path / "base.csv"
    assert main(["check", str(a), "--baseline", str(base), "--update"]) == 0
    frame = pd.read_csv(base)
    assert {"better", "abs_tol", "rel_tol"} <= set(frame.columns)
    assert "rollout_time" not in set(frame.metric)  # timings never enter a baseline
    assert main(["check", str(a), "--baseline", str(base)]) == 0
    assert "0 worse" in capsys.readouterr().out
    sel = (frame.solver == "shifted") & (frame.metric == "mse") & (frame.tau == 1.0)
    frame.loc[sel, ["value", "abs_tol", "rel_tol"]] = [1e-6, 1e-9, 0.0]
    doctored = tmp_path / "doctored.csv"
    frame.to_csv(doctored, index=False)
    assert main(["check", str(a), "--baseline", str(doctored)]) == 1
    out = capsys.readouterr().out
    assert "WORSE" in out and "mse @ tau=1" in out and "1 worse" in out


def test_check_update_keeps_tolerances(runs, tmp_path):
    _, a, b = runs
    base = tmp_path / "base.csv"
    main(["check", str(a), "--baseline", str(base), "--update"])
    frame = pd.read_csv(base)
    frame.loc[frame.metric == "iou", "rel_tol"] = 0.123
    frame.to_csv(base, index=False)
    main(["check", str(b), "--baseline", str(base), "--update"])
    again = pd.read_csv(base)
    assert set(again.loc[again.metric == "iou", "rel_tol"]) == {0.123}


def test_check_and_report_bad_inputs_exit_2(runs, tmp_path, capsys):
    _, a, _ = runs
    _one_line_error(capsys, 2, ["report", str(tmp_path / "nowhere")], "no such run folder")
    _one_line_error(capsys, 2, ["check", str(tmp_path / "nowhere"), "--baseline", "x.csv"],
                    "no such run folder")
    _one_line_error(capsys, 2, ["compare", str(a), str(tmp_path / "nowhere")], "no such run folder")
    base = tmp_path / "unknown.csv"
    pd.DataFrame([{"solver": "shifted", "metric": "warp_factor", "tau": "", "disturbance": "",
                   "value": 1.0, "unit": "", "better": "lower", "abs_tol": 0.0,
                   "rel_tol": 0.0}]).to_csv(base, index=False)
    _one_line_error(capsys, 2, ["check", str(a), "--baseline", str(base)], "warp_factor")
    _one_line_error(capsys, 2, ["check", str(a), "--baseline", str(tmp_path / "none.csv")],
                    "no such file")
    (tmp_path / "half").mkdir()
    _one_line_error(capsys, 2, ["report", str(tmp_path / "half")], "not a run folder")


def test_compare_tabulates_two_runs(runs, capsys):
    _, a, b = runs
    assert main(["compare", str(a), str(b)]) == 0
    out = capsys.readouterr().out
    assert "| shifted" in out and "B better" in out and "rollout_time" not in out


def test_run_end_to_end_and_bad_rollout_option(tmp_path, capsys):
    out = tmp_path / "air3d"
    argv = ["run", "air3d", "--solvers", "grid", "--grid", "15", "--accuracy", "low",
            "--results", str(tmp_path / "results"), "--rollout-samples", "300",
            "--rollout-dt", "0.02", "--rollout-epsilon", "0.1", "--rollout-beta", "0.01"]
    assert main(argv + ["--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "run folder:" in printed and "rollout_violations" in printed
    for rel in ("metrics.csv", "manifest.json", "report.md", "report.html", "grid/value.npz",
                "figures/brt_3d.png", "figures/violations_grid-reference.png"):
        assert (out / rel).is_file(), rel
    bad = tmp_path / "bad"
    _one_line_error(capsys, 2, argv[:-4] + ["--rollout-dt", "0.003", "--out", str(bad)],
                    "rollout-dt")
    assert not bad.exists() and not list(tmp_path.glob(".bad*"))
