"""The options table is the one owner of each run option: the flags, their help and
defaults, and the checks every door (the command line, the API, RunSpec.build) applies."""

import ast
import io
import re
from contextlib import redirect_stdout
from pathlib import Path

import pytest

from reachbench.cli import main
from reachbench.cli.run import shown_default
from reachbench.core.errors import UsageError
from reachbench.core.systems import make_system
from reachbench.harness.options import DEFAULT_OPTIONS, OPTIONS
from reachbench.harness.spec import RunSpec

ROOT = Path(__file__).resolve().parents[2]


def _help(command: str) -> str:
    out = io.StringIO()
    with redirect_stdout(out), pytest.raises(SystemExit):
        main([command, "--help"])
    return re.sub(r"\s+", "", out.getvalue())  # argparse wraps lines anywhere, hyphens too


@pytest.mark.parametrize("command", ["run", "verify"])
def test_every_default_in_help_comes_from_the_table(command):
    shown = _help(command)
    rows = [o for o in OPTIONS if o.cli_flag and command in o.commands]
    assert len(rows) >= 45  # the whole table (the six --deepreach-* rows gave way to --card)
    for option in rows:
        default = shown_default(option)
        if option.action is None:  # a value option always says what it defaults to
            assert default, option.name
        if default:
            assert re.sub(r"\s+", "", f"Default: {default}") in shown, option.name


def test_no_help_string_repeats_a_default():
    for option in OPTIONS:
        assert "default" not in option.help.lower(), option.name


def test_the_owners_defaults_are_the_ones_in_use():
    from reachbench.evaluation.settings import EvaluationSettings

    dt = next(o for o in OPTIONS if o.name == "rollout_dt")
    assert shown_default(dt) == f"{EvaluationSettings.dt:g}"
    beta = next(o for o in OPTIONS if o.name == "rollout_beta")
    quick = EvaluationSettings.from_options({"profile": "quick"}).beta
    ci = EvaluationSettings.from_options({"profile": "ci"}).beta
    assert shown_default(beta).startswith(f"{quick:g} (") and f"ci: {ci:g}" in shown_default(beta)


def test_the_defaults_of_a_run_are_the_table_s(tmp_path):
    spec = RunSpec.build(make_system("integrator1d"), ("grid",), None, None, tmp_path / "r",
                         results_dir=tmp_path / "results")
    assert dict(spec.options) == dict(DEFAULT_OPTIONS)
    assert spec.grid.shape == (101,) and len(spec.times) == 11


@pytest.mark.parametrize("options,message", [
    ({"threads": 0}, "--threads 0: use 1 to 4096"),
    ({"max_steps": 0}, "--max-steps 0: must be a positive integer"),
    ({"filter_margin": 0.1}, "--filter-margin 0.1: integrator1d has no nominal controller"),
    ({"rollout_samples": 2.5}, "argument --rollout-samples: invalid int value: '2.5'"),
    ({"accuracy": "extreme"}, "argument --accuracy: invalid choice: 'extreme'"),
    ({"rollout_sample": 3}, "unknown run option 'rollout_sample'"),
])
def test_run_spec_build_checks_every_option_as_the_command_line(tmp_path, options, message):
    """A notebook that builds a RunSpec itself gets the table's checks too."""
    with pytest.raises(UsageError, match=re.escape(message)):
        RunSpec.build(make_system("integrator1d"), ("grid",), 11, 3, tmp_path / "r",
                      options=options, results_dir=tmp_path / "results")
    assert not (tmp_path / "r").exists()


def test_the_api_imports_nothing_of_the_command_line():
    """The API is the front door; the command line is a shell over it, never the reverse."""
    for path in (ROOT / "reachbench" / "api.py", ROOT / "reachbench" / "harness" / "request.py",
                 ROOT / "reachbench" / "harness" / "options.py"):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import) else
                     [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            for name in names:
                assert not (name == "reachbench.cli" or name.startswith("reachbench.cli.")), (
                    f"{path.name} imports {name}")


@pytest.mark.parametrize("name, value", [("card", 1), ("dynamics", 3.0), ("checkpoint", [])])
def test_a_path_option_given_no_path_is_one_line(name, value):
    """A path option (no parser of its own) refuses a number or a list by name, as the
    hypothesis property found for ``card=1`` (a TypeError from pathlib before)."""
    from reachbench.harness.options import OPTIONS, coerce

    option = next(o for o in OPTIONS if o.name == name)
    with pytest.raises(UsageError, match=re.escape(f"--{name}: {value!r} is not a path")):
        coerce(option, value)
