"""Property: whatever a user types after ``reachbench run``, the run either succeeds or
says in one line which option is wrong -- before it writes or computes anything.

Every option of ``run`` gets valid values and hostile ones: huge, negative, non-finite,
empty, non-ASCII, paths onto a user's files, onto the results folder, under a file.
The expensive stages (the solvers and the evaluation) are replaced by cheap stand-ins
that read the options the way the real stages do: an option that only fails there was
checked too late, and the stand-in turns that into a test failure instead of an exit 2.

CI runs ``MAX_EXAMPLES`` examples (about 15 s on one core); raise it locally with
``REACHBENCH_PROPERTY_EXAMPLES=2000``.
"""

import contextlib
import io
import os
import shutil
import tempfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from reachbench.cli import build_parser, main
from reachbench.core.errors import UsageError

MAX_EXAMPLES = int(os.environ.get("REACHBENCH_PROPERTY_EXAMPLES", "200"))

HOSTILE = ["", " ", "0", "-1", "-0", "1e308", "-1e308", "1e-320", "inf", "-inf", "nan",
           str(10**23), "10**9", "é", "数字", "1,2", "0x10", "True", "\t"]
NUMBER = st.sampled_from(HOSTILE) | st.floats(allow_nan=True).map(repr) | st.integers().map(str)


def _small(*valid):
    """Valid, cheap values most of the time, hostile ones the rest."""
    return st.sampled_from(valid) | NUMBER


# option -> strategy of its text (None: leave the option out); flags are booleans.
OPTIONS = {
    "--solvers": st.sampled_from(["grid", "neural", "grid,neural", "", ",", "é", "grid,magic"]),
    "--grid": _small("7", "9", "7,7,8") | st.sampled_from(["1000000", "5,5", "2,2,2", "a,b,c"]),
    "--accuracy": st.sampled_from(["low", "medium", "very_high", "", "é"]),
    "--horizon": _small("0.5", "1", "0.25"),
    "--times": _small("3", "5") | st.sampled_from([str(10**10), "10001"]),
    "--set": st.sampled_from(["v_e=0.5", "omega_max=2", "v_e=1e9", "omega_max=inf",
                              "beta=nan", "extent=-1", "bogus=1", "=1", "v_e", "v_e=é",
                              "v_e=", "horizon=1e308"]),
    "--problem": st.sampled_from(["brt", "brs", "brat", "", "é"]),
    "--out": st.sampled_from(["run", "nested/run", "", ".", "..", "mine", "file.txt",
                              "file.txt/x", "results", "results/cache/x", "ü/run", "x" * 300,
                              "existing-run"]),
    "--results": st.sampled_from(["results", "elsewhere", "", "file.txt", "file.txt/r", "mine"]),
    "--dtype": st.sampled_from(["float64", "float32", "float16"]),
    "--dissipation": st.sampled_from(["global", "local", "x"]),
    "--cfl": _small("0.5", "0.75", "1"),
    "--save": st.sampled_from(["all", "last", "none"]),
    "--threads": _small("1", "2") | st.just("100000"),
    "--max-steps": _small("100", "100000"),
    "--profile": st.sampled_from(["ci", "quick", "paper", "fast"]),
    "--device": st.sampled_from(["cpu", "cuda", "cuda:7", "tpu", "", "é"]),
    "--seed": _small("0", "7"),
    "--checkpoint": st.sampled_from(["missing.pt", "garbage.pt", "", "mine"]),
    "--dynamics": st.sampled_from(["missing", "", "mine", "file.txt"]),
    "--checkpoint-format": st.sampled_from(["native", "deepreach", "onnx"]),
    "--checkpoint-epoch": _small("0", "4000") | st.just("-1"),
    "--projection": st.sampled_from(["auto", "on", "off", "maybe"]),
    "--neural-set": st.sampled_from(["steps=3", "width=8", "steps=inf", "width=0", "lr=nan",
                                     "bogus=1", "activation=é", "steps=-1", "points=1e30"]),
    "--card": st.sampled_from(["missing.toml", "file.txt", "garbage.pt", "mine", ""]),
    # flags a model card replaced: hidden, and refused with the card key to use
    "--deepreach-angle-alpha": _small("1.2"),
    "--deepreach-value-scale": _small("25"),
    "--deepreach-value-offset": _small("0.25"),
    "--deepreach-tmin": _small("0"),
    "--deepreach-tmax": _small("1.1"),
    "--deepreach-form": st.sampled_from(["vanilla", "exact", "other"]),
    "--rollout-samples": _small("0", "5", "20") | st.just(str(10**12)),
    "--rollout-dt": _small("0.0025", "0.01", "0.003"),
    "--rollout-sampling": st.sampled_from(["safe", "uniform", "all"]),
    "--rollout-disturbance": st.sampled_from(["reference", "own", "both", "none"]),
    "--rollout-states": st.sampled_from(["missing.npy", "file.txt", "garbage.pt", "", "mine"]),
    "--query": st.sampled_from(["raw", "recentred", "clamp", ""]),
    "--rollout-epsilon": _small("0.05", "0.001", "1e-12"),
    "--rollout-beta": _small("1e-4", "0.5"),
    "--rollout-rounds": _small("0", "1", "2") | st.just("1000"),
    "--rollout-seed": _small("0", "3"),
    "--rollout-box": _small("1", "2", "0.5") | st.just("1e308"),
    "--filter-margin": _small("0.1", "0", "-1") | st.just("inf"),
    "--reference": st.sampled_from(["grid", "neural", "none", "air3d-projection", "", "é"]),
    "--reference-grid": _small("7", "9"),
    "--eval-samples": _small("100", "1000") | st.just(str(10**12)),
    "--reference-check": st.sampled_from(["auto", "on", "off", "always"]),
    "--delta-method": st.sampled_from(["rounds", "one-pass", "conformal"]),
    "--verification": st.sampled_from(["icra2023", "l4dc2024", "l4dc", ""]),
    "--outliers": _small("0", "3"),
    "--volume-samples": _small("1000", "100") | st.just(str(10**12)),
    "--mass-samples": _small("100", "1000") | st.just(str(10**12)),
    "--max-point-steps": _small("1000", str(10**11)),
    # addresses that fail at once (a closed port waits for the connect timeout)
    "--scheduler": st.sampled_from(["", "nonsense", "tcp://127.0.0.1", "é"]),
    "--rollout-workers": _small("1", "2") | st.just("100000"),
}
FLAGS = ("--no-cache", "--resume", "--overwrite", "--score-finite-part")
#: Options the stand-in stages do not read: hostile values here are the parser's business.
ALWAYS = ["--profile", "ci", "--grid", "7", "--times", "3", "--accuracy", "low"]


