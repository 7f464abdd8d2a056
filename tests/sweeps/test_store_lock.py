"""Concurrent writers of one cache entry: they take turns, compute it once, survive a kill."""

import json
import multiprocessing
import os
import signal
import time

import numpy as np
import pytest

from reachbench import Grid, ValueFunction, make_system
from reachbench.harness.store import ResultStore

SPEC = {"system": "integrator1d", "grid": [11], "test": "lock"}
CTX = multiprocessing.get_context("spawn")  # as dask's worker processes start


def _vf(fill=0.0):
    grid = Grid.for_system(make_system("integrator1d"), 11)
    return ValueFunction(np.full((2, 11), fill), np.array([0.0, 1.0]), grid, {"solver": "grid"})


def _lines(path):
    with open(path) as fh:
        return fh.read().split()


def _compute_once(root, log, pause):
    """A worker: get-or-compute the entry, appending to ``log`` whenever it computes."""
    def compute():
        with open(log, "a") as fh:
            fh.write(f"{os.getpid()}\n")
        time.sleep(pause)  # long enough for the other worker to arrive meanwhile
        return _vf(1.0)

    _, hit = ResultStore(root).get_or_compute("grid", SPEC, compute)
    with open(log + ".hits", "a") as fh:
        fh.write(f"{int(hit)}\n")


def _hold_forever(root, ready):
    with ResultStore(root).claim("grid", SPEC):
        open(ready, "w").close()
        time.sleep(600)


def test_two_processes_compute_a_missing_entry_once(tmp_path):
    log = str(tmp_path / "computed")
    procs = [CTX.Process(target=_compute_once, args=(str(tmp_path / "cache"), log, 1.5))
             for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
        assert p.exitcode == 0
    assert len(_lines(log)) == 1  # one solve ...
    assert sorted(_lines(log + ".hits")) == ["0", "1"]  # ... one reuse
    store = ResultStore(tmp_path / "cache")
    assert store.get("grid", SPEC).values.max() == 1.0
    assert not store.lock_path("grid", store.get("grid", SPEC).metadata["cache_key"]).exists()


def test_a_waiting_process_reuses_the_holders_entry(tmp_path):
    """Deterministic: this test holds the claim, so the worker must wait, then reuse."""
    store = ResultStore(tmp_path / "cache")
    log = str(tmp_path / "computed")
    with store.claim("grid", SPEC):
        worker = CTX.Process(target=_compute_once, args=(str(store.root), log, 0.0))
        worker.start()
        time.sleep(3.0)  # a worker that did not wait would have computed by now
        assert worker.is_alive() and not os.path.exists(log)
        store.put("grid", SPEC, _vf(2.0))  # reentrant: this thread holds the claim
    worker.join(60)
    assert worker.exitcode == 0 and not os.path.exists(log)
    assert _lines(log + ".hits") == ["1"]


def test_the_lock_of_a_killed_owner_is_taken_over(tmp_path, caplog):
    store = ResultStore(tmp_path / "cache")
    ready = tmp_path / "ready"
    holder = CTX.Process(target=_hold_forever, args=(str(store.root), str(ready)))
    holder.start()
    deadline = time.monotonic() + 60
    while not ready.exists():
        assert time.monotonic() < deadline and holder.is_alive()
        time.sleep(0.05)
    lock = next(store.root.rglob("*.lock"))
    assert json.loads(lock.read_text())["pid"] == holder.pid  # the file names its owner
    os.kill(holder.pid, signal.SIGKILL)
    holder.join(30)
    assert lock.exists()  # left behind by the killed owner
    caplog.set_level("INFO", logger="reachbench.harness.store")
    started = time.monotonic()
    vf, hit = store.get_or_compute("grid", SPEC, lambda: _vf(3.0))
    assert not hit and vf.values.max() == 3.0 and time.monotonic() - started < 5
    assert f"left by pid {holder.pid}" in caplog.text
    assert not lock.exists()


def test_a_failed_computation_releases_the_entry(tmp_path):
    store = ResultStore(tmp_path / "cache")

    def fail():
        raise RuntimeError("diverged")

    with pytest.raises(RuntimeError):
        store.get_or_compute("grid", SPEC, fail)
    assert store.get("grid", SPEC) is None and not list(store.root.rglob("*.lock"))
    vf, hit = store.get_or_compute("grid", SPEC, lambda: _vf(4.0))
    assert not hit and vf.values.max() == 4.0


def test_two_runs_asking_for_one_grid_solve_solve_it_once(tmp_path, monkeypatch):
    """The grid runner's cached_solve holds the entry from lookup to write (threads here)."""
    import threading

    import gridsolver
    from gridsolver import SolverSettings
    from reachbench.harness.runners.grid import cached_solve

    calls = []
    real = gridsolver.solve

    def slow_solve(*args, **kwargs):
        calls.append(threading.get_ident())
        time.sleep(1.0)  # the second caller arrives while this one solves
        return real(*args, **kwargs)

    monkeypatch.setattr(gridsolver, "solve", slow_solve)
    system = make_system("integrator1d")
    grid = Grid.for_system(system, 21)
    store = ResultStore(tmp_path / "cache")
    hits = []

    def ask():
        _, _, hit = cached_solve(store, system, grid, np.linspace(0, 0.5, 3),
                                 SolverSettings(), "brt")
        hits.append(hit)

    threads = [threading.Thread(target=ask) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(calls) == 1
    assert sorted(hits) == [False, True]


def test_a_second_identical_training_waits_instead_of_failing(tmp_path):
    import threading

    from reachbench.harness.runners.neural import _exclusive

    workdir = tmp_path / "neural" / "key"
    events = []
    holding = threading.Event()

    def first():
        with _exclusive(workdir):
            holding.set()
            time.sleep(0.5)
            events.append("first done")

    t = threading.Thread(target=first)
    t.start()
    holding.wait(10)
    with _exclusive(workdir):  # blocks until the first run's lock is gone
        events.append("second in")
    t.join(10)
    assert events == ["first done", "second in"]
