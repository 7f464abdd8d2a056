"""``evaluate_run`` on a run with a known-answer second solver (no neural package needed)."""

import json

import numpy as np
import pandas as pd
import pytest

from conftest import exact_vf
from reachbench import ValueFunction, make_system
from reachbench.core.errors import UsageError
from reachbench.evaluation.settings import EvaluationSettings
from reachbench.evaluation.stage import evaluate_run
from reachbench.harness.context import RunContext, SolverRecord
from reachbench.harness.run import _write_tables
from reachbench.reporting.stage import report_run
from reachbench.harness.spec import RunSpec

OPTIONS = {"accuracy": "low", "rollout_samples": 1500, "rollout_dt": 0.01,
           "rollout_epsilon": 0.02, "rollout_beta": 1e-4, "rollout_rounds": 4, "seed": 0}


def make_run(tmp_path, name="run", shift=0.05, options=None, mode="avoid"):
    """A finished run folder: exact reference ``grid`` and a ``shifted`` solver (optimistic
    for an avoid problem when ``shift > 0``, for a reach problem when ``shift < 0``)."""
    system = make_system("integrator2d", {"mode": mode, "u_max": "0.5", "d_max": "1.0"})
    ref = exact_vf(system, n=41, times=np.linspace(0, 1, 11))
    shifted = ValueFunction(ref.values + shift, ref.times, ref.grid)
    request = RunSpec.build(system, ("grid",), 41, 11, tmp_path / name,
                               options=dict(OPTIONS, **(options or {})),
                               results_dir=tmp_path / "results")
    folder = tmp_path / name
    folder.mkdir()
    ctx = RunContext(request, folder)
    ctx.values.update(grid=ref, shifted=shifted)
    ctx.models.update(grid=ref, shifted=shifted)
    # what the runners would say about themselves
    ctx.record(SolverRecord("grid", trained=False, parameters={"scheme": "first", "grid": [41, 41]}))
    ctx.record(SolverRecord("shifted", trained=True, parameters={"shift": shift}))
    evaluate_run(ctx)
    _write_tables(ctx)
    report_run(ctx)
    return ctx, folder


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    return make_run(tmp_path_factory.mktemp("eval"))


def _value(frame, solver, metric, tau=None, disturbance=None):
    sel = (frame.solver == solver) & (frame.metric == metric)
    if tau is not None:
        sel &= np.isclose(frame.tau, tau)
    if disturbance is not None:
        sel &= frame.disturbance == disturbance
    assert sel.sum() == 1, (solver, metric, tau, disturbance)
    return float(frame.loc[sel, "value"].iloc[0])


def test_value_metrics_have_the_known_answer(finished):
    _, folder = finished
    frame = pd.read_csv(folder / "metrics.csv")
    assert _value(frame, "shifted", "mse", 1.0) == pytest.approx(0.05**2)
    assert _value(frame, "shifted", "mae", 0.5) == pytest.approx(0.05)
    assert _value(frame, "shifted", "band_max_error", 1.0) == pytest.approx(0.05)
    # shifting V up shrinks the BRT: only false-safe errors
    assert _value(frame, "shifted", "false_safe_pct", 1.0) > 0
    assert _value(frame, "shifted", "false_unsafe_pct", 1.0) == 0
    assert {"run", "system", "solver", "metric", "value", "unit", "parameters"} <= set(frame.columns)
    params = json.loads(frame.loc[frame.solver == "grid", "parameters"].iloc[0])
    assert params["scheme"] == "first" and params["grid"] == [41, 41]


def test_rollouts_catch_the_optimistic_solver_and_recover_its_offset(finished):
    _, folder = finished
    frame = pd.read_csv(folder / "metrics.csv")
    bad = _value(frame, "shifted", "rollout_violation_rate_pct", disturbance="reference")
    good = _value(frame, "grid", "rollout_violation_rate_pct", disturbance="reference")
    assert bad > 5 * max(good, 0.1)
    ucb = _value(frame, "shifted", "rollout_violation_ucb_pct", disturbance="reference")
    assert ucb > bad
    # the solver is optimistic by exactly 0.05: that is the level to recover
    delta = _value(frame, "shifted", "delta_level", disturbance="reference")
    assert 0.04 < delta <= 0.05 + 0.01
    assert _value(frame, "shifted", "delta_verified", disturbance="reference") == 1
    assert _value(frame, "shifted", "conservatism_pct", disturbance="reference") == 0


def test_run_folder_holds_figures_reports_and_rollouts(finished):
    ctx, folder = finished
    figs = {f["path"] for f in ctx.manifest["evaluation"]["figures"]}
    assert "figures/value_comparison_shifted.png" in figs
    assert "figures/error_map_shifted.png" in figs
    assert "figures/rollouts_shifted-reference.png" in figs
    assert "figures/violations_shifted-reference.png" in figs
    for rel in figs:
        assert (folder / rel).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert (folder / "rollouts" / "shifted-reference.npz").is_file()
    md = (folder / "report.md").read_text()
    assert "Rollout verification" in md and "shifted [reference]" in md
    page = (folder / "report.html").read_text()
    assert "data:image/png;base64," in page and "<table>" in page
    assert 'src="figures' not in page and "http" not in page  # self-contained


def test_settings_reject_bad_options():
    with pytest.raises(UsageError, match="rollout-sampling"):
        EvaluationSettings.from_options({"rollout_sampling": "sometimes"})
    with pytest.raises(UsageError, match="rollout-epsilon"):
        EvaluationSettings.from_options({"rollout_epsilon": 2.0})
    with pytest.raises(UsageError, match="divides the horizon"):
        EvaluationSettings.from_options({"rollout_dt": 0.003}).check_horizon(1.0)
    assert not EvaluationSettings.from_options({"rollout_samples": 0}).rollouts
    assert EvaluationSettings.from_options({"profile": "ci"}).scenario_size == 409


def test_uniform_sampling_and_both_disturbances(tmp_path):
    ctx, folder = make_run(tmp_path, options={"rollout_sampling": "uniform",
                                              "rollout_disturbance": "both",
                                              "rollout_samples": 400, "rollout_rounds": 0})
    frame = pd.read_csv(folder / "metrics.csv")
    marked = frame[frame.metric == "rollout_marked_safe"]
    assert set(zip(marked.solver, marked.disturbance)) == {
        ("grid", "reference"), ("shifted", "reference"), ("shifted", "own")}
    # uniform sampling rolls out the marked-safe part of 400 uniform states
    assert (marked.value < 400).all() and (marked.value > 200).all()
    assert "delta_level" not in set(frame.metric)
    # V + 0.05 has the reference's gradient: both disturbance sources play the same inputs
    own = _value(frame, "shifted", "rollout_violations", disturbance="own")
    ref = _value(frame, "shifted", "rollout_violations", disturbance="reference")
    assert own == ref > 0


def test_the_one_pass_delta_level_names_its_method(tmp_path):
    _, folder = make_run(tmp_path, name="onepass", options={"delta_method": "one-pass"})
    frame = pd.read_csv(folder / "metrics.csv")
    rows = frame[(frame.solver == "shifted") & (frame.metric == "delta_level")]
    assert len(rows) == 1
    details = json.loads(rows["details"].iloc[0])
    assert details["method"] == "one-pass" and "marked safe" in details["guarantee"]
    # the optimistic solver needs a positive level; the exact reference needs none
    assert float(rows["value"].iloc[0]) > 0
    assert _value(frame, "grid", "delta_level", disturbance="reference") == 0


def test_a_bad_delta_method_is_refused():
    with pytest.raises(UsageError, match="--delta-method 'conformal'"):
        EvaluationSettings.from_options({"delta_method": "conformal"})
