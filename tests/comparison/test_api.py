"""``reachbench.verify`` scores a model exactly as ``reachbench run --checkpoint`` does.

One native model (a small exact-form network, so that it obeys V(x, 0) = l(x)) is
saved to a file for the CLI and handed over in memory twice: wrapped as a torch module
``(t, x) -> V`` and as a numpy callable. The value metrics (MSE, volume errors, IoU,
boundary error) are computed from the same float32 network on the same states, so
they match (the module exactly; the callable to float32 rounding of l(x), which the CLI
adds in float64). The rollouts follow the controller of grad V: autograd (the module)
against the CLI's closed-form derivatives of the sine network agree to rounding; the
callable's central finite differences move the switching surface slightly, so its
rollout counts are compared loosely.
"""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

import reachbench
from reachbench.cli import main
from reachbench.core.errors import UsageError

ROOT = Path(__file__).resolve().parents[2]
SIZE = {"grid": 21, "times": 3, "rollout_samples": 60, "rollout_rounds": 0,
        "reference_check": "off"}
VALUE_METRICS = ("mse", "band_mse", "mae", "max_error", "volume_error_pct", "false_safe_pct",
                 "false_unsafe_pct", "false_reach_pct", "false_unreach_pct", "iou", "brt_volume_fraction", "brt_volume_pct",
                 "boundary_error_max", "boundary_error_rms")
ROLLOUT_METRICS = ("rollout_marked_reach", "rollout_failures", "rollout_failure_rate_pct")
KEY = ["solver", "metric", "tau", "disturbance"]


def _cli_args(checkpoint, out, results):
    args = ["-q", "run", "integrator2d", "--solvers", "grid,neural", "--checkpoint",
            str(checkpoint), "--out", str(out), "--results", str(results)]
    for key, value in SIZE.items():
        args += [f"--{key.replace('_', '-')}", str(value)]
    return args


class AsModule(torch.nn.Module):
    """A network that is not ours in form: ``(t (N, 1), x (N, n)) -> V (N, 1)``."""

    def __init__(self, inner):
        super().__init__()
        self.inner = inner

    def forward(self, t, x):
        return self.inner(x, t[:, 0])[:, None]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    from neural import ModelSpec, ValueModel
    from neural.io.checkpoint import save_model
    from neural.training.trainer import model_config

    from reachbench.core.systems import make_system

    tmp = tmp_path_factory.mktemp("api")
    torch.manual_seed(3)
    model = ValueModel(make_system("integrator2d"), "brt",
                       ModelSpec(width=16, depth=2, form="exact")).eval()
    save_model(tmp / "model", model, model_config(model))
    results = tmp / "results"
    assert main(_cli_args(tmp / "model" / "model.pt", tmp / "cli", results)) == 0
    return {"tmp": tmp, "model": model, "results": results,
            "cli": pd.read_csv(tmp / "cli" / "metrics.csv")}


def _neural(frame, metrics):
    rows = frame[(frame.solver == "neural") & frame.metric.isin(metrics)]
    return rows[KEY + ["value"]].fillna({"tau": -1, "disturbance": ""}).set_index(KEY).sort_index()


def test_a_torch_module_gives_the_cli_metrics(setup):
    result = reachbench.verify(AsModule(setup["model"]), "integrator2d",
                               out=setup["tmp"] / "module", results=setup["results"], **SIZE)
    cli, api = _neural(setup["cli"], VALUE_METRICS), _neural(result.metrics, VALUE_METRICS)
    assert len(cli) >= 10 and list(cli.index) == list(api.index)
    np.testing.assert_array_equal(api.value.to_numpy(), cli.value.to_numpy())
    cli_r, api_r = _neural(setup["cli"], ROLLOUT_METRICS), _neural(result.metrics, ROLLOUT_METRICS)
    np.testing.assert_allclose(api_r.value.to_numpy(), cli_r.value.to_numpy(), atol=1.0)
    assert not result.finite_differences
    assert any("in-memory torch module" in n for n in result.notes)
    assert "figures/error_map_neural.png" in result.figures
    assert result.report.is_file()


