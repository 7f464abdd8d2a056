"""Where a run folder goes, and how it gets there without harming anything else.

The rules (README, "What a run does to existing files"):

* ``--out`` names a new path or an empty folder: the run creates or fills it;
* it names a folder written by ``reachbench run`` (its ``manifest.json`` says so): the
  run refuses unless ``--overwrite``, and even then only if the folder holds nothing
  but the files that run listed in its manifest;
* anything else -- a file, a folder with other content, the current folder or one
  above it, the results folder or one above it, a path inside the cache -- is refused
  before any work starts, and nothing is touched.

A run is assembled in a hidden staging sibling ``.NAME.partial-PID`` holding a marker
file, and renamed into place at the end. Staging folders of killed runs (marker
present, same host, process gone) are removed by the next run writing beside them;
a folder without the marker is never removed, whatever its name.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import json
import logging
import os
import platform
import secrets
import shutil
from pathlib import Path

from reachbench.core.errors import UsageError

log = logging.getLogger(__name__)

#: ``manifest.json["kind"]`` of a run folder; what ``--overwrite`` may replace.
RUN_KIND = "reachbench-run"
#: Written into a staging folder at creation, removed just before it is published.
STAGING_MARKER = ".reachbench-staging"
#: Top-level entries of run folders written before manifests listed their files.
_LEGACY_LAYOUT = {"grid", "neural", "figures", "rollouts", "report.md", "report.html",
                  "metrics.csv", "manifest.json"}


def default_out(results: Path, system: str) -> Path:
    """``RESULTS/runs/SYSTEM-YYYYmmdd-HHMMSS-xxxxxx``: a random suffix, so that two runs
    started in the same second never share a folder."""
    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return results / "runs" / f"{system}-{stamp}-{secrets.token_hex(3)}"


def list_files(folder: Path) -> list[str]:
    """Relative POSIX paths of every file under ``folder``, sorted."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if not p.is_dir())


