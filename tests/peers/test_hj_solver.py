"""The ``hj`` solver: hj_reachability (JAX) through the one generic system adapter.

Without the peers extra (CI) the first group still runs: the solver is listed as
unavailable and a run that asks for it is refused in one line. The rest needs
``pip install -e '.[peers]'`` and is skipped, with that reason, without it; the
skip test finds the packages without importing JAX into this process.

Tolerances (measured with hj_reachability 0.7.0 / jax 0.10.2, float64, CFL 0.75):

* When both solvers take the same time steps (every saved interval shorter than one
  CFL step) they agree to round-off: max |V_hj - V_grid| = 7e-16 on Air3D 21^3
  (low). That is the proof that adapter, Hamiltonian, dissipation, boundaries and
  clamp are the same discretisation.
* Otherwise the two split an interval differently (the grid: equal steps; hj: full
  CFL steps and the remainder), a difference of the size of the time-discretisation
  error. Air3D 21^3 to T = 0.5: RMS 2.6e-6 / max 1.4e-5 (low), RMS 1.8e-5 / max
  3.7e-4 (medium); advection2d 41^2 (medium, BRS) RMS 2.0e-4 / max 2.1e-3. The
  grid's own change when its CFL number is halved is 10 to 100 times larger on
  Air3D (RMS 2e-4 to 5e-4, max 2e-3 to 3e-3), so each case asserts that
  the peer's disagreement stays below it, besides a fixed bound of about 5x the measurement.
"""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from reachbench.cli import main
from reachbench.harness import solvers
from reachbench.harness.solvers import SOLVERS

INSTALL = "pip install -e '.[peers]'"
needs_peers = pytest.mark.skipif(SOLVERS["hj"].unavailable() is not None,
                                 reason=f"hj_reachability and jax are not installed ({INSTALL})")


@pytest.fixture
def without_jax(monkeypatch):
    """Make the availability check see no jax and no hj_reachability."""
    real = solvers.module_available
    monkeypatch.setattr(solvers, "module_available",
                        lambda name: name not in ("jax", "hj_reachability") and real(name))


# -- without the peers ----------------------------------------------------------------
@pytest.mark.parametrize("names", ["hj", "grid,hj"])
def test_a_run_without_jax_is_refused_in_one_line_and_writes_nothing(
        tmp_path, capsys, without_jax, names):
    out, results = tmp_path / "run", tmp_path / "results"
    code = main(["run", "air3d", "--solvers", names, "--grid", "11",
                 "--out", str(out), "--results", str(results)])
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and INSTALL in err and "jax" in err, err
    assert not out.exists() and not results.exists()


def test_list_solvers_marks_hj_unavailable_with_the_install_command(capsys, without_jax):
    assert main(["list", "solvers"]) == 0
    lines = {line.split()[0]: line for line in capsys.readouterr().out.splitlines()}
    assert set(lines) >= {"grid", "neural", "hj"}
    assert f"[unavailable: needs jax and hj_reachability, not installed: {INSTALL}]" in lines["hj"]
    assert "unavailable" not in lines["grid"] + lines["neural"]