def test_every_run_option_is_drawn():
    """A new ``run`` option must join the property (or it goes untested)."""
    run = build_parser()._subparsers._group_actions[0].choices["run"]
    names = {s for a in run._actions for s in a.option_strings if s.startswith("--")} - {"--help"}
    assert names == set(OPTIONS) | set(FLAGS)


@st.composite
def argv(draw):
    args = ["run", "air3d"]
    for name in draw(st.lists(st.sampled_from(sorted(OPTIONS)), max_size=6, unique=True)):
        args += [name, draw(OPTIONS[name])]
    for flag in FLAGS:
        if draw(st.booleans()) and draw(st.booleans()):
            args.append(flag)
    return args


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root``: a file's bytes, ``None`` for a folder."""
    return {p.relative_to(root).as_posix(): None if p.is_dir() else p.read_bytes()
            for p in sorted(root.rglob("*"))}


def _late(check, *args):
    """Run an option consumer of a real stage; a UsageError there was found too late."""
    try:
        return check(*args)
    except UsageError as exc:
        raise AssertionError(f"an option was checked only after the run started: {exc}") from exc


def _stand_ins(monkeypatch):
    import reachbench.evaluation.settings as evaluation
    import reachbench.harness.runners.grid as grid_runner
    from reachbench import pipeline
    from reachbench.harness.run import Stage
    import reachbench.harness.runners.neural as neural_runner

    def grid_run(ctx):
        _late(grid_runner.settings_from_options, ctx.request.options)
        (ctx.solver_dir("grid") / "value.txt").write_text("stand-in")
        ctx.add_metric("grid", "solve_time", 0.0, "s")

    def neural_run(ctx):
        opts = ctx.request.options
        _late(neural_runner.training_config, opts)
        if opts.get("card"):
            _late(neural_runner.model_card, opts)
        (ctx.solver_dir("neural") / "value.txt").write_text("stand-in")
        ctx.add_metric("neural", "training_time", 0.0, "s")

    def evaluate(ctx):
        s = _late(evaluation.EvaluationSettings.from_options, ctx.request.options)
        if s.rollouts and evaluation.rollouts_supported(ctx.system, ctx.request.options) is None:
            _late(s.check_horizon, float(ctx.request.times[-1]))
            assert (s.samples or s.scenario_size) <= evaluation.MAX_SAMPLES

    monkeypatch.setattr(grid_runner, "run", grid_run)
    monkeypatch.setattr(neural_runner, "run", neural_run)
    # the real checks, stand-in work (the reports of a stand-in run are not the point)
    monkeypatch.setattr(pipeline, "stages",
                        lambda: (Stage("evaluation", evaluate, evaluation.validate_options),))