def read_manifest(folder: Path) -> dict | None:
    """The folder's ``manifest.json`` if it is a run's, else ``None``."""
    try:
        data = json.loads((folder / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict):
        return None
    if data.get("kind") == RUN_KIND:
        return data
    legacy = str(data.get("command", "")).startswith("reachbench") and "versions" in data
    return data if legacy and (folder / "metrics.csv").is_file() else None


def foreign_files(folder: Path, manifest: dict) -> list[str]:
    """Files in a run folder that its run did not write (``--overwrite`` must keep them)."""
    present = list_files(folder)
    if isinstance(manifest.get("files"), list):
        written = set(manifest["files"]) | {"manifest.json"}
        return [f for f in present if f not in written]
    return [f for f in present if f.split("/", 1)[0] not in _LEGACY_LAYOUT]


def _flag_path(flag: str, text) -> Path:
    raw = str(text)
    if not raw.strip():
        raise UsageError(f"{flag} {raw!r}: empty; give a folder path")
    if "\0" in raw:
        raise UsageError(f"{flag} {raw!r}: contains a NUL byte; give a plain folder path")
    path = Path(raw)
    if any(len(part.encode("utf-8", "surrogateescape")) > 200 for part in path.parts):
        raise UsageError(f"{flag} {raw[:60]!r}...: a path component is over 200 bytes; shorten it")
    return path


def _check_parents(flag: str, path: Path) -> None:
    """The nearest existing ancestor must be a writable folder."""
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{flag} {path}: {parent} is a file, not a folder; choose another path")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise UsageError(f"{flag} {path}: {parent} is not writable; choose another path")
            return


def check_results(text) -> Path:
    """Validate ``--results``: a folder (or a path that can become one)."""
    path = _flag_path("--results", text)
    if path.exists() and not path.is_dir():
        raise UsageError(f"--results {path}: is a file; point it at a folder (it holds cache/ and runs/)")
    for part in ("cache", "runs", "sweeps"):
        if (path / part).exists() and not (path / part).is_dir():
            raise UsageError(f"--results {path}: {path / part} is a file, and it must be a "
                             f"folder (reachbench keeps its {part} there); move it or choose "
                             "another --results")
    if not path.is_dir():  # only a folder still to be made needs a writable parent: an
        _check_parents("--results", path)  # existing one may be a shared read-only cache
    return path


def check_out(text, results: Path, overwrite: bool) -> Path:
    """Validate ``--out`` against the rules of this module (raises :class:`UsageError`)."""
    out = _flag_path("--out", text)
    where = out.resolve()
    cwd = Path.cwd().resolve()
    if where == cwd or where in cwd.parents:
        raise UsageError(f"--out {out}: is the current folder or one above it; name a new "
                         "folder for the run")
    res = results.resolve()
    if where == res or where in res.parents:
        raise UsageError(f"--out {out}: would hold the results folder {results} (its cache and "
                         f"runs); choose a folder of its own, e.g. {results / 'runs' / 'NAME'}")
    if where.is_relative_to(res / "cache"):
        raise UsageError(f"--out {out}: lies inside the cache {results / 'cache'}; choose "
                         f"another folder, e.g. {results / 'runs' / 'NAME'}")
    _check_parents("--out", out)
    if out.is_symlink():
        raise UsageError(f"--out {out}: is a symbolic link; give the folder it points to")
    if not out.exists():
        return out
    if not out.is_dir():
        raise UsageError(f"--out {out}: exists and is a file; choose a folder path")
    if not any(out.iterdir()):
        return out
    manifest = read_manifest(out)
    if manifest is None:
        raise UsageError(f"--out {out}: the folder exists and was not written by `reachbench "
                         "run`; nothing was changed; choose a new folder")
    if not overwrite:
        raise UsageError(f"--out {out}: holds an earlier run; pass --overwrite to replace it, "
                         "or choose another folder")
    foreign = foreign_files(out, manifest)
    if foreign:
        more = f" and {len(foreign) - 1} more" if len(foreign) > 1 else ""
        raise UsageError(f"--out {out}: holds {foreign[0]!r}{more}, which that run did not write; "
                         "--overwrite replaces only what reachbench wrote: move it first")
    return out


# -- staging and publishing ------------------------------------------------------------------
def create_staging(out: Path) -> Path:
    """Make the hidden staging folder of ``out`` (and clean up after killed runs)."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        _clean_stale(out.parent)
        staging = out.parent / f".{out.name}.partial-{os.getpid()}"
        if staging.exists() and (staging / STAGING_MARKER).is_file():
            shutil.rmtree(staging)
        staging.mkdir()
        (staging / STAGING_MARKER).write_text(json.dumps(_owner()), encoding="utf-8")
    except OSError as exc:
        raise UsageError(f"--out {out}: cannot create the run folder there "
                         f"({exc.strerror or exc}); choose another path") from None
    return staging


def discard_staging(staging: Path) -> None:
    """Remove a staging folder this process made (after a failure)."""
    if (staging / STAGING_MARKER).is_file():
        shutil.rmtree(staging, ignore_errors=True)


def publish(staging: Path, out: Path, overwrite: bool) -> Path:
    """Rename the finished staging folder to ``out``; return where the run now is.

    ``out`` is replaced only if ``overwrite`` and it is (still) a run folder holding
    nothing foreign. If another process put something at ``out`` while this run was
    working, the run goes to a fresh sibling instead and a warning says where.
    """
    (staging / STAGING_MARKER).unlink()
    manifest = read_manifest(out) if out.is_dir() else None
    if overwrite and manifest is not None and not foreign_files(out, manifest):
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.rename(out, old)
        os.rename(staging, out)
        shutil.rmtree(old, ignore_errors=True)
        return out
    try:
        os.rename(staging, out)  # fails unless out is absent or an empty folder
        return out
    except OSError as exc:
        if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY, errno.ENOTDIR, errno.EISDIR):
            raise
    alt = out.parent / f"{out.name}-{secrets.token_hex(3)}"
    os.rename(staging, alt)
    log.warning("%s appeared while this run was working and was left alone; the run was "
                "written to %s instead", out, alt)
    return alt


def _owner() -> dict:
    return {"host": platform.node(), "pid": os.getpid()}


def _clean_stale(folder: Path) -> None:
    """Remove staging folders of killed runs in ``folder``; finish interrupted swaps."""
    for path in folder.glob(".*.partial-*"):
        if _left_by_dead_run(path / STAGING_MARKER):
            log.info("removing %s, left by a run that was killed", path)
            shutil.rmtree(path, ignore_errors=True)
    for path in folder.glob(".*.old-*"):
        # An --overwrite swap killed between its two renames: put the old run back if
        # the new one never arrived, otherwise finish deleting the old one.
        name, _, pid = path.name[1:].rpartition(".old-")
        if not (pid.isdigit() and not _alive(int(pid)) and read_manifest(path) is not None):
            continue
        target = folder / name
        with contextlib.suppress(OSError):
            if target.exists():
                shutil.rmtree(path)
            else:
                os.rename(path, target)
                log.warning("restored %s, moved aside by an --overwrite that was killed", target)


def _left_by_dead_run(marker: Path) -> bool:
    try:
        owner = json.loads(marker.read_text(encoding="utf-8"))
        return owner["host"] == platform.node() and not _alive(int(owner["pid"]))
    except (OSError, ValueError, KeyError, TypeError):
        return False  # no readable marker: not provably ours, never removed


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: an existence check
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive, owned by another user
    return True