def test_a_numpy_callable_gives_the_cli_value_metrics_with_fd_gradients(setup):
    model = setup["model"]

    def value(t, x):  # numpy in, numpy out: the network behind a plain function
        with torch.no_grad():
            v = model(torch.tensor(x, dtype=torch.float32), torch.tensor(t[:, 0], dtype=torch.float32))
        return v.double().numpy()

    result = reachbench.verify(value, "integrator2d", out=setup["tmp"] / "callable",
                               results=setup["results"], **SIZE)
    cli, api = _neural(setup["cli"], VALUE_METRICS), _neural(result.metrics, VALUE_METRICS)
    # the CLI adds l(x) in float64 to the exact form; the callable's float32 model rounds it
    # (the boundary error at tau = 0 is 3e-7 instead of 0)
    np.testing.assert_allclose(api.value.to_numpy(), cli.value.to_numpy(), rtol=1e-5, atol=1e-6)
    # finite differences move the controller's switching surface a little: loosely
    cli_r, api_r = _neural(setup["cli"], ROLLOUT_METRICS), _neural(result.metrics, ROLLOUT_METRICS)
    assert list(cli_r.index) == list(api_r.index)
    np.testing.assert_allclose(api_r.value.to_numpy(), cli_r.value.to_numpy(), rtol=0.1, atol=3)
    assert result.finite_differences
    flag = result.metrics[result.metrics.metric == "gradient_finite_differences"]
    assert flag.value.tolist() == [1.0]
    assert any("central finite differences" in n for n in result.notes)
    written = result.write(setup["tmp"] / "copy")
    assert (written / "metrics.csv").read_text() == (result.folder / "metrics.csv").read_text()
    with pytest.raises(UsageError, match="not an empty folder"):
        result.write(written)


def test_finite_difference_gradients_are_close_to_autograd(setup):
    """The callable's gradient (what the controller uses) against the network's own."""
    from neural import NeuralValue

    from reachbench.harness.runners import foreign_model
    from reachbench.core.systems import make_system

    model = setup["model"]
    system = make_system("integrator2d")
    ref = foreign_model.register(
        lambda t, x: model(torch.tensor(x, dtype=torch.float32),
                           torch.tensor(t[:, 0], dtype=torch.float32)).detach().double().numpy(),
        "callable")
    try:
        fd = NeuralValue(foreign_model.load(ref, system, "brt"), project=False)
    finally:
        foreign_model.release(ref)
    x = np.random.default_rng(0).uniform(-1.5, 1.5, (200, 2))
    exact = NeuralValue(model, project=False).derivatives(x, 0.7)
    approx = fd.derivatives(x, 0.7)
    np.testing.assert_array_equal(approx[0], exact[0])
    np.testing.assert_allclose(approx[2], exact[2], atol=2e-3)  # grad_x
    np.testing.assert_allclose(approx[1], exact[1], atol=2e-3)  # dV/dtau


def test_bad_models_are_refused_before_anything_is_written(setup, tmp_path):
    out = tmp_path / "never"
    with pytest.raises(UsageError, match="give a checkpoint path"):
        reachbench.verify(42, "integrator2d", out=out, results=setup["results"])
    with pytest.raises(UsageError, match=r"returned shape \(2, 3\) for 2 states"):
        reachbench.verify(lambda t, x: np.zeros((len(x), 3)), "integrator2d", out=out,
                          results=setup["results"], **SIZE)
    with pytest.raises(UsageError, match="unknown run option 'rollout_sample'"):
        reachbench.verify(lambda t, x: x[:, 0], "integrator2d", out=out,
                          results=setup["results"], rollout_sample=3)
    with pytest.raises(UsageError, match="system=None reads the system"):
        reachbench.verify(lambda t, x: x[:, 0], None, out=out, results=setup["results"])
    assert not out.exists()
    from reachbench.harness.runners import foreign_model

    assert not foreign_model._REGISTRY  # every registration released, failed calls included


def test_the_readme_example_runs(tmp_path, monkeypatch):
    """The README's Python example, run as it stands (results and output under tmp)."""
    text = (ROOT / "README.md").read_text()
    block = re.search(r"<!-- api-example -->\s*```python\n(.*?)```", text, re.S)
    assert block, "README.md lost its api-example block"
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("REACHBENCH_RESULTS", str(tmp_path / "results"))
    scope: dict = {}
    exec(compile(block.group(1), "README.md", "exec"), scope)
    result = scope["result"]
    assert (tmp_path / "runs" / "integrator1d-closed-form" / "report.html").is_file()
    mse = result.metrics.query("solver == 'neural' and metric == 'mse'").value
    assert len(mse) and (mse < 1e-3).all()  # the closed form against the grid's solution