def _workspace(root: Path) -> None:
    """What a user's folder holds: their files, an earlier run, a cache."""
    (root / "mine").mkdir()
    (root / "mine" / "thesis.txt").write_text("years of work")
    (root / "file.txt").write_text("a file")
    (root / "garbage.pt").write_bytes(os.urandom(256))
    (root / "results" / "cache" / "grid").mkdir(parents=True)
    (root / "results" / "cache" / "grid" / "entry.npz").write_bytes(b"cached")
    code = main(["-q", "run", "integrator1d", "--grid", "5", "--times", "2", "--accuracy", "low",
                 "--out", "existing-run", "--results", "results"])
    assert code == 0


@pytest.fixture(scope="module")
def template():
    """One workspace, copied per example (solving even a tiny grid per example is slow)."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        _workspace(Path(tmp))
        yield Path(tmp)


@settings(max_examples=MAX_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(args=argv())
def test_any_run_options_end_in_success_or_one_line_naming_the_option(template, monkeypatch, args):
    _stand_ins(monkeypatch)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ws"
        shutil.copytree(template, root)
        before = _tree(root)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.chdir(root), contextlib.redirect_stdout(out), \
                contextlib.redirect_stderr(err):
            try:
                code = main(args + ALWAYS)
            except SystemExit as exc:  # argparse's own errors
                code = exc.code
        err = err.getvalue()
        event(f"exit {code}")  # pytest --hypothesis-show-statistics: how often each ended how
        if code == 0:
            return
        assert code == 2, (args, err)
        assert err.count("\n") == 1, (args, err)
        assert any(a in err for a in args if a.startswith("--")), (args, err)
        assert _tree(root) == before, (args, err)


def _keyword(flag: str) -> str:
    return {"--scheduler": "rollout_scheduler"}.get(flag, flag[2:].replace("-", "_"))


#: What a notebook passes: the CLI's texts, and Python values of every type.
PYTHON = (st.integers() | st.floats(allow_nan=True) | st.booleans() | st.none()
          | st.tuples(st.integers(-3, 60), st.integers(-3, 60)) | st.sampled_from(HOSTILE))
#: reachbench.verify's keywords by flag (the model stands for --checkpoint; --set and
#: --neural-set are dicts, the switches are booleans).
KEYWORDS = {_keyword(f): s | PYTHON for f, s in OPTIONS.items()
            if f not in ("--checkpoint", "--set", "--neural-set", "--out", "--results")}


@st.composite
def keywords(draw):
    names = draw(st.lists(st.sampled_from(sorted(KEYWORDS)), max_size=6, unique=True))
    return {name: draw(KEYWORDS[name]) for name in names}


@settings(max_examples=MAX_EXAMPLES // 2, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(kwargs=keywords())
def test_any_api_keywords_end_in_success_or_one_line_naming_the_option(template, monkeypatch,
                                                                       kwargs):
    """The same property through ``reachbench.verify``: its keywords are the run's options."""
    import numpy as np

    import reachbench
    from reachbench.core.errors import ReachbenchError
    from reachbench.core.systems import make_system

    air3d = make_system("air3d")
    _stand_ins(monkeypatch)
    base = {"profile": "ci", "grid": 7, "times": 3, "accuracy": "low"}
    call = {**base, **kwargs}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ws"
        shutil.copytree(template, root)
        before = _tree(root)
        with contextlib.chdir(root), contextlib.redirect_stderr(io.StringIO()):
            try:
                reachbench.verify(lambda t, x: air3d.target(tuple(x.T), np), "air3d", out="api-run",
                                  results="results", **call)
                return
            except ReachbenchError as exc:
                message, code = str(exc), exc.exit_code
        event(f"exit {code}")
        assert code == 2, (call, message)
        assert "\n" not in message, (call, message)
        named = [k for k in call if k in message or f"--{k.replace('_', '-')}" in message]
        assert named or "--scheduler" in message or "solvers=" in message, (call, message)
        assert _tree(root) == before, (call, message)
