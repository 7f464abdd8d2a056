"""Sweep specifications: the issue's shape is valid; every bad key or value is one line, exit 2."""

import pytest

from reachbench import cli
from reachbench.core.errors import UsageError
from reachbench.sweeps import cells, engine
from reachbench.sweeps.spec import from_dict, load

MINIMAL = {"system": "air3d", "solvers": ["grid", "neural"],
           "options": {"profile": "ci", "grid": 31},
           "parameters": {"activation": ["sine", "relu"], "seed": [0, 1]}}


def _plan(path, tmp_path, run_command):
    return cells.plan(load(path), tmp_path / "out", tmp_path / "results", run_command)


def test_the_issues_spec_expands_to_checked_cells(tmp_path, write_spec, run_command):
    path = write_spec("""
        system = "air3d"
        solvers = ["grid", "neural"]
        [options]        # any `reachbench run` option by its long name, or a training setting
        profile = "ci"
        grid = 31
        [parameters]     # every combination is one cell
        activation = ["sine", "relu"]
        seed = [0, 1]
        """)
    planned = _plan(path, tmp_path, run_command)
    assert [p.cell.name for p in planned] == [
        "activation-sine_seed-0", "activation-sine_seed-1",
        "activation-relu_seed-0", "activation-relu_seed-1"]
    req = planned[3].request
    assert req.options["neural_overrides"] == {"activation": "relu"}
    assert req.options["seed"] == 1 and req.options["profile"] == "ci"
    assert req.grid.shape == (31, 31, 31) and req.solvers == ("grid", "neural")
    assert req.options["threads"] == 1  # one thread per worker unless the spec says
    assert req.out == tmp_path / "out" / "cells" / "activation-relu_seed-1"
    assert not any(p.finished for p in planned)
    assert not (tmp_path / "out").exists() and not (tmp_path / "results").exists()
    # the cells of one problem share one reference; the seeds and activations do not split it
    assert len({cells.reference_key(p.request) for p in planned}) == 1
    assert load(path).groups == ("activation",) and load(path).replicates == ("seed",)


def test_keys_go_to_run_flags_system_parameters_and_training_settings(tmp_path, write_spec,
                                                                       run_command):
    path = write_spec("""
        system = "air3d"
        solvers = ["grid"]
        [options]
        rollout-samples = 0      # a flag's own spelling is accepted too
        grid = [21, 21, 15]
        reference-check = "off"
        [parameters]
        omega_max = [2.5, 3.0]   # a parameter of the system
        """)
    planned = _plan(path, tmp_path, run_command)
    assert [p.request.system.omega_max for p in planned] == [2.5, 3.0]
    assert planned[0].request.grid.shape == (21, 21, 15)
    assert planned[0].request.options["rollout_samples"] == 0
    assert planned[0].cell.name == "omega_max-2.5"


BAD_STRUCTURE = [
    ({**MINIMAL, "colour": "red"}, "unknown key 'colour'"),
    ({k: v for k, v in MINIMAL.items() if k != "system"}, "'system' is missing"),
    ({**MINIMAL, "solvers": 3}, "solvers = 3"),
    ({**MINIMAL, "options": ["grid"]}, "'options' must be a table"),
    ({**MINIMAL, "parameters": {"seed": 3}}, "[parameters] seed = 3: give a non-empty list"),
    ({**MINIMAL, "parameters": {"seed": []}}, "give a non-empty list"),
    ({**MINIMAL, "parameters": {"seed": [1, 1]}}, "repeats a value"),
    ({**MINIMAL, "parameters": {"grid": [21, 31]}}, "both in [options] and in [parameters]"),
    ({**MINIMAL, "options": {"out": "x"}}, "[options] out: not allowed in a sweep"),
    ({**MINIMAL, "options": {"neural_set": "steps=3"}}, "write each training setting by its name"),
    ({**MINIMAL, "options": {"grid": {"n": 3}}}, "[options] grid = {'n': 3}"),
    ({**MINIMAL, "options": {"cfl": float("nan")}}, "must be finite"),
    ({**MINIMAL, "metrics": ["mse", "speed"]}, "unknown metric 'speed'"),
    ({**MINIMAL, "name": "my sweep"}, "name = 'my sweep'"),
    ({**MINIMAL, "parameters": {"seed": ["a/b", "a~b"]}}, "would share the folder"),
]


