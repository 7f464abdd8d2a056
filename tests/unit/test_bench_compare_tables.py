"""benchmarks/compare.py (normalised slowdown check) and benchmarks/tables.py (report tables),
on fabricated pytest-benchmark JSON: no suite runs here."""

import importlib.util
import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[2] / "benchmarks"


def _module(name):
    spec = importlib.util.spec_from_file_location(f"_bench_{name}", BENCH / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


compare = _module("compare")
tables = _module("tables")


def _run(cases, sgemm=40.0, size="small", threads=1):
    """A pytest-benchmark JSON of ``{name: best seconds}`` at one sgemm rate."""
    return {"machine_info": {"cpu": "Test CPU", "cpu_flags": ["avx2", "fma"], "cores": 2,
                             "load_1min": 0.5, "torch": "2.13", "numba": "0.68", "size": size,
                             "yardstick": {"sgemm_gflops_1thread": sgemm, "load_1min": 0.1}},
            "datetime": "2026-12-23T19:00:00.000000+00:00",
            "benchmarks": [{"name": n, "fullname": f"benchmarks/test_x.py::{n}",
                            "stats": {"min": t, "median": 1.1 * t, "rounds": 3},
                            "extra_info": {"size": size, "threads": threads,
                                           "sgemm_gflops": sgemm, "x_sgemm_bound": 1.25}}
                           for n, t in cases.items()]}


def _write(tmp_path, name, data):
    path = tmp_path / name
    path.write_text(json.dumps(data))
    return path


def test_a_raw_slowdown_on_a_slower_machine_passes_and_a_real_one_fails(tmp_path):
    base = _write(tmp_path, "base.json", _run({"a": 1.0, "b": 2.0}, sgemm=40.0))
    # twice the seconds on a machine whose matmul is half as fast: the same code speed
    slower_cpu = _write(tmp_path, "cpu.json", _run({"a": 2.0, "b": 4.0}, sgemm=20.0))
    assert compare.main([str(base), str(slower_cpu), "--tolerance", "1.5"]) == 0
    # the same machine, case b three times as slow: a regression
    regressed = _write(tmp_path, "reg.json", _run({"a": 1.0, "b": 6.0}, sgemm=40.0))
    assert compare.main([str(base), str(regressed), "--tolerance", "2.0"]) == 1
    rows = {r.name.split("::")[1]: r for r in
            compare.compare(compare.load(base)[1], compare.load(regressed)[1], 2.0)}
    assert rows["a"].verdict == "ok" and rows["b"].verdict == "slower"
    assert rows["b"].ratio == pytest.approx(3.0)


def test_new_and_missing_cases_are_listed_not_failed(tmp_path):
    rows = compare.compare({"old": 10.0, "both": 5.0}, {"both": 5.5, "new": 1.0}, 2.0)
    assert [(r.name, r.verdict) for r in rows] == [("both", "ok"), ("new", "new"),
                                                   ("old", "missing")]
    with pytest.raises(ValueError, match="above 1"):
        compare.compare({}, {}, 1.0)


def test_runs_of_other_sizes_or_threads_are_refused(tmp_path, capsys):
    base = _write(tmp_path, "base.json", _run({"a": 1.0}))
    paper = _write(tmp_path, "paper.json", _run({"a": 1.0}, size="paper"))
    two = _write(tmp_path, "two.json", _run({"a": 1.0}, threads=2))
    assert compare.main([str(base), str(paper)]) == 2
    assert compare.main([str(base), str(two)]) == 2
    assert "differ" in capsys.readouterr().err


def test_a_file_may_hold_cases_at_several_threads(tmp_path):
    data = _run({"one": 1.0})
    data["benchmarks"] += _run({"two": 0.6}, threads=2)["benchmarks"]
    path = _write(tmp_path, "mixed.json", data)
    settings, cases = compare.load(path)
    assert settings["threads"] == {"benchmarks/test_x.py::one": 1, "benchmarks/test_x.py::two": 2}
    assert compare.main([str(path), str(path)]) == 0


def test_the_table_replaces_only_the_text_between_its_markers(tmp_path):
    begin, end = tables.markers()
    report = tmp_path / "BENCHMARKS.md"
    before, after = "# Report\n\nhand-written ✓ text\n\n", "\n\n## Later\nmore text\n"
    report.write_text(f"{before}{begin}\nold table\n{end}{after}", encoding="utf-8")
    run = _write(tmp_path, "run.json", _run({"test_grid": 2.5}))
    assert tables.main([str(run), "--report", str(report)]) == 0
    text = report.read_text(encoding="utf-8")
    assert text.startswith(before + begin) and text.endswith(end + after)
    assert "old table" not in text
    row = next(line for line in text.splitlines() if line.startswith("| `test_grid`"))
    assert [c.strip() for c in row.strip("|").split("|")] == [
        "`test_grid`", "2.5", "2.75", "3", "1", "40", "1.25", "–", "–"]
    assert "Test CPU (avx2, fma)" in text
    assert tables.main([str(run), "--report", str(report)]) == 0  # rerun: same text
    assert report.read_text(encoding="utf-8") == text


@pytest.mark.parametrize("body", ["no markers at all", "{end}\n{begin}\n",
                                  "{begin}\n{end}\n{begin}\n{end}\n"])
def test_a_report_without_one_ordered_pair_of_markers_is_left_alone(tmp_path, body):
    begin, end = tables.markers()
    report = tmp_path / "BENCHMARKS.md"
    report.write_text(body.format(begin=begin, end=end), encoding="utf-8")
    original = report.read_text(encoding="utf-8")
    run = _write(tmp_path, "run.json", _run({"a": 1.0}))
    assert tables.main([str(run), "--report", str(report)]) == 2
    assert report.read_text(encoding="utf-8") == original
