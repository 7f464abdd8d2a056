"""Cache entries cannot be poisoned, and a read-only or full cache answers in one line (issue 20).

Each test reproduces a case that, at commit 0851ba0, ended with a wrong number and
exit 0 or with a traceback.
"""

import errno
import logging
import os

import numpy as np
import pytest

from reachbench import Grid, ValueFunction, make_system
from reachbench.cli import main
from reachbench.core.errors import ResourceError
from reachbench.harness import store as store_module
from reachbench.harness.integrity import content_digest, file_digest, private_copy
from reachbench.harness.store import CONTENT_KEY, ResultStore

FAST = ["run", "integrator1d", "--grid", "21", "--accuracy", "low", "--times", "3",
        "--rollout-samples", "0", "--reference-check", "off"]


def _vf(fill=0.0):
    grid = Grid.for_system(make_system("integrator1d"), 11)
    return ValueFunction(np.full((2, 11), fill), np.array([0.0, 1.0]), grid, {"solver": "grid"})


def _run(capsys, *args):
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def _metric(folder, name, solver="grid"):
    import pandas as pd

    frame = pd.read_csv(folder / "metrics.csv")
    rows = frame[(frame.solver == solver) & (frame.metric == name)]
    return float(rows.value.iloc[-1])


def test_an_entry_records_the_sha256_of_what_its_file_holds(tmp_path):
    store = ResultStore(tmp_path)
    path = store.put("grid", {"k": 1}, _vf(2.0))
    hit = store.get("grid", {"k": 1})
    assert hit.metadata[CONTENT_KEY] == file_digest(path) == content_digest(_vf(2.0))
    assert content_digest(_vf(2.5)) != content_digest(_vf(2.0))


def test_an_entry_rewritten_in_place_is_refused_with_one_warning(tmp_path, caplog):
    store = ResultStore(tmp_path)
    path = store.put("grid", {"k": 1}, _vf(0.0))
    poisoned = ValueFunction.load(path)  # key and metadata kept: only the numbers move
    ValueFunction(poisoned.values + 5, poisoned.times, poisoned.grid, poisoned.metadata).save(path)
    with caplog.at_level(logging.WARNING, logger="reachbench.harness.store"):
        vf, hit = store.get_or_compute("grid", {"k": 1}, lambda: _vf(0.0))
    assert not hit and vf.values.max() == 0.0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "no longer match their sha256" in warnings[0]
    assert store.get("grid", {"k": 1}).values.max() == 0.0  # the entry itself was repaired


def test_an_entry_without_a_content_hash_is_computed_again(tmp_path):
    store = ResultStore(tmp_path)
    key_meta = {"cache_key": store_module.digest({"k": 1}), "solver": "grid"}
    old = _vf(7.0)
    ValueFunction(old.values, old.times, old.grid, key_meta).save(store.path("grid", key_meta["cache_key"]))
    assert store.get("grid", {"k": 1}) is None


def test_private_copy_never_shares_the_inode(tmp_path):
    src = tmp_path / "entry.npz"
    _vf(1.0).save(src)
    dst = tmp_path / "copy.npz"
    how = private_copy(src, dst)
    assert how in ("reflink", "copy")
    assert os.stat(src).st_ino != os.stat(dst).st_ino and os.stat(src).st_nlink == 1
    assert dst.read_bytes() == src.read_bytes()


def test_poisoning_a_run_folder_does_not_reach_the_next_run(tmp_path, capsys):
    """The issue's case: add 5 to a run's grid/value.npz, saved back to the same path."""
    results = tmp_path / "r"
    assert _run(capsys, *FAST, "--out", str(tmp_path / "a"), "--results", str(results))[0] == 0
    first = _metric(tmp_path / "a", "brt_volume_fraction")
    run_file = tmp_path / "a" / "grid" / "value.npz"
    assert os.stat(run_file).st_nlink == 1  # its own copy, not a hard link into the cache
    with np.load(run_file) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["values"] = arrays["values"] + 5
    np.savez(run_file, **arrays)
    code, out, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 0  # the cache entry was never touched: reusing it is right
    assert _metric(tmp_path / "b", "brt_volume_fraction") == first > 0


def test_poisoning_the_cache_entry_itself_is_caught_on_reuse(tmp_path, capsys):
    results = tmp_path / "r"
    assert _run(capsys, *FAST, "--out", str(tmp_path / "a"), "--results", str(results))[0] == 0
    first = _metric(tmp_path / "a", "brt_volume_fraction")
    [entry] = (results / "cache" / "grid").rglob("*.npz")
    with np.load(entry) as data:
        arrays = {k: data[k] for k in data.files}
    arrays["values"] = arrays["values"] + 5
    np.savez(entry, **arrays)
    code, out, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 0 and "reused cached ground truth" not in out
    assert _metric(tmp_path / "b", "brt_volume_fraction") == first > 0
    assert [line for line in err.splitlines() if "sha256" in line] == [
        line for line in err.splitlines() if line.startswith("WARNING")]


def test_a_second_run_reuses_an_intact_entry(tmp_path, capsys):
    results = tmp_path / "r"
    assert _run(capsys, *FAST, "--out", str(tmp_path / "a"), "--results", str(results))[0] == 0
    code, out, _ = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 0 and "reused cached ground truth" in out