#: Rows that differ between two runs of one model: wall-clock times and cache hits.
def _comparable(frame):
    keep = ~(frame.metric.str.contains("time") | (frame.unit == "s")
             | frame.metric.isin(["cache_hit"]))
    keys = frame[keep].drop(columns=["value", "run"], errors="ignore").reset_index(drop=True)
    return keys, frame[keep].value.to_numpy()


def test_the_api_and_the_cli_give_identical_metrics_on_one_checkpoint(setup):
    """One native checkpoint through both doors: every metric but the timings is equal."""
    result = reachbench.verify(setup["tmp"] / "model" / "model.pt", "integrator2d",
                               out=setup["tmp"] / "same", results=setup["results"], **SIZE)
    (cli_keys, cli_values), (api_keys, api_values) = (_comparable(setup["cli"]),
                                                      _comparable(result.metrics))
    assert len(cli_keys) > 20
    pd.testing.assert_frame_equal(api_keys, cli_keys)
    np.testing.assert_array_equal(api_values, cli_values)


def test_an_api_run_records_the_call_not_the_script_s_argv(setup):
    result = reachbench.verify(AsModule(setup["model"]), "integrator2d",
                               out=setup["tmp"] / "recorded", results=setup["results"], **SIZE)
    command = result.manifest["command"]
    assert command.startswith("reachbench.verify(<AsModule>, 'integrator2d', grid=21, times=3, ")
    assert "rollout_samples=60" in command and not command.startswith("reachbench ")
    assert f"Command: `{command}`" in (result.folder / "report.md").read_text()


class _Built(Exception):
    """Raised by a stand-in pipeline with the request it was given."""


@pytest.fixture
def built(monkeypatch, tmp_path):
    """``reachbench.verify(...)``'s request, without running it."""
    from reachbench import pipeline

    def run(request):
        raise _Built(request)

    monkeypatch.setattr(pipeline, "run", run)

    def build(system, **kwargs):
        with pytest.raises(_Built) as caught:
            reachbench.verify(lambda t, x: x[:, 0], system, out=tmp_path / "o",
                              results=tmp_path / "r", **kwargs)
        return caught.value.args[0]

    return build


def test_api_keywords_are_read_as_the_command_line_reads_its_flags(built):
    assert built("integrator2d", grid="55").grid.shape == (55, 55)  # not a 5 x 5 grid
    assert built("integrator1d", grid="41").grid.shape == (41,)  # not --grid 4,1
    assert built("integrator2d", grid=(21, 31)).grid.shape == (21, 31)
    request = built("integrator1d", rollout_samples="7", cfl=1, times="3")
    assert request.options["rollout_samples"] == 7 and request.options["cfl"] == 1.0
    assert len(request.times) == 3


BAD_VALUES = [  # keyword, value, the flag and its text on the command line
    ("rollout_samples", 2.5, "--rollout-samples", "2.5"),
    ("rollout_samples", "many", "--rollout-samples", "many"),
    ("cfl", "fast", "--cfl", "fast"),
    ("grid", "abc", "--grid", "abc"),
    ("grid", 0, "--grid", "0"),
    ("times", 1, "--times", "1"),
    ("threads", 0, "--threads", "0"),
    ("accuracy", "extreme", "--accuracy", "extreme"),
    ("seed", -1, "--seed", "-1"),
    ("rollout_epsilon", True, "--rollout-epsilon", "True"),
]


@pytest.mark.parametrize("keyword,value,flag,text", BAD_VALUES)
def test_the_api_and_the_cli_refuse_a_bad_value_with_the_same_message(tmp_path, capsys, keyword,
                                                                         value, flag, text):
    out = tmp_path / "never"
    with pytest.raises(UsageError) as refused:
        reachbench.verify(lambda t, x: x[:, 0], "integrator2d", out=out,
                          results=tmp_path / "r", **{keyword: value})
    try:
        code = main(["run", "integrator2d", "--solvers", "grid", flag, text, "--out", str(out),
                     "--results", str(tmp_path / "r")])
    except SystemExit as exc:  # argparse's own refusals
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert str(refused.value) in err, (str(refused.value), err)
    assert not out.exists()
