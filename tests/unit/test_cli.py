"""The command line: one-line errors with exit code 2, light imports, the run folder."""

import json
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from reachbench.cli import main


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


BAD_INPUTS = [
    (["run", "air4d"], "unknown system 'air4d'; choose from: "),
    (["run", "air3d", "--solvers", "grid,magic"], "--solvers 'grid,magic': unknown solver 'magic'; choose from: grid, neural"),
    (["run", "air3d", "--grid", "0"], "--grid '0': grid sizes must be positive"),
    (["run", "air3d", "--grid", "-5"], "grid sizes must be positive"),
    (["run", "air3d", "--grid", "ten"], "--grid 'ten': expected a positive integer"),
    (["run", "air3d", "--grid", "11,11"], "air3d needs 3 sizes"),
    (["run", "air3d", "--horizon", "0"], "--horizon 0.0: must be a positive"),
    (["run", "air3d", "--set", "speed=3"], "unknown parameter 'speed' for system 'air3d'; valid: "),
    (["run", "air3d", "--set", "omega_max"], "expected NAME=VALUE"),
    (["run", "air3d", "--accuracy", "extreme"], "invalid choice: 'extreme'"),
    (["run", "air3d", "--frobnicate"], "unrecognized arguments: --frobnicate"),
    (["run", "air3d", "--cfl", "2"], "--cfl 2.0: must lie in (0, 1]"),
    (["run", "air3d", "--times", "1"], "--times 1: save between 2"),
    (["run", "integrator1d", "--problem", "brat"], "needs an obstacle"),
    (["run", "air3d", "--grid", "2001"], "needs an estimated"),
]


@pytest.mark.parametrize("args,message", BAD_INPUTS)
def test_bad_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, args, message):
    out_dir, results = tmp_path / "run", tmp_path / "results"
    argv = args + ["--out", str(out_dir), "--results", str(results)]
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's own errors exit directly
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2
    assert err.count("\n") == 1 and message in err, err
    assert not out_dir.exists() and not results.exists()


def test_errors_from_main_are_one_line(tmp_path, capsys):
    code, out, err = _run(["run", "air4d", "--out", str(tmp_path / "r")], capsys)
    assert code == 2 and err.count("\n") == 1 and err.startswith("reachbench: error: unknown system")


def test_help_and_import_do_not_load_torch_or_numba():
    code = ("import sys, reachbench, reachbench.cli\n"
            "try:\n    reachbench.cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('torch', 'numba') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip().splitlines()[-1] == "[]"


def test_list_systems_shows_parameters(capsys):
    code, out, _ = _run(["list", "systems"], capsys)
    assert code == 0
    assert "air3d" in out and "omega_max" in out and "3.0" in out


def test_run_writes_the_documented_layout_and_reuses_the_cache(tmp_path, capsys):
    out_dir, results = tmp_path / "run", tmp_path / "results"
    args = ["run", "integrator1d", "--grid", "41", "--accuracy", "low", "--times", "3",
            "--out", str(out_dir), "--results", str(results)]
    code, out, _ = _run(args, capsys)
    assert code == 0 and f"run folder: {out_dir}" in out and "grid: solved integrator1d" in out
    with np.load(out_dir / "grid" / "value.npz", allow_pickle=False) as data:
        assert data["values"].shape == (3, 41)
        np.testing.assert_allclose(data["times"], [0.0, 0.5, 1.0])
        assert data["axis0"].shape == (41,)
    assert (out_dir / "grid" / "slice.png").stat().st_size > 1000
    metrics = pd.read_csv(out_dir / "metrics.csv")
    assert {"system", "solver", "metric", "value", "unit"} <= set(metrics.columns)
    assert {"solve_time", "brt_volume_fraction"} <= set(metrics.metric)
    manifest = json.loads((out_dir / "manifest.json").read_text())
    assert manifest["system"]["parameters"]["u_max"] == 1.0 and "numpy" in manifest["versions"]
    assert manifest["grid_solver"]["cache_hit"] is False
    code, out, _ = _run(args + ["--overwrite"], capsys)
    assert code == 0 and "reused cached ground truth" in out
    again = pd.read_csv(out_dir / "metrics.csv")
    assert again.set_index("metric").loc["cache_hit", "value"] == 1.0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results", "run"]  # no staging left


def test_a_failing_run_leaves_no_folder(tmp_path, capsys, monkeypatch):
    import reachbench.harness.runners.grid as grid_runner

    def boom(ctx):
        (ctx.solver_dir("grid") / "partial.txt").write_text("half")
        raise RuntimeError("killed")

    monkeypatch.setattr(grid_runner, "run", boom)
    out_dir = tmp_path / "run"
    with pytest.raises(RuntimeError):
        main(["run", "integrator1d", "--grid", "21", "--out", str(out_dir), "--results", str(tmp_path)])
    assert not out_dir.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".run")]


def test_a_diverged_solve_exits_3_and_writes_nothing(tmp_path, capsys, monkeypatch):
    import gridsolver

    def diverge(*args, **kwargs):
        raise gridsolver.SolverDiverged("value function became non-finite before tau=0.1")

    monkeypatch.setattr(gridsolver, "solve", diverge)
    code, _, err = _run(["run", "integrator1d", "--grid", "21", "--accuracy", "low",
                         "--out", str(tmp_path / "run"), "--results", str(tmp_path / "r")], capsys)
    assert code == 3 and err.count("\n") == 1 and "non-finite" in err
    assert not (tmp_path / "run").exists()


def test_verify_of_a_path_that_does_not_exist_says_so(tmp_path, capsys):
    missing = tmp_path / "no-such-run"
    code, _, err = _run(["verify", str(missing), "--out", str(tmp_path / "o"),
                         "--results", str(tmp_path / "r")], capsys)
    assert code == 2 and err.count("\n") == 1
    assert f"reachbench verify {missing}: does not exist" in err and "orig_opt" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == []
