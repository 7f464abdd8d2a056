"""Sweeps: sizes checked before work, one sweep per folder, unwritable folders refused (issue 20).

Each case hung, ran twice or failed every cell at commit 0851ba0.
"""

import errno
import os
import time

import pytest

from reachbench import cli
from reachbench.sweeps.command import DEFAULT_MAX_CELLS, sweep_lock
from reachbench.sweeps.spec import load

#: Cheap cells: a 11-node integrator, no rollouts (the refusals come before any cell).
SMALL = """
system = "integrator1d"
solvers = ["grid"]
[options]
grid = 11
accuracy = "low"
times = 3
rollout_samples = 0
[parameters]
u_max = [1.0, 2.0]
"""


def _one_line(capsys, code, *needles):
    out, err = capsys.readouterr()
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def test_a_huge_sweep_is_refused_from_its_axis_lengths_at_once(tmp_path, write_spec, capsys):
    values = ", ".join(str(i) for i in range(10, 30))
    axes = "\n".join(f"{k} = [{values}]" for k in
                     ("seed", "rollout_seed", "steps", "points", "width", "depth", "lr_x", "y"))
    path = write_spec(f'system = "air3d"\nsolvers = ["grid", "neural"]\n[parameters]\n{axes}\n')
    started = time.perf_counter()
    code = cli.main(["sweep", str(path), "--dry-run", "--out", str(tmp_path / "s"),
                     "--results", str(tmp_path / "r")])
    err = _one_line(capsys, code, "25,600,000,000 cells", "20 x 20", "--max-cells",
                    "a cell on one CPU thread")
    assert time.perf_counter() - started < 5, err  # counted, never built
    assert not (tmp_path / "s").exists() and not (tmp_path / "r").exists()


def test_the_cell_limit_is_a_flag(tmp_path, write_spec, capsys):
    n = DEFAULT_MAX_CELLS + 1
    path = write_spec(SMALL.replace("u_max = [1.0, 2.0]", f"seed = {list(range(n))}"))
    _one_line(capsys, cli.main(["sweep", str(path), "--dry-run"]), f"{n:,} cells")
    path = write_spec(SMALL)
    _one_line(capsys, cli.main(["sweep", str(path), "--dry-run", "--max-cells", "1"]),
              "2 cells (2)", "--max-cells 1")
    code = cli.main(["sweep", str(path), "--dry-run", "--max-cells", "2",
                     "--out", str(tmp_path / "s"), "--results", str(tmp_path / "r")])
    assert code == 0 and "2 cells" in capsys.readouterr().out


def test_a_spec_file_name_with_an_underscore_gives_a_valid_name(tmp_path, write_spec, capsys):
    path = write_spec(SMALL, name="my_first_sweep.toml")
    assert load(path).name == "my-first-sweep"
    code = cli.main(["sweep", str(path), "--dry-run", "--out", str(tmp_path / "s"),
                     "--results", str(tmp_path / "r")])
    assert code == 0, capsys.readouterr().err


def test_a_second_sweep_into_the_same_folder_is_refused(tmp_path, write_spec, capsys):
    path = write_spec(SMALL)
    out = tmp_path / "s"
    with sweep_lock(out):  # the first sweep, still running
        code = cli.main(["sweep", str(path), "--out", str(out), "--results", str(tmp_path / "r"),
                         "--workers", "1"])
        _one_line(capsys, code, "another sweep", f"pid {os.getpid()}")
    assert not (out / "cells").exists() and not (out / "sweep.json").exists()
    # the lock left behind by a finished (or killed) sweep blocks nobody
    with sweep_lock(out):
        pass


@pytest.mark.parametrize("err", [errno.EROFS, errno.ENOSPC])
def test_an_unwritable_results_folder_is_one_line_before_any_cell(tmp_path, write_spec, capsys,
                                                                  monkeypatch, err):
    path = write_spec(SMALL)
    results = tmp_path / "r"
    results.mkdir()
    real_open, real_mkdir = os.open, os.mkdir
    under = str(results)

    def fake_open(p, flags, *a, **kw):
        if os.fspath(p).startswith(under) and flags & os.O_CREAT:
            raise OSError(err, os.strerror(err), os.fspath(p))
        return real_open(p, flags, *a, **kw)

    def fake_mkdir(p, *a, **kw):
        if os.fspath(p).startswith(under):
            raise OSError(err, os.strerror(err), os.fspath(p))
        return real_mkdir(p, *a, **kw)

    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    code = cli.main(["sweep", str(path), "--out", str(tmp_path / "s"), "--results", str(results),
                     "--workers", "1"])
    _one_line(capsys, code, "--results", "cannot be written", os.strerror(err))
    assert not (tmp_path / "s").exists()
