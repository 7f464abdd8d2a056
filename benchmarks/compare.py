"""Hold a speed-suite run against a committed baseline; exit 1 on a slowdown beyond a tolerance.

    pytest benchmarks/ --benchmark-only --benchmark-json=run.json
    python benchmarks/compare.py benchmarks/baselines/small.json run.json --tolerance 2.0

Both files are pytest-benchmark JSON (``--benchmark-json`` or ``--benchmark-autosave``'s
files under ``.benchmarks/``). Why normalised, not raw seconds: the baseline was measured on
one machine and CI runs on another, whose CPU may be twice as fast or have twice the vector
width (AVX2 against AVX-512), so a raw time ratio says as much about the CPU as about the
code. Each case's best time is multiplied by the sgemm rate the same session measured at
the same threads a moment before (``benchmarks/conftest.py``'s ``yardstick``): GFLOP the
machine's matmul could have done in that time, a number that moves with the code, not
with the clock or the vector width. For a network case it is its ``x_sgemm_bound`` times
its FLOPs (exactly the bound's ratio); for the grid solver, the grid controller and the
sweep engine, which are not matmul bound, it is a proxy that still cancels most of a
machine's speed. The best time, not the mean, is compared: on a shared machine the other
rounds measure the neighbours.

A case in only one of the files is listed, not failed (a new case has no baseline yet; a
case the run skipped, e.g. hj_reachability when it is not installed, has no time).
Files of different sizes (``--size``), or a case run at other threads than its baseline,
are refused (exit 2): their numbers do not compare.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Row:
    """One case of the comparison: its normalised times, their ratio and the verdict."""

    name: str
    baseline: float | None
    current: float | None
    ratio: float | None
    verdict: str  # "ok", "slower", "new" (no baseline) or "missing" (not in the run)


def normalised(bench: dict) -> float:
    """A benchmark's best time x the session's sgemm rate (GFLOP/s): GFLOP-equivalents.

    Parameters
    ----------
    bench : dict
        One entry of a pytest-benchmark JSON's ``benchmarks`` list.
    """
    info = bench.get("extra_info", {})
    if "sgemm_gflops" not in info:
        raise ValueError(f"{bench.get('fullname', bench.get('name'))}: no sgemm_gflops in "
                         f"extra_info (not a run of benchmarks/conftest.py)")
    return float(bench["stats"]["min"]) * float(info["sgemm_gflops"])


def load(path: str | Path) -> tuple[dict, dict[str, float]]:
    """``(settings, cases)``: the run's size and each case's threads, and each case's
    normalised time. One file holds one size; its cases may run at different threads (the
    rollout step is timed at 1 and at 2)."""
    data = json.loads(Path(path).read_text())
    cases, sizes, threads = {}, set(), {}
    for bench in data.get("benchmarks", []):
        if bench.get("stats") is None:  # run with timing off: nothing to compare
            continue
        info = bench.get("extra_info", {})
        name = bench.get("fullname", bench["name"])
        sizes.add(info.get("size"))
        threads[name] = info.get("threads")
        cases[name] = normalised(bench)
    if len(sizes) > 1:
        raise ValueError(f"{path}: cases of several sizes {sorted(sizes, key=str)}")
    return {"size": sizes.pop() if sizes else None, "threads": threads}, cases


def check_settings(base: dict, run: dict) -> None:
    """Refuse (``ValueError``) a run of another size, or a case at other threads: their
    numbers do not compare."""
    if base["size"] != run["size"]:
        raise ValueError(f"baseline size {base['size']!r} and run size {run['size']!r} differ: "
                         f"run the suite with the baseline's --size")
    for name in sorted(set(base["threads"]) & set(run["threads"])):
        if base["threads"][name] != run["threads"][name]:
            raise ValueError(f"{name}: baseline at {base['threads'][name]} threads and run at "
                             f"{run['threads'][name]} differ: run the suite with the "
                             f"baseline's OMP_NUM_THREADS")


def compare(baseline: dict[str, float], current: dict[str, float],
            tolerance: float) -> list[Row]:
    """One :class:`Row` per case of either side; ``slower`` when current > tolerance x baseline.

    Parameters
    ----------
    baseline, current : dict
        Case name -> normalised time (:func:`load`).
    tolerance : float
        The slowdown factor allowed (2.0: fail only when twice as slow), > 1.
    """
    if not tolerance > 1:
        raise ValueError(f"tolerance {tolerance!r}: must be above 1 (2.0 allows twice as slow)")
    rows = []
    for name in sorted(set(baseline) | set(current)):
        base, cur = baseline.get(name), current.get(name)
        if base is None:
            rows.append(Row(name, None, cur, None, "new"))
        elif cur is None:
            rows.append(Row(name, base, None, None, "missing"))
        else:
            ratio = cur / base
            rows.append(Row(name, base, cur, ratio, "slower" if ratio > tolerance else "ok"))
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("baseline", type=Path, help="the committed baseline JSON")
    p.add_argument("run", type=Path, help="this run's JSON (--benchmark-json or autosave)")
    p.add_argument("--tolerance", type=float, default=2.0,
                   help="fail when a case's normalised time grew by more than this factor. "
                        "Default: %(default)s")
    args = p.parse_args(argv)
    try:
        base_settings, base = load(args.baseline)
        run_settings, run = load(args.run)
        check_settings(base_settings, run_settings)
        rows = compare(base, run, args.tolerance)
    except (OSError, ValueError, KeyError) as exc:
        print(f"compare: {exc}", file=sys.stderr)
        return 2
    for r in rows:
        ratio = f"{r.ratio:5.2f}x" if r.ratio is not None else "   -  "
        print(f"{r.verdict:8s} {ratio}  {r.name}")
    slower = [r for r in rows if r.verdict == "slower"]
    print(f"{len(slower)} of {len(rows)} cases slower than {args.tolerance}x the baseline "
          f"(time x sgemm rate)")
    return 1 if slower else 0


if __name__ == "__main__":
    sys.exit(main())
