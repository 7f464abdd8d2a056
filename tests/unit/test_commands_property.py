"""Property: ``compare``, ``check``, ``report`` and ``sweep`` succeed, or say in one line what
is wrong and leave every file as it was; on success they write only what they own.

The same contract as ``reachbench run`` (``test_run_options_property.py``), for the
commands that read run folders. The workspace holds what a user has: their own files,
two finished runs, a baseline, a table an earlier ``compare`` wrote, a cache entry, a
sweep specification. Each example draws arguments (valid ones and hostile ones: paths
onto the user's files, into run folders, into the cache, under a file) and checks:

* exit 2: one line on stderr, and the workspace byte for byte as before;
* exit 0 (or 1 where the command means "a metric is worse" or "a cell failed"):
  only the files the command owns changed -- ``compare``: its ``--csv`` (a new path,
  or its own earlier table with ``--overwrite``); ``check --update``: the baseline (a
  new path or a baseline); ``report``: the run's ``report.md`` and ``report.html``;
  ``sweep``: its ``--out`` folder and the cache.

The sweep's cells are replaced by a stand-in that fails each cell without running it
(the cells are ``reachbench run``'s business, whose options have their own property).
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

from reachbench.cli import main

MAX_EXAMPLES = int(os.environ.get("REACHBENCH_PROPERTY_EXAMPLES", "200")) // 2

RUNS = ["run-a", "run-b", "mine", "missing", "file.txt", "results", "results/cache", "",
        "run-a/metrics.csv", "sweeps/s"]
FILES = ["table.csv", "earlier.csv", "mine/thesis.txt", "notes.csv", "file.txt", "file.txt/x.csv",
         "run-a/metrics.csv", "run-a/manifest.json", "run-a/report.md", "run-a/new.csv",
         "results/cache/x.csv", "results/cache/grid/entry.npz", "baseline.csv", "", ".", "ü/t.csv",
         "new/dir/t.csv", "x" * 300 + ".csv"]
#: Mostly a real run: the success path must be exercised too, not only refusals.
RUN = st.sampled_from(["run-a", "run-b"]) | st.sampled_from(RUNS)
NUMBERS = st.sampled_from(["1", "2", "0", "-1", "5000", "1e308", "nan", "", "é", str(10**23)])
SPEC = """
system = "integrator1d"
solvers = ["grid"]
[options]
grid = 5
accuracy = "low"
times = 2
rollout_samples = 0
[parameters]
u_max = [1.0, 2.0]
"""


@st.composite
def compare(draw):
    args = ["compare", draw(RUN), draw(RUN)]
    if draw(st.booleans()):
        args += ["--csv", draw(st.sampled_from(["table.csv", "earlier.csv"]) | st.sampled_from(FILES))]
    args += [f for f in ("--overwrite", "--all") if draw(st.booleans())]
    return args


@st.composite
def check(draw):
    args = ["check", draw(RUN)]
    if draw(st.integers(0, 5)):
        args += ["--baseline", draw(st.sampled_from(["baseline.csv", "new.csv"]) |
                                    st.sampled_from(FILES))]
    return args + [f for f in ("--update", "--all") if draw(st.booleans())]


@st.composite
def report(draw):
    return ["report", draw(RUN)]


@st.composite
def sweep(draw):
    args = ["sweep", draw(st.sampled_from(["spec.toml", "spec.toml", "spec.toml", "bad.toml", "my_spec.toml", "missing.toml",
                                           "file.txt", "mine/thesis.txt", "", "run-a"]))]
    options = {"--out": st.sampled_from(["sweeps/s", "sweeps/new"] + RUNS + FILES[:6]),
               "--results": st.sampled_from(["results", "elsewhere", "file.txt", "", "mine",
                                             "file.txt/r"]),
               "--max-cells": NUMBERS, "--workers": NUMBERS,
               "--scheduler": st.sampled_from(["tcp://127.0.0.1:8786", ""])}
    for name in draw(st.lists(st.sampled_from(sorted(options)), max_size=3, unique=True)):
        args += [name, draw(options[name])]
    return args + [f for f in ("--dry-run", "--report-only") if draw(st.booleans())]


def _owned(args: list[str]) -> tuple[str, ...]:
    """Path prefixes (relative to the workspace) the command may write on success."""
    def value(flag, default=None):
        return args[args.index(flag) + 1] if flag in args else default

    command = args[0]
    if command == "compare":
        return (value("--csv"),) if "--csv" in args else ()
    if command == "check":
        return (value("--baseline"),) if "--update" in args else ()
    if command == "report":
        return (f"{args[1]}/report.md", f"{args[1]}/report.html")
    results = value("--results", "results")
    return (value("--out", f"{results}/sweeps/"), f"{results}/cache")


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root``: a file's bytes, ``None`` for a folder."""
    return {p.relative_to(root).as_posix(): None if p.is_dir() else p.read_bytes()
            for p in sorted(root.rglob("*"))}


