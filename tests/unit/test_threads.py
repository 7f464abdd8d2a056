"""The thread policy (reachbench.core.threads): free cores, the run's choice, the wait policy."""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys
from pathlib import Path

import pytest

from reachbench.core import threads as policy

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(autouse=True)
def _fresh(monkeypatch):
    """No earlier choice, no OMP_NUM_THREADS, and a machine of 8 cores at load 0 unless faked."""
    monkeypatch.setattr(policy, "_current", None)
    monkeypatch.setattr(policy, "_auto", None)
    monkeypatch.setattr(policy, "_at_start", None)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    fake(monkeypatch, cores=8, load=0.0)


def fake(monkeypatch, cores: int, load: float) -> None:
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(cores)), raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (load, load, load))
    monkeypatch.setattr(policy, "busy_cores", lambda window=0.25: load)


@pytest.mark.parametrize("cores, load, free", [(2, 1.08, 1), (2, 0.3, 2), (2, 0.6, 1),
                                               (8, 20.0, 1), (4, 0.0, 4), (16, 3.5, 13)])
def test_free_cores_are_the_affinity_minus_the_load_rounded_at_least_one(cores, load, free):
    assert policy.free_cores(cores, load) == free


def test_auto_takes_the_free_cores_of_the_affinity_not_of_the_machine(monkeypatch):
    fake(monkeypatch, cores=3, load=1.0)  # a cpuset of 3 on a bigger machine
    choice = policy.choose(None)
    assert (choice.threads, choice.source, choice.affinity, choice.free) == (2, "auto", 3, 2)
    assert "auto, the free cores: 2 of 3 cores free at load 1.00" in choice.reason()
    assert json.loads(json.dumps(choice.to_dict()))["threads"] == 2  # manifest-ready


def test_an_explicit_count_stays_exactly_that_and_warns_when_oversubscribed(monkeypatch, caplog):
    fake(monkeypatch, cores=2, load=1.2)
    with caplog.at_level(logging.WARNING, logger="reachbench.core.threads"):
        choice = policy.choose(2)
    assert choice.threads == 2 and choice.oversubscribed
    assert "1 of 2 cores are free" in caplog.text and "use --threads 1" in caplog.text


def test_no_warning_when_the_threads_fit(monkeypatch, caplog):
    fake(monkeypatch, cores=2, load=1.2)
    with caplog.at_level(logging.WARNING, logger="reachbench.core.threads"):
        assert policy.choose(None).threads == 1 and policy.choose(1).threads == 1
    assert caplog.text == ""


def test_omp_num_threads_is_the_users_choice_without_threads(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "3")
    choice = policy.choose(None)
    assert (choice.threads, choice.source) == (3, "OMP_NUM_THREADS")
    assert policy.choose(5).threads == 5  # --threads still wins
    monkeypatch.setenv("OMP_NUM_THREADS", "many")
    assert policy.choose(None).source == "auto"


def test_the_choice_is_made_once_per_run(monkeypatch):
    fake(monkeypatch, cores=4, load=2.0)
    assert policy.choose(None).threads == 2
    fake(monkeypatch, cores=4, load=0.0)  # the load drops mid-run: the run keeps its count
    assert policy.threads(None) == 2 and policy.threads(3) == 3
    assert policy.current().threads == 2


def test_threads_without_a_run_chooses_then(monkeypatch):
    fake(monkeypatch, cores=6, load=2.0)
    assert policy.current() is None
    assert policy.threads(None) == 4 and policy.current().source == "auto"


def test_a_run_with_threads_leaves_the_auto_count_for_calls_without(monkeypatch):
    fake(monkeypatch, cores=4, load=1.0)
    policy.choose(1)
    assert policy.threads(None) == 3


def test_the_wait_policy_is_set_only_where_the_user_set_none(monkeypatch):
    fake(monkeypatch, cores=2, load=1.0)  # one of two cores busy
    env = {}
    assert policy.apply_wait_policy(env) == policy.WAIT_POLICY
    assert env == {"OMP_WAIT_POLICY": "PASSIVE", "KMP_BLOCKTIME": "0"}
    for mine in ({"OMP_WAIT_POLICY": "ACTIVE"}, {"GOMP_SPINCOUNT": "10000"},
                 {"KMP_BLOCKTIME": "200"}, {"REACHBENCH_WAIT_POLICY": "0"}):
        env = dict(mine)
        assert policy.apply_wait_policy(env) == {} and env == mine


