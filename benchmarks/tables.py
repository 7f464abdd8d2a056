"""Write the speed suites' table into reports/BENCHMARKS.md from saved pytest-benchmark JSON.

    python benchmarks/tables.py                      # the newest file under .benchmarks/
    python benchmarks/tables.py RUN.json [RUN.json ...] [--report reports/BENCHMARKS.md]

Only the text between ``<!-- tables:suites:begin -->`` and ``<!-- tables:suites:end -->``
is replaced (the markers stay); everything else in the report is left byte for byte. A
report without both markers, in that order, exactly once, is refused (exit 2, nothing
written). Each run gives one line naming its machine (CPU, flags, load, versions) and one
row per case: best and median seconds, rounds, threads, the sgemm rate of the session,
the case's ``x_sgemm_bound`` (network cases), ``x_hj_reachability`` (the grid solve,
when the peer ran) and ``x_peer`` (the peer verifier's time over ours, same states).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NAME = "suites"


def markers(name: str = NAME) -> tuple[str, str]:
    """The begin and end comments that bracket a generated table."""
    return f"<!-- tables:{name}:begin -->", f"<!-- tables:{name}:end -->"


def _num(value, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}g}"


def table(runs: list[dict]) -> str:
    """The markdown of ``runs`` (parsed pytest-benchmark JSON): a machine line and a table each."""
    out = []
    for data in runs:
        m = data.get("machine_info", {})
        stick = m.get("yardstick") or {}
        flags = ", ".join(m.get("cpu_flags", []))
        out.append(f"{data.get('datetime', '?')[:16].replace('T', ' ')} UTC, size "
                   f"`{m.get('size', '?')}`: {m.get('cpu', '?')} ({flags}),"
                   f" {m.get('cores', '?')} cores, load {_num(stick.get('load_1min'), 2)} at the "
                   f"start, {_num(m.get('load_1min'), 2)} at the end; torch {m.get('torch', '?')}, "
                   f"numba {m.get('numba', '?')}; sgemm {_num(stick.get('sgemm_gflops_1thread'))} "
                   f"GFLOP/s on 1 thread.")
        out.append("")
        out.append("| case | best s | median s | rounds | threads | sgemm GFLOP/s "
                   "| × sgemm bound | × hj_reachability | × peer verifier |")
        out.append("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
        for b in data.get("benchmarks", []):
            s, info = b.get("stats"), b.get("extra_info", {})
            if s is None:
                continue
            out.append(f"| `{b['name']}` | {_num(s['min'])} | {_num(s['median'])} | "
                       f"{s['rounds']} | {info.get('threads', '–')} | "
                       f"{_num(info.get('sgemm_gflops'))} | {_num(info.get('x_sgemm_bound'))} | "
                       f"{_num(info.get('x_hj_reachability'))} | "
                       f"{_num(info.get('x_peer'))} |")
        out.append("")
    return "\n".join(out).rstrip("\n")


def replace_between(text: str, body: str, name: str = NAME) -> str:
    """``text`` with what lies between its ``name`` markers replaced by ``body``.

    Raises
    ------
    ValueError
        When a marker is missing, repeated, or the end comes before the begin.
    """
    begin, end = markers(name)
    if text.count(begin) != 1 or text.count(end) != 1:
        raise ValueError(f"the report needs {begin} and {end} exactly once each")
    head, rest = text.split(begin)
    if end not in rest:
        raise ValueError(f"{end} comes before {begin}")
    _, tail = rest.split(end)
    return f"{head}{begin}\n{body}\n{end}{tail}"


def newest_autosave(folder: Path) -> Path:
    """The most recently written JSON under pytest-benchmark's storage folder."""
    found = sorted(folder.glob("**/*.json"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise FileNotFoundError(f"no saved run under {folder}: run the suites with "
                                f"--benchmark-autosave, or name the JSON files")
    return found[-1]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="*", type=Path,
                   help="pytest-benchmark JSON files. Default: the newest under .benchmarks/")
    p.add_argument("--report", type=Path, default=ROOT / "reports" / "BENCHMARKS.md")
    args = p.parse_args(argv)
    try:
        paths = args.runs or [newest_autosave(Path.cwd() / ".benchmarks")]
        runs = [json.loads(path.read_text()) for path in paths]
        text = args.report.read_text(encoding="utf-8")
        new = replace_between(text, table(runs))
    except (OSError, ValueError) as exc:
        print(f"tables: {exc}", file=sys.stderr)
        return 2
    args.report.write_text(new, encoding="utf-8")
    print(f"tables: {len(runs)} run(s) into {args.report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
