"""A sweep on dask against the same cells run one after another in one process.

Reads a finished sweep folder (``reachbench sweep SPEC --out SWEEP``): its wall time
(``sweep.json`` is written when the cells start, ``cells.csv`` when they are done),
each cell's time inside its worker, and the time of the shared solves. Then runs the
first ``--cells`` cells of the same spec here, one after another in this process, with
``--threads`` threads (default: every core, the fair comparison for one process), into
a scratch folder with a scratch cache that starts with the sweep's grid solutions (the
sweep solved them once before its cells; the trained networks are not copied, so every
cell trains). Prints both, the speed-up, and what dask costs a cell:

* speed-up = (mean sequential cell time x cells) / sweep wall time of the cells;
* dask's cost per cell = (workers x cell-phase wall time - sum of in-worker cell
  times) / cells: scheduling, transfers and idle workers at the end.

Usage::

    python benchmarks/bench_sweep.py SPEC.toml --sweep results/sweeps/activation-sweep \\
        --cells 2 --workers 2

Run it on an otherwise idle machine: it measures wall time.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import shutil
import tempfile
import time
from pathlib import Path


def sweep_times(folder: Path) -> dict:
    """Wall time, per-cell worker times and the shared solves' time of a finished sweep."""
    import pandas as pd

    cells = pd.read_csv(folder / "cells.csv")
    ran = cells[cells["status"] == "finished"]
    started = dt.datetime.fromisoformat(json.loads((folder / "sweep.json").read_text())["updated"])
    ended = dt.datetime.fromtimestamp((folder / "cells.csv").stat().st_mtime)
    refs = 0.0
    for ref in (folder / "references").glob("*/manifest.json"):
        refs += sum(json.loads(ref.read_text()).get("timings", {}).values())
    return {"wall": (ended - started).total_seconds(), "cell_seconds": list(ran["seconds"]),
            "cells": len(ran), "references": refs}


def sequential(spec_path: Path, n: int, threads: int, sweep_results: Path) -> list[float]:
    """Run the first ``n`` cells of the spec here, one after another; their seconds."""
    import dataclasses

    from reachbench import pipeline
    from reachbench.cli.run import run_command
    from reachbench.sweeps import cells
    from reachbench.sweeps.spec import load

    spec = load(spec_path)
    scratch = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    try:
        if (sweep_results / "cache" / "grid").is_dir():
            shutil.copytree(sweep_results / "cache" / "grid", scratch / "results" / "cache" / "grid")
        planned = cells.plan(spec, scratch / "out", scratch / "results", run_command())[:n]
        seconds = []
        for p in planned:
            request = dataclasses.replace(p.request, options={**p.request.options,
                                                              "threads": threads})
            started = time.perf_counter()
            pipeline.run(request)
            seconds.append(time.perf_counter() - started)
            print(f"sequential {p.cell.name}: {seconds[-1]:.0f} s", flush=True)
        return seconds
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("spec", type=Path)
    parser.add_argument("--sweep", type=Path, required=True, help="the finished sweep folder")
    parser.add_argument("--results", type=Path, default=Path("results"),
                        help="the sweep's results folder (its grid cache is copied)")
    parser.add_argument("--cells", type=int, default=2, help="cells to run sequentially")
    parser.add_argument("--workers", type=int, default=2, help="the sweep's worker count")
    parser.add_argument("--threads", type=int, default=2, help="threads of the sequential runs")
    args = parser.parse_args()
    swept = sweep_times(args.sweep)
    seq = sequential(args.spec, args.cells, args.threads, args.results)
    mean_seq = sum(seq) / len(seq)
    cell_phase = swept["wall"] - swept["references"]
    worker_mean = sum(swept["cell_seconds"]) / max(1, len(swept["cell_seconds"]))
    dask_cost = (args.workers * cell_phase - sum(swept["cell_seconds"])) / max(1, swept["cells"])
    print(f"sweep: {swept['cells']} cells in {swept['wall'] / 60:.1f} min wall "
          f"({swept['references']:.0f} s of shared solves), {worker_mean:.0f} s a cell in "
          f"its worker ({args.workers} workers, 1 thread each)")
    print(f"sequential: {len(seq)} cells, {mean_seq:.0f} s a cell ({args.threads} threads, one "
          f"process); {swept['cells']} cells would take {mean_seq * swept['cells'] / 60:.1f} min")
    print(f"speed-up of the sweep: {mean_seq * swept['cells'] / cell_phase:.2f}x; dask's cost "
          f"per cell (scheduling, transfers, idle workers): {dask_cost:.1f} s")


if __name__ == "__main__":
    main()