def _changed(before: dict, after: dict) -> set[str]:
    return {k for k in set(before) | set(after) if before.get(k, 0) != after.get(k, 0)}


def _inside(path: str, prefixes) -> bool:
    for prefix in prefixes:
        prefix = os.path.normpath(prefix) if prefix else None
        if prefix and (path == prefix or path.startswith(prefix.rstrip("/") + "/")
                       or prefix.startswith(path + "/")):  # its parent folders, created
            return True
    return False


def _workspace(root: Path) -> None:
    (root / "mine").mkdir()
    (root / "mine" / "thesis.txt").write_text("years of work")
    (root / "file.txt").write_text("a file")
    (root / "notes.csv").write_text("a,b\n1,2\n")
    (root / "spec.toml").write_text(SPEC)
    (root / "my_spec.toml").write_text(SPEC)
    (root / "bad.toml").write_text(SPEC.replace("u_max = [1.0, 2.0]", "u_max = []"))
    (root / "results" / "cache" / "grid").mkdir(parents=True)
    (root / "results" / "cache" / "grid" / "entry.npz").write_bytes(b"cached")
    for name, u in (("run-a", "1.0"), ("run-b", "1.5")):
        assert main(["-q", "run", "integrator1d", "--grid", "5", "--times", "2", "--accuracy",
                     "low", "--set", f"u_max={u}", "--out", name, "--results", "results"]) == 0
    assert main(["-q", "check", "run-a", "--baseline", "baseline.csv", "--update"]) == 0
    assert main(["-q", "compare", "run-a", "run-b", "--csv", "earlier.csv"]) == 0


@pytest.fixture(scope="module")
def template():
    """One workspace, copied per example."""
    with tempfile.TemporaryDirectory() as tmp, contextlib.chdir(tmp):
        _workspace(Path(tmp))
        yield Path(tmp)


def _stand_in_cells(monkeypatch):
    from reachbench.sweeps import engine

    def run(planned, out, **_):
        return [engine.CellResult(p.cell.name, "failed", error="stand-in") for p in planned]

    monkeypatch.setattr(engine, "run", run)


@settings(max_examples=MAX_EXAMPLES, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(args=st.one_of(compare(), check(), report(), sweep()))
def test_any_command_ends_in_success_or_one_line_and_writes_only_its_own(template, monkeypatch,
                                                                        args):
    _stand_in_cells(monkeypatch)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "ws"
        shutil.copytree(template, root)
        before = _tree(root)
        out, err = io.StringIO(), io.StringIO()
        with contextlib.chdir(root), contextlib.redirect_stdout(out), \
                contextlib.redirect_stderr(err):
            try:
                code = main(args)
            except SystemExit as exc:  # argparse's own errors
                code = exc.code
        err, after = err.getvalue(), _tree(root)
        event(f"{args[0]}: exit {code}")
        changed = _changed(before, after)
        if code == 2:
            assert err.count("\n") == 1, (args, err)
            assert not changed, (args, err, sorted(changed))
            return
        assert code == 0 or (code == 1 and args[0] in ("check", "sweep")), (args, code, err)
        if args[0] == "check" and code == 1:
            assert "worse than allowed" in out.getvalue(), (args, out.getvalue())
        stray = {p for p in changed if not _inside(p, _owned(args))}
        assert not stray, (args, sorted(stray))
        if args[0] == "compare" and "--csv" in args:  # never a file it did not write
            target = os.path.normpath(args[args.index("--csv") + 1])
            if target in before and target in changed:
                assert target == "earlier.csv" and "--overwrite" in args, (args, target)
        if args[0] == "check" and "--update" in args:  # a baseline or a new path only
            target = os.path.normpath(args[args.index("--baseline") + 1])
            if target in before and target in changed:
                assert target == "baseline.csv", (args, target)
