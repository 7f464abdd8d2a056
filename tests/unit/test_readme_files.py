"""The README's "Files" section names what a run writes outside --out and --results (issue 26)."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[2] / "README.md"


def _files_section() -> str:
    text = README.read_text(encoding="utf-8")
    match = re.search(r"^## Files\n(.*?)^## ", text, re.S | re.M)
    assert match, "README.md lost its Files section"
    return match.group(1)


def test_the_files_section_names_the_caches_where_the_code_puts_them(monkeypatch, tmp_path):
    from numba.misc.appdirs import AppDirs

    from gridsolver.codegen import kernel_dir

    monkeypatch.delenv("REACHBENCH_KERNEL_DIR", raising=False)
    monkeypatch.delenv("XDG_CACHE_HOME", raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    home = "~/" + Path(kernel_dir()).relative_to(tmp_path).as_posix()
    numba = "~/" + Path(AppDirs("numba", appauthor=False).user_cache_dir).relative_to(
        tmp_path).as_posix()
    section = _files_section()
    for words in ("Outside `--out` and `--results`", f"`{home}`", "`$REACHBENCH_KERNEL_DIR`",
                  "$XDG_CACHE_HOME", "`$NUMBA_CACHE_DIR`", f"`{numba}`", "`$MPLCONFIGDIR`",
                  "`~/.cache/matplotlib`"):
        assert words in section, words