def test_reference_check_says_when_its_coarse_solve_came_from_the_cache(tmp_path, capsys):
    args = [a for a in FAST if a not in ("--reference-check", "off")]
    results = tmp_path / "r"
    code, out, _ = _run(capsys, *args, "--out", str(tmp_path / "a"), "--results", str(results))
    assert code == 0 and "solved again on 14" in out
    code, out, _ = _run(capsys, *args, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 0 and "solved again" not in out and "reused from the cache" in out


# -- read-only and full disks --------------------------------------------------------------------
@pytest.fixture
def refuse_writes(monkeypatch):
    """``refuse_writes(root, err)``: every file or folder creation under ``root`` fails
    with ``err`` (root ignores permissions, so a read-only mount is imitated here)."""
    def install(root, err=errno.EROFS):
        root = os.path.abspath(root)
        real_open, real_mkdir = os.open, os.mkdir

        def under(path):
            return os.path.abspath(os.fspath(path)).startswith(root)

        def fake_open(path, flags, mode=0o777, *a, **kw):
            if under(path) and flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT):
                raise OSError(err, os.strerror(err), os.fspath(path))
            return real_open(path, flags, mode, *a, **kw)

        def fake_mkdir(path, mode=0o777, *a, **kw):
            if under(path):
                raise OSError(err, os.strerror(err), os.fspath(path))
            return real_mkdir(path, mode, *a, **kw)

        monkeypatch.setattr(os, "open", fake_open)
        monkeypatch.setattr(os, "mkdir", fake_mkdir)
    return install


def test_a_read_only_cache_serves_the_entries_it_holds(tmp_path, refuse_writes):
    store = ResultStore(tmp_path / "cache")
    store.put("grid", {"k": 1}, _vf(3.0))
    refuse_writes(tmp_path / "cache")
    vf, hit = store.get_or_compute("grid", {"k": 1}, lambda: pytest.fail("recomputed"))
    assert hit and vf.values.max() == 3.0


@pytest.mark.parametrize("err", [errno.EROFS, errno.ENOSPC])
def test_a_missing_entry_in_an_unwritable_cache_is_one_line(tmp_path, refuse_writes, err):
    refuse_writes(tmp_path / "cache", err)
    with pytest.raises(ResourceError, match="cannot be written .*--no-cache"):
        ResultStore(tmp_path / "cache").get_or_compute("grid", {"k": 1}, lambda: _vf())


def test_a_run_on_a_read_only_populated_cache_reads_it(tmp_path, capsys, refuse_writes):
    results = tmp_path / "r"
    assert _run(capsys, *FAST, "--out", str(tmp_path / "a"), "--results", str(results))[0] == 0
    refuse_writes(results)
    code, out, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 0, err
    assert "reused cached ground truth" in out


def test_a_read_only_results_in_a_read_only_parent_serves_its_entries(
        tmp_path, capsys, refuse_writes, monkeypatch):
    """Issue 26: a shared cache mounted read-only, its parent too, was refused as
    "PARENT is not writable" although every entry the run needs is there."""
    shared = tmp_path / "shared"
    results = shared / "r"
    assert _run(capsys, *FAST, "--out", str(tmp_path / "a"), "--results", str(results))[0] == 0
    refuse_writes(shared)
    real_access = os.access
    monkeypatch.setattr(os, "access", lambda path, mode, *a, **kw: False if (
        os.path.abspath(os.fspath(path)).startswith(str(shared)) and mode & os.W_OK)
        else real_access(path, mode, *a, **kw))
    code, out, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 0, err
    assert "reused cached ground truth" in out


def test_a_run_needing_a_write_to_a_read_only_cache_is_one_line(tmp_path, capsys, refuse_writes):
    results = tmp_path / "r"
    results.mkdir()
    refuse_writes(results)
    code, _, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 2 and err.count("\n") == 1 and "Read-only file system" in err
    assert not (tmp_path / "b").exists() and [p.name for p in tmp_path.iterdir()] == ["r"]


def test_results_cache_being_a_file_is_refused_before_work(tmp_path, capsys):
    results = tmp_path / "r"
    results.mkdir()
    (results / "cache").write_text("not a folder")
    code, _, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 2 and err.count("\n") == 1 and "cache" in err and "is a file" in err
    assert not (tmp_path / "b").exists()


def test_a_full_disk_for_out_is_one_line_and_leaves_nothing(tmp_path, capsys, refuse_writes):
    results = tmp_path / "r"
    assert _run(capsys, *FAST, "--out", str(tmp_path / "a"), "--results", str(results))[0] == 0
    # writes of the run folder fail midway: the staging folder exists, its files cannot
    real_open = os.open

    def full(path, flags, mode=0o777, *a, **kw):
        if ".partial-" in os.fspath(path) and flags & os.O_CREAT:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), os.fspath(path))
        return real_open(path, flags, mode, *a, **kw)

    import unittest.mock

    with unittest.mock.patch.object(os, "open", full):
        code, _, err = _run(capsys, *FAST, "--out", str(tmp_path / "b"), "--results", str(results))
    assert code == 2 and err.count("\n") == 1 and "No space left on device" in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "r"]  # clean-up kept