@pytest.mark.parametrize("data, message", BAD_STRUCTURE, ids=[m for _, m in BAD_STRUCTURE])
def test_bad_structure_is_refused_in_one_line(data, message, tmp_path):
    with pytest.raises(UsageError) as info:
        from_dict(data, tmp_path / "s.toml")
    text = str(info.value)
    assert message in text and "\n" not in text and str(tmp_path / "s.toml") in text


BAD_VALUES = [
    ('profile = "fast"', "--profile"),
    ('colour = "red"', "[options] colour: not a `reachbench run` option"),
    ("grid = 0", "--grid '0'"),
    ('resume = "yes"', "a switch takes true or false"),
    ("steps = -5", "steps"),
    ('activation = "swish"', "activation"),
    ("rollout_samples = -1", "--rollout-samples"),
    ('omega_max = "fast"', "omega_max"),
]


@pytest.mark.parametrize("line, message", BAD_VALUES, ids=[m for _, m in BAD_VALUES])
def test_bad_values_are_refused_by_the_runs_own_checks(line, message, tmp_path, write_spec,
                                                       run_command):
    path = write_spec(f"""
        system = "air3d"
        solvers = ["grid", "neural"]
        [options]
        {line}
        [parameters]
        seed = [0, 1]
        """)
    with pytest.raises(UsageError) as info:
        _plan(path, tmp_path, run_command)
    text = str(info.value)
    assert message in text and "\n" not in text
    assert str(path) in text  # which file, and which cell or key


def test_unreadable_specs(tmp_path, write_spec):
    with pytest.raises(UsageError, match="no such sweep specification"):
        load(tmp_path / "missing.toml")
    with pytest.raises(UsageError, match="not valid TOML"):
        load(write_spec("system = air3d"))


def test_the_command_refuses_before_writing_anything(tmp_path, write_spec, capsys):
    path = write_spec('system = "air3d"\nsolvers = ["grid"]\n[options]\ngird = 21\n')
    out = tmp_path / "sweep"
    code = cli.main(["sweep", str(path), "--out", str(out), "--results", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and "gird" in err and len(err.strip().splitlines()) == 1
    assert not out.exists() and not (tmp_path / "r").exists()
    code = cli.main(["sweep", str(path), "--workers", "0"])
    assert code == 2 and "--workers 0" in capsys.readouterr().err


def test_the_sweep_folder_is_a_sweeps_or_new(tmp_path, write_spec, capsys):
    path = write_spec('system = "air3d"\nsolvers = ["grid"]\n')
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    code = cli.main(["sweep", str(path), "--out", str(mine), "--dry-run"])
    assert code == 2 and "was not written by" in capsys.readouterr().err
    assert sorted(p.name for p in mine.iterdir()) == ["notes.txt"]


def test_without_dask_the_error_names_the_extra(monkeypatch, tmp_path, write_spec, capsys):
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "distributed" else real(name, *a))
    with pytest.raises(UsageError, match=r"pip install 'reachbench\[sweeps\]'"):
        engine.require_dask()
    path = write_spec('system = "air3d"\nsolvers = ["grid"]\n')
    assert cli.main(["sweep", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "pip install 'reachbench[sweeps]'" in err and len(err.strip().splitlines()) == 1


def test_help_imports_neither_dask_nor_torch():
    import subprocess
    import sys

    code = ("import sys\nfrom reachbench import cli\n"
            "try:\n    cli.main(['sweep', '--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('dask', 'distributed', 'torch', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "[]"


def test_a_bound_reference_is_solved_once_before_the_cells(run_command, tmp_path):
    """The shared run of a problem scored against a bound solves the bound's members."""
    from reachbench.sweeps import cells

    args = run_command.parser.parse_args(
        ["integrator2d", "--solvers", "neural", "--reference", "slabs", "--profile", "ci",
         "--results", str(tmp_path / "r"), "--out", str(tmp_path / "cell")])
    shared = cells.reference_request(run_command.build(args), tmp_path / "sweep", 1)
    assert shared is not None and shared.solvers == ()
    assert shared.reference_plan.kind == "bounds" and shared.reference_plan.name == "slabs"
    done = cells.prepare_reference(shared)
    assert len(list((tmp_path / "r" / "cache" / "grid").rglob("*.npz"))) >= 2  # both slabs
    again = cells.prepare_reference(shared)
    # the two slabs are one 1-D problem: solved once, the second a cache hit
    assert done["solved"] == ["slabs/x1"] and again["solved"] == []