def test_an_idle_machine_keeps_the_spinning_wait_unless_passive_is_asked(monkeypatch):
    fake(monkeypatch, cores=2, load=0.3)  # measured: PASSIVE cost the idle grid solve 1.32x
    env = {}
    assert policy.apply_wait_policy(env) == {} and env == {}
    env = {"REACHBENCH_WAIT_POLICY": "passive"}
    assert policy.apply_wait_policy(env) == policy.WAIT_POLICY
    assert env["OMP_WAIT_POLICY"] == "PASSIVE"


def test_a_run_takes_the_measurement_of_its_start_once(monkeypatch):
    calls = []
    monkeypatch.setattr(policy, "busy_cores", lambda window=0.25: calls.append(1) or 1.0)
    monkeypatch.setattr(policy, "affinity", lambda: 2)
    monkeypatch.setattr(os, "environ", {})
    monkeypatch.setattr(policy, "_late", False)  # torch has loaded here: keep that to this test
    policy.apply_wait_policy()  # the command line's start: one core busy, PASSIVE
    assert policy.choose(None).threads == 1 and len(calls) == 1  # the same reading
    policy.choose(None)  # a later run measures afresh
    assert len(calls) == 2


def test_busy_cores_reads_what_others_use_from_proc_stat(monkeypatch):
    monkeypatch.undo()  # the real function, a fake /proc/stat
    reads = iter([{0: (100, 200), 1: (50, 200)}, {0: (125, 225), 1: (50, 225)}])
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(policy, "_cpu_jiffies", lambda cpus: next(reads))
    monkeypatch.setattr(policy.time, "sleep", lambda s: None)
    # cpu0 idle for all 25 ticks, cpu1 busy for all 25: one core busy
    assert policy.busy_cores() == pytest.approx(1.0)


def test_the_cli_sets_the_wait_policy_before_anything_else(monkeypatch):
    import reachbench.cli as cli

    calls = []
    monkeypatch.setattr(policy, "apply_wait_policy", lambda: calls.append("set"))
    monkeypatch.setattr(cli, "build_parser", lambda: calls.append("parser") or sys.exit(0))
    with pytest.raises(SystemExit):
        cli.main(["--help"])
    assert calls == ["set", "parser"]


def test_import_reachbench_api_sets_it_before_torch_and_import_reachbench_does_not():
    code = ("import os, sys; import reachbench; a = os.environ.get('OMP_WAIT_POLICY'); "
            "import reachbench.api; print(a, os.environ.get('OMP_WAIT_POLICY'), "
            "'torch' in sys.modules or 'numba' in sys.modules)")
    env = {k: v for k, v in os.environ.items() if k not in policy.WAIT_VARIABLES}
    env["PYTHONPATH"] = str(ROOT)
    env["REACHBENCH_WAIT_POLICY"] = "passive"  # whatever this machine's load is now
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True).stdout.split()
    assert out == ["None", "PASSIVE", "False"]


def test_the_threads_option_row_says_auto():
    from reachbench.harness.options import OPTIONS

    row = next(o for o in OPTIONS if o.name == "threads")
    assert row.text == policy.AUTO_TEXT and row.default is None


def test_torch_threads_without_a_count_uses_the_policy_and_restores(monkeypatch):
    import torch

    from neural.device import torch_threads

    fake(monkeypatch, cores=2, load=1.5)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with torch_threads(None):
            assert torch.get_num_threads() == 1  # the free core, not torch's every core
        assert torch.get_num_threads() == 2
        with torch_threads(2):
            assert torch.get_num_threads() == 2  # --threads 2 stays 2
    finally:
        torch.set_num_threads(before)


def test_a_run_records_its_threads_and_the_grid_solver_uses_them(tmp_path, capsys, monkeypatch):
    from reachbench.cli import main

    fake(monkeypatch, cores=2, load=1.3)
    out = tmp_path / "run"
    args = ["run", "integrator1d", "--grid", "21", "--accuracy", "low", "--times", "3",
            "--results", str(tmp_path / "results"), "--no-cache"]
    assert main(args + ["--out", str(out)]) == 0
    stdout, err = capsys.readouterr()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["threads"]["threads"] == 1 and manifest["threads"]["source"] == "auto"
    assert manifest["threads"]["load"] == 1.3 and "threads: 1 (auto" in stdout
    assert manifest["grid_solver"]["threads"] == 1  # numba's, set from the policy
    assert "busy machine" not in err
    assert main(args + ["--out", str(tmp_path / "two"), "--threads", "2"]) == 0
    _, err = capsys.readouterr()
    assert "--threads 2 on a busy machine" in err and "use --threads 1" in err
