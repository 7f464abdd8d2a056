"""A 2 x 2 `ci` sweep on a LocalCluster of two worker processes, end to end.

One sweep runs (through the command line, in its own process) while this test kills
the worker that runs the first cell, mid-cell; the tests then check what it wrote,
resume it, and run a sweep whose cell fails. Two workers asking for one uncached
reference solve it once.
"""

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time

import pandas as pd
import pytest

from reachbench import cli
from reachbench.sweeps import cells, engine
from reachbench.sweeps.report import write_outputs
from reachbench.sweeps.spec import load

pytestmark = pytest.mark.slow
STAGING = re.compile(r"^\.(.+)\.partial-(\d+)$")


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=":0", silence_logs=50) as c:
        yield c


def _kill_first_cell(folder, killed, stop):
    """Kill the worker process of the first cell seen running (its staging folder names it)."""
    while not stop.is_set():
        found = [STAGING.match(p.name) for p in folder.glob(".*.partial-*")] if folder.is_dir() else []
        found = [m for m in found if m]
        if found:
            time.sleep(1.0)  # well into the cell: its folder is half written
            killed.update(cell=found[0].group(1), pid=int(found[0].group(2)))
            os.kill(killed["pid"], signal.SIGKILL)
            return
        time.sleep(0.05)


def _sweep(args, cwd):
    return subprocess.run([sys.executable, "-m", "reachbench.cli", "sweep", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=1800,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})


@pytest.fixture(scope="module")
def swept(tmp_path_factory, cluster, tiny_spec):
    root = tmp_path_factory.mktemp("sweep")
    spec = root / "tiny.toml"
    spec.write_text(tiny_spec)
    out, results = root / "out", root / "results"
    killed, stop = {}, threading.Event()
    watcher = threading.Thread(target=_kill_first_cell, args=(out / "cells", killed, stop))
    watcher.start()
    try:
        done = _sweep([spec, "--out", out, "--results", results,
                       "--scheduler", cluster.scheduler_address], root)
    finally:
        stop.set()
        watcher.join()
    return {"spec": spec, "out": out, "results": results, "run": done, "killed": killed,
            "root": root, "scheduler": cluster.scheduler_address}


def test_the_sweep_finishes_every_cell_despite_a_killed_worker(swept):
    run, out = swept["run"], swept["out"]
    assert run.returncode == 0, run.stderr[-3000:]
    assert swept["killed"], "no cell was seen running"
    status = pd.read_csv(out / "cells.csv")
    assert list(status["status"]) == ["finished"] * 4
    # the killed cell ran again; its half-written staging folder was never published
    assert swept["killed"]["cell"] in set(status["cell"])
    assert not list((out / "cells").glob(".*")), "a staging folder was left behind"
    for name in status["cell"]:
        manifest = json.loads((out / "cells" / name / "manifest.json").read_text())
        assert all((out / "cells" / name / f).is_file() for f in manifest["files"])
        # the rollout seed stays put while the training seed varies
        assert manifest["evaluation"]["settings"]["seed"] == 0
    assert len(re.findall(r"cell \d/4 \S+ finished", run.stderr)) == 4
    assert "shared solves ready" in run.stderr


def test_the_tables_figures_and_report(swept):
    out = swept["out"]
    tidy = pd.read_csv(out / "sweep.csv")
    assert list(tidy.columns[:3]) == ["cell", "activation", "seed"]
    assert set(tidy["cell"]) == set(pd.read_csv(out / "cells.csv")["cell"])
    mse = tidy[(tidy["metric"] == "mse") & (tidy["solver"] == "neural") & (tidy["tau"] == 1)]
    assert len(mse) == 4 and (mse["value"] > 0).all()
    summary = pd.read_csv(out / "summary.csv")
    row = summary[(summary["metric"] == "mse") & (summary["activation"] == "sine")].iloc[0]
    sine = mse[mse["activation"] == "sine"]["value"]
    assert row["n"] == 2 and row["mean"] == pytest.approx(sine.mean())
    assert row["std"] == pytest.approx(sine.std()) and row["min"] == pytest.approx(sine.min())
    assert min(summary[summary["metric"] == "mse"]["vs_best"]) == 1.0
    assert set(summary["metric"]) == {"mse", "volume_error_pct", "false_safe_pct",
                                      "rollout_violation_rate_pct"}
    for name in ("metrics.png", "slices.png"):
        assert (out / "figures" / name).stat().st_size > 5000
    report = (out / "report.md").read_text()
    assert "## Summary" in report and "activation-relu_seed-1" in report
    assert "data:image/png;base64" in (out / "report.html").read_text()
    assert "| mse @ tau=1" in swept["run"].stdout


def test_a_rerun_skips_finished_cells_and_runs_only_the_rest(swept, capsys):
    out = swept["out"]
    args = ["sweep", str(swept["spec"]), "--out", str(out), "--results", str(swept["results"]),
            "--scheduler", swept["scheduler"]]
    stamps = {p.parent.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*/manifest.json")}
    assert cli.main(args) == 0
    assert "4 of 4 cells finished earlier; skipped" in capsys.readouterr().err
    skipped = pd.read_csv(out / "cells.csv")
    assert set(skipped["status"]) == {"skipped"}
    assert (skipped["seconds"] > 0).all()  # what each took when it ran, from its manifest
    shutil.rmtree(out / "cells" / "activation-relu_seed-0")
    assert cli.main(args[:-2] + ["--report-only"]) == 0  # a report of the finished ones
    assert pd.read_csv(out / "cells.csv")["status"].tolist().count("pending") == 1
    assert "not run yet" in (out / "report.md").read_text()
    assert cli.main(args) == 0
    assert "3 of 4 cells finished earlier; skipped" in capsys.readouterr().err
    status = pd.read_csv(out / "cells.csv").set_index("cell")["status"].to_dict()
    assert status.pop("activation-relu_seed-0") == "finished"
    assert set(status.values()) == {"skipped"}
    after = {p.parent.name: p.stat().st_mtime_ns for p in (out / "cells").glob("*/manifest.json")}
    assert {k: v for k, v in after.items() if k != "activation-relu_seed-0"} == {
        k: v for k, v in stamps.items() if k != "activation-relu_seed-0"}  # untouched
    assert len(pd.read_csv(out / "sweep.csv")["cell"].unique()) == 4


def test_a_cell_run_with_other_settings_is_refused(swept, capsys):
    changed = swept["root"] / "changed.toml"
    changed.write_text(swept["spec"].read_text().replace("steps = 60", "steps = 61"))
    code = cli.main(["sweep", str(changed), "--out", str(swept["out"]),
                     "--results", str(swept["results"]), "--dry-run"])
    err = capsys.readouterr().err
    assert code == 2 and "was run with other settings (neural_overrides)" in err


def test_a_failing_cell_is_recorded_and_the_others_go_on(swept, tmp_path, write_spec,
                                                         run_command):
    """On the default engine (a LocalCluster of its own), with a model that vanishes."""
    model = swept["out"] / "cells" / "activation-sine_seed-0" / "neural"
    for name in ("good", "doomed"):
        shutil.copytree(model, tmp_path / name)
    path = write_spec(f"""
        system = "air3d"
        solvers = ["grid", "neural"]
        [options]
        profile = "ci"
        grid = 21
        times = 3
        rollout_samples = 0
        [parameters]
        checkpoint = ["{tmp_path / 'good' / 'model.pt'}", "{tmp_path / 'doomed' / 'model.pt'}"]
        """)
    spec = load(path)
    out = tmp_path / "out"
    planned = cells.plan(spec, out, swept["results"], run_command)  # both cells check out
    shutil.rmtree(tmp_path / "doomed")  # ... and one model is gone when its cell runs
    out.mkdir()
    results = engine.run(planned, out, workers=1, bar=False)
    assert [r.status for r in results] == ["finished", "failed"]
    assert "UsageError" in results[1].error and "doomed" in results[1].error
    assert write_outputs(out, spec, results)["failed"] == 1
    status = pd.read_csv(out / "cells.csv")
    assert list(status["status"]) == ["finished", "failed"]
    assert "doomed" in status["error"][1] and "failed" in (out / "report.md").read_text()
    assert not (out / "cells" / planned[1].cell.name).exists()


def test_two_workers_asking_for_one_uncached_reference_solve_it_once(cluster, tmp_path,
                                                                     write_spec, tiny_spec,
                                                                     run_command):
    from dask.distributed import Client

    planned = cells.plan(load(write_spec(tiny_spec)), tmp_path / "out", tmp_path / "results",
                         run_command)
    request = cells.reference_request(planned[0].request, tmp_path / "out", None)
    with Client(cluster) as client:
        workers = list(client.scheduler_info()["workers"])
        futures = [client.submit(cells.prepare_reference, request, workers=[w], pure=False,
                                 key=f"ref-{i}") for i, w in enumerate(workers[:2])]
        done = client.gather(futures)
    assert len({d["pid"] for d in done}) == 2
    assert sorted(bool(d["solved"]) for d in done) == [False, True]  # one solved, one reused
    assert len(list((tmp_path / "results" / "cache" / "grid").rglob("*.npz"))) >= 2
    assert not list((tmp_path / "results" / "cache").rglob("*.lock"))
