"""The neural solver inside a run: files, metrics, the cache, checkpoints and the CLI."""

import subprocess
import sys

import numpy as np
import pytest
import torch

from reachbench.cli import main
from reachbench.harness.context import RunContext
from reachbench.harness.spec import RunSpec
from reachbench.harness.runners import neural as runner
from reachbench.core.systems import make_system
from reachbench.core.value import ValueFunction

CI = {"profile": "ci", "device": "cpu", "seed": 0, "resume": False, "checkpoint": None,
      "checkpoint_format": "native", "neural_overrides": {"steps": "40"}, "threads": 1}


def _context(tmp_path, system="integrator1d", grid=21, name="run", **options):
    request = RunSpec.build(make_system(system), ("neural",), grid, 3, tmp_path / name,
                               options={**CI, **options}, results_dir=tmp_path / "results")
    runner.validate_options(request)
    staging = tmp_path / f".{name}.staging"
    staging.mkdir()
    return RunContext(request, staging)


def _metrics(ctx):
    return {r["metric"]: r["value"] for r in ctx.rows if r["solver"] == "neural"}


def test_light_imports_do_not_pull_in_torch():
    code = ("import sys, reachbench, reachbench.cli, reachbench.harness.runners.neural; "
            "reachbench.cli.build_parser(); print('torch' in sys.modules, 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"]


def test_run_writes_the_grid_layout_metrics_and_reuses_the_cache(tmp_path):
    ctx = _context(tmp_path)
    runner.run(ctx)
    folder = ctx.staging / "neural"
    for name in ("model.pt", "config.json", "training_log.csv", "value.npz"):
        assert (folder / name).is_file(), name
    vf = ValueFunction.load(folder / "value.npz")
    with np.load(folder / "value.npz") as data:
        assert {"values", "times", "axis0"} <= set(data.files)
    # sampled at the scored times only (T/2 and T of the three saved times 0, T/2, T)
    assert vf.values.shape == (2, 21)
    np.testing.assert_array_equal(vf.grid.axes[0], ctx.request.grid.axes[0])
    np.testing.assert_array_equal(vf.times, ctx.request.evaluation_times())
    np.testing.assert_array_equal(vf.times, ctx.request.times[1:])
    metrics = _metrics(ctx)
    assert metrics["training_time"] > 0 and np.isfinite(metrics["final_loss"])
    assert metrics["cache_hit"] == 0.0 and metrics["training_steps"] == 40
    model = ctx.models["neural"]
    x = ctx.request.grid.states().reshape(-1, 1)
    np.testing.assert_allclose(model.value(x, 1.0), ctx.values["neural"].final, atol=1e-12)
    assert model.gradient(x, 1.0).shape == (21, 1)

    again = _context(tmp_path, name="again")
    runner.run(again)
    assert _metrics(again)["cache_hit"] == 1.0
    assert any("reused the trained model" in n for n in again.notes)
    np.testing.assert_array_equal(again.values["neural"].values, ctx.values["neural"].values)

    fresh = _context(tmp_path, name="fresh", seed=1)
    runner.run(fresh)
    assert _metrics(fresh)["cache_hit"] == 0.0  # another seed is another model


def test_unfinished_training_is_restarted_or_resumed(tmp_path):
    ctx = _context(tmp_path)
    runner.run(ctx)
    key = ctx.manifest["neural_solver"]["cache_key"]
    workdir = ctx.store.root / "neural" / key
    (workdir / "config.json").unlink()  # as if killed after the last checkpoint
    restarted = _context(tmp_path, name="restarted")
    runner.run(restarted)
    assert any("restarted from scratch" in n for n in restarted.notes)
    (workdir / "config.json").unlink()
    resumed = _context(tmp_path, name="resumed", resume=True)
    runner.run(resumed)
    assert any("resumed training at step 40" in n for n in resumed.notes)
    np.testing.assert_array_equal(resumed.values["neural"].values, ctx.values["neural"].values)