def test_help_and_list_import_no_jax():
    code = ("import sys, reachbench, reachbench.cli\n"
            "try:\n    reachbench.cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "reachbench.cli.main(['list', 'solvers'])\n"
            "print(sorted(m for m in ('jax', 'hj_reachability', 'torch', 'numba') "
            "if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip().splitlines()[-1] == "[]"


@pytest.mark.parametrize("flag,message", [
    (["--dissipation", "local"], "--dissipation 'local': the hj solver"),
    (["--problem", "brat"], "needs an obstacle"),
])
def test_options_hj_cannot_honour_are_refused(tmp_path, capsys, monkeypatch, flag, message):
    monkeypatch.setattr(solvers, "module_available", lambda name: True)  # refused before use
    out = tmp_path / "run"
    code = main(["run", "air3d", "--solvers", "hj", "--grid", "11", *flag,
                 "--out", str(out), "--results", str(tmp_path / "results")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and message in err, err
    assert not out.exists()


def test_a_system_that_is_not_control_affine_is_refused(monkeypatch):
    from types import SimpleNamespace

    from reachbench.core.errors import UsageError
    from reachbench.harness.runners import hj

    monkeypatch.setattr(solvers, "module_available", lambda name: True)
    request = SimpleNamespace(system=SimpleNamespace(name="odd"), options={})
    with pytest.raises(UsageError, match="odd is not control-affine"):
        hj.validate_options(request)


# -- with the peers ----------------------------------------------------------------------
def _both(tmp_path, system_name, n, accuracy, times=3, horizon=None, cfl=0.75):
    """(V_hj, V_grid, V_grid at half the CFL number) of one problem."""
    import gridsolver as gs

    from reachbench.core.systems import make_system
    from reachbench.harness.runners import hj
    from reachbench.harness.spec import RunSpec

    system = make_system(system_name, {} if horizon is None else {"horizon": horizon})
    spec = RunSpec.build(system, ("hj",), n, times, tmp_path / "run", results_dir=tmp_path / "r",
                         options={"accuracy": accuracy, "cfl": cfl})
    hj.validate_options(spec)
    peer = hj.solve(spec, hj.cache_spec(spec))
    problem = system.default_problem
    grid = [gs.solve(system, spec.grid, spec.times, gs.SolverSettings.with_accuracy(accuracy, cfl=c),
                     problem=problem) for c in (cfl, cfl / 2)]
    assert peer.values.shape == grid[0].values.shape and peer.values.dtype == np.float64
    np.testing.assert_array_equal(peer.times, grid[0].times)
    return peer.values, grid[0].values, grid[1].values


def _rms(d):
    return float(np.sqrt(np.mean(d**2)))


@needs_peers
def test_same_time_steps_agree_to_round_off(tmp_path):
    from reachbench.core.cfl import max_cfl_rate
    from reachbench.core.grid import Grid
    from reachbench.core.systems import make_system

    system = make_system("air3d")
    dt = 0.75 / max_cfl_rate(system, Grid.for_system(system, 21))
    n_times = 21  # 20 intervals of 0.5 dt: one step each, for both solvers
    peer, grid, _ = _both(tmp_path, "air3d", 21, "low", times=n_times, horizon=10 * dt)
    assert np.abs(peer - grid).max() <= 1e-12


@needs_peers
@pytest.mark.parametrize("system,n,accuracy,horizon,rms_tol,max_tol", [
    ("air3d", 21, "low", 0.5, 2e-5, 1e-4),
    ("air3d", 21, "medium", 0.5, 1e-4, 2e-3),
    ("integrator1d", 41, "low", None, 1e-12, 1e-12),
    ("integrator2d", 41, "low", None, 1e-12, 1e-12),
    ("reachavoid1d", 81, "medium", None, 1e-12, 1e-12),  # BRAT
    ("advection2d", 41, "medium", None, 1e-3, 1e-2),  # BRS, no inputs at all
])
def test_hj_agrees_with_the_grid_solver(tmp_path, system, n, accuracy, horizon, rms_tol, max_tol):
    peer, grid, grid_half_cfl = _both(tmp_path, system, n, accuracy, horizon=horizon)
    diff, own = peer - grid, grid_half_cfl - grid
    for k in range(1, len(diff)):
        assert _rms(diff[k]) <= rms_tol and np.abs(diff[k]).max() <= max_tol, k
        assert _rms(diff[k]) <= max(_rms(own[k]), 1e-12), k  # below the grid's own dt error


@needs_peers
def test_a_run_with_grid_neural_and_hj_gives_one_report_and_reuses_the_cache(tmp_path, capsys):
    out, results = tmp_path / "run", tmp_path / "results"
    args = ["run", "air3d", "--solvers", "grid,neural,hj", "--grid", "21", "--accuracy", "low",
            "--profile", "ci", "--rollout-samples", "0", "--out", str(out), "--results", str(results)]
    assert main(args) == 0
    stdout = capsys.readouterr().out
    assert "hj: solved air3d on 21x21x21" in stdout
    metrics = pd.read_csv(out / "metrics.csv")
    assert set(metrics.solver) == {"grid", "neural", "hj"}
    hj_rows = metrics[metrics.solver == "hj"].set_index("metric")
    assert hj_rows.loc["solve_time", "value"] > 0 and hj_rows.loc["cache_hit", "value"] == 0
    scored = metrics[(metrics.solver == "hj") & metrics.metric.isin(["mse", "max_error"])]
    assert len(scored) >= 2 and (scored.value < 1e-3).all()  # scored against the grid
    manifest = json.loads((out / "manifest.json").read_text())
    record = manifest["solver_records"]["hj"]
    assert record["trained"] is False and record["cache_key"]
    assert record["parameters"]["versions"]["hj-reachability"]
    with np.load(out / "hj" / "value.npz") as data:
        assert data["values"].shape == (11, 21, 21, 21)
    report = (out / "report.md").read_text()
    assert all(name in report for name in ("grid", "neural", "hj"))
    assert (out / "figures" / "value_comparison_hj.png").exists()

    assert main(args + ["--overwrite"]) == 0
    assert "hj: reused cached solution" in capsys.readouterr().out
    again = pd.read_csv(out / "metrics.csv")
    assert again[(again.solver == "hj") & (again.metric == "cache_hit")].value.item() == 1.0
