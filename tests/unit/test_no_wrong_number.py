"""A number that cannot be trusted is refused or labelled, never printed with exit 0 (issue 20).

Non-finite model output and ``compare --csv``: each case ended with a wrong result and
exit 0, or a traceback, at commit 0851ba0.
"""

import json

import numpy as np
import pandas as pd
import pytest
import torch

from reachbench.cli import main
from reachbench import make_system

FAST = ["run", "integrator1d", "--grid", "21", "--accuracy", "low", "--times", "3",
        "--rollout-samples", "0", "--reference-check", "off"]


def _run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture
def checkpoint(tmp_path):
    """``checkpoint(nan=False)``: a native integrator1d model file (untrained; NaN weights)."""
    from neural import resolve_profile
    from neural.io.checkpoint import save_model
    from neural.training.trainer import build_model, model_config

    def make(nan=False):
        system = make_system("integrator1d")
        model = build_model(system, system.default_problem,
                            resolve_profile("ci", {}, system="integrator1d"), seed=0)
        if nan:
            with torch.no_grad():
                for p in model.parameters():
                    p.fill_(float("nan"))
        folder = tmp_path / ("nan-model" if nan else "model")
        folder.mkdir()
        save_model(folder, model, model_config(model))
        return folder / "model.pt"

    return make


@pytest.fixture
def mostly_nan(monkeypatch):
    """The network's V is NaN on 96 % of the domain (x > lo + 4 % of the width)."""
    import neural

    real = neural.NeuralValue.value

    def value(self, x, tau, *a, **kw):
        v = np.array(real(self, x, tau, *a, **kw), dtype=float)
        lo, hi = self.model.system.domain.lo[0], self.model.system.domain.hi[0]
        v[np.asarray(x)[..., 0] > lo + 0.04 * (hi - lo)] = np.nan
        return v

    monkeypatch.setattr(neural.NeuralValue, "value", value)


@pytest.mark.parametrize("where", [[], ["--eval-samples", "500"]], ids=["nodes", "samples"])
def test_a_model_nan_on_most_of_the_domain_is_refused(tmp_path, capsys, checkpoint, mostly_nan,
                                                      where):
    model = checkpoint()
    code, out, err = _run(capsys, *FAST, *where, "--solvers", "grid,neural", "--checkpoint", str(model),
                          "--out", str(tmp_path / "run"), "--results", str(tmp_path / "r"))
    assert code == 3, err
    assert err.count("\n") == 1 and "are NaN or infinite" in err and "--score-finite-part" in err
    assert "MSE" not in out and not (tmp_path / "run").exists()


def test_score_finite_part_scores_and_labels_it_partial(tmp_path, capsys, checkpoint, mostly_nan):
    model = checkpoint()
    out_dir = tmp_path / "run"
    code, out, err = _run(capsys, *FAST, "--solvers", "grid,neural", "--checkpoint", str(model),
                          "--score-finite-part", "--out", str(out_dir),
                          "--results", str(tmp_path / "r"))
    assert code == 0, err
    assert "PARTIAL" in out
    frame = pd.read_csv(out_dir / "metrics.csv")
    neural = frame[frame.solver == "neural"].set_index("metric").value
    grid = frame[frame.solver == "grid"].set_index("metric").value
    assert neural["partial_score"] == 1 and "partial_score" not in grid
    assert neural["nonfinite_pct"] > 90 and grid["nonfinite_values"] == 0
    head = (out_dir / "report.md").read_text().splitlines()[:8]
    assert any("PARTIAL" in line and "neural" in line for line in head), head
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["evaluation"]["nonfinite"]["neural"]["partial"] is True


def test_all_nan_weights_are_one_line_not_a_traceback(tmp_path, capsys, checkpoint):
    model = checkpoint(nan=True)
    code, _, err = _run(capsys, *FAST, "--solvers", "grid,neural", "--checkpoint", str(model),
                        "--out", str(tmp_path / "run"), "--results", str(tmp_path / "r"))
    assert code in (2, 3) and err.count("\n") == 1 and err.startswith("reachbench: error:"), err
    assert not (tmp_path / "run").exists()


def test_a_model_nan_everywhere_has_nothing_to_score(tmp_path, capsys, checkpoint, monkeypatch):
    import neural

    monkeypatch.setattr(neural.NeuralValue, "value",
                        lambda self, x, tau, *a, **kw: np.full(np.shape(x)[:-1], np.nan))
    model = checkpoint()
    for extra in ([], ["--score-finite-part"]):
        code, _, err = _run(capsys, *FAST, "--solvers", "grid,neural", "--checkpoint",
                            str(model), *extra, "--out", str(tmp_path / "run"),
                            "--results", str(tmp_path / "r"))
        assert code == 3 and err.count("\n") == 1, err
        assert "nothing finite to score" in err


def test_finite_solvers_report_zero_nonfinite_values(tmp_path, capsys):
    out_dir = tmp_path / "run"
    assert _run(capsys, *FAST, "--out", str(out_dir), "--results", str(tmp_path / "r"))[0] == 0
    frame = pd.read_csv(out_dir / "metrics.csv")
    rows = frame[frame.metric == "nonfinite_values"]
    assert list(rows.solver) == ["grid"] and rows.value.iloc[0] == 0
    assert "Non-finite" not in (out_dir / "report.md").read_text()


# -- compare --csv -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("compare")
    for name in ("a", "b"):
        assert main([*FAST, "--out", str(root / name), "--results", str(root / "r")]) == 0
    return root


def _snapshot(root):
    return {p: p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("target", ["a/metrics.csv", "a/manifest.json", "a/report.md",
                                    "a/grid/value.npz", "a/grid/new.csv", "notes.txt",
                                    "baseline.csv", "CACHE"])
def test_compare_csv_never_replaces_what_it_did_not_write(two_runs, capsys, target):
    root = two_runs
    (root / "notes.txt").write_text("my notes")
    if not (root / "baseline.csv").exists():
        assert main(["check", str(root / "a"), "--baseline", str(root / "baseline.csv"),
                     "--update"]) == 0
        capsys.readouterr()
    if target == "CACHE":
        target = next((root / "r" / "cache" / "grid").rglob("*.npz")).relative_to(root)
    before = _snapshot(root)
    for extra in ([], ["--overwrite"]):
        code, out, err = _run(capsys, "compare", str(root / "a"), str(root / "b"),
                              "--csv", str(root / target), *extra)
        assert code == 2 and out == "" and err.count("\n") == 1, err
        assert "--csv" in err
    assert _snapshot(root) == before


def test_compare_csv_replaces_its_own_table_only_with_overwrite(two_runs, tmp_path, capsys):
    table = tmp_path / "table.csv"
    args = ["compare", str(two_runs / "a"), str(two_runs / "b"), "--csv", str(table)]
    assert _run(capsys, *args)[0] == 0
    first = table.read_bytes()
    code, _, err = _run(capsys, *args)
    assert code == 2 and "--overwrite" in err and table.read_bytes() == first
    assert _run(capsys, *args, "--overwrite")[0] == 0
    assert pd.read_csv(table).columns.tolist()[:2] == ["solver", "metric"]


def test_a_training_of_months_is_refused_before_it_starts(tmp_path, capsys):
    # at 0851ba0 such a training started (prior_steps=1e9: an ETA of 114,418 minutes)
    out = tmp_path / "run"
    code, _, err = _run(capsys, "run", "air3d", "--solvers", "neural", "--profile", "ci",
                        "--neural-set", "steps=1000000000", "--out", str(out),
                        "--results", str(tmp_path / "r"))
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "point-steps" in err and "--max-point-steps" in err and "on one CPU thread" in err
    assert not out.exists()


def test_the_training_size_limit_is_a_flag(tmp_path, capsys):
    args = ["run", "air3d", "--solvers", "neural", "--profile", "ci", "--out",
            str(tmp_path / "run"), "--results", str(tmp_path / "r")]
    code, _, err = _run(capsys, *args, "--max-point-steps", "1000")
    assert code == 2 and "over the limit of 1e+03" in err, err
    code, _, err = _run(capsys, *args, "--max-point-steps", "0")
    assert code == 2 and "--max-point-steps 0: must be a positive integer" in err, err