def test_a_deepreach_checkpoint_runs_through_the_same_evaluation(tmp_path):
    import neural

    system = make_system("air3d")
    model = neural.build_model(system, "brt", neural.TrainingConfig(width=16, depth=4,
                                                                   periodic_encoding="scale"), 0)
    torch.save(neural.to_deepreach_state_dict(model), tmp_path / "air3d_ckpt.pth")
    # untrained weights: the exact form meets the boundary condition that a loaded model is
    # checked against before the run (a vanilla one would be refused as grossly off)
    card = tmp_path / "air3d.toml"  # DeepReach's Air3D constants in the exact form
    card.write_text('system = "air3d"\n[network]\ndepth = 4\nwidth = 16\n[normalisation]\n'
                    'angle_alpha = 1.2\nvalue_mean = 0.25\nvalue_var = 0.5\n'
                    'value_normto = 0.02\nform = "exact"\ntmin = 0.0\ntmax = 1.1\n')
    ctx = _context(tmp_path, system="air3d", grid=9, checkpoint=str(tmp_path / "air3d_ckpt.pth"),
                   checkpoint_format="deepreach", neural_overrides={}, card=str(card))
    runner.run(ctx)
    vf = ValueFunction.load(ctx.staging / "neural" / "value.npz")
    assert vf.values.shape == (2, 9, 9, 9) and np.isfinite(vf.values).all()  # T/2 and T
    assert "training_time" not in _metrics(ctx)
    assert _metrics(ctx)["boundary_error_max"] < 1e-5
    reloaded = neural.load_native(ctx.staging / "neural" / "model.pt", system)
    assert reloaded.spec.periodic_encoding == "scale" and reloaded.spec.time_scale == 1.0
    assert ctx.manifest["neural_solver"]["projection"] is False  # judged as DeepReach uses it


@pytest.mark.parametrize("options,expected", [
    ({}, True),
    ({"checkpoint": "m.pt", "checkpoint_format": "native"}, True),
    ({"checkpoint": "m.pth", "checkpoint_format": "deepreach"}, False),
    ({"checkpoint": "m.pth", "checkpoint_format": "deepreach", "projection": "on"}, True),
    ({"projection": "off"}, False),
])
def test_projection_defaults_to_on_for_models_trained_here(options, expected):
    assert runner._projection(options) is expected


@pytest.mark.parametrize("args,message", [
    (["--neural-set", "stepz=3"], "unknown neural setting 'stepz'"),
    (["--neural-set", "lr=fast"], "lr takes a float"),
    (["--device", "tpu"], "--device 'tpu'"),
    (["--checkpoint", "nowhere.pt"], "no such file"),
    (["--checkpoint", "/tmp"], "is a folder, and not a DeepReach run folder"),  # issue 20
    (["--checkpoint", "nowhere.pt", "--resume"], "cannot be combined"),
    (["--problem", "brat"], "has no obstacle"),
])
def test_bad_options_exit_2_with_one_line_before_any_folder(tmp_path, capsys, args, message):
    out = tmp_path / "run"
    code = main(["run", "integrator1d", "--solvers", "neural", "--out", str(out),
                 "--results", str(tmp_path / "results"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and message in err and len(err.splitlines()) == 1, err
    assert not out.exists()


@pytest.mark.slow
def test_cli_end_to_end_with_the_grid_solver(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["run", "integrator1d", "--solvers", "grid,neural", "--profile", "ci",
                 "--grid", "41", "--times", "3", "--threads", "1", "--out", str(out),
                 "--results", str(tmp_path / "results")])
    assert code == 0, capsys.readouterr().err
    grid = ValueFunction.load(out / "grid" / "value.npz")
    net = ValueFunction.load(out / "neural" / "value.npz")
    assert grid.values.shape[1:] == net.values.shape[1:]  # the same nodes
    np.testing.assert_array_equal(grid.grid.axes[0], net.grid.axes[0])
    np.testing.assert_array_equal(net.times, grid.times[1:])  # the scored times T/2, T
    text = (out / "metrics.csv").read_text()
    assert "neural,training_time" in text and "neural,final_loss" in text


def test_cache_key_covers_exactly_the_training_modules():
    """Every module that shapes the weights is hashed; inference-side edits keep the cache."""
    from pathlib import Path

    import neural
    from reachbench.harness.runners.neural import TRAINING_MODULES

    package = Path(neural.__file__).parent
    modules = {".".join(p.relative_to(package).with_suffix("").parts)
               for p in package.rglob("*.py") if p.name != "__init__.py"}
    assert set(TRAINING_MODULES) <= modules
    weights_free = {"inference", "io.native", "io.checkpoint", "io.deepreach.weights", "device",
                    "io.card",
                    "io.deepreach.folder", "io.deepreach.classes", "io.match", "io.source",
                    "io.deepreach.safe_pickle", "boundary_check", "io.deepreach.adapter",
                    "io.deepreach.adapter_model", "io.deepreach.adapter_checks",
                    "io.deepreach.user_module", "io.deepreach.reach_avoid"}
    assert modules - set(TRAINING_MODULES) == weights_free
