"""Content-addressed cache of ground-truth value functions under ``results/cache``.

The key is a sha256 of canonical JSON holding everything that determines the
numbers: system and parameters, grid, scheme, times, solver version, and a hash of
the source files of the solver and of the system's definition (an edit to either
invalidates the entry). Files are written atomically, and an entry is trusted only
if its stored key matches the one asked for and its arrays match the sha256 written
with them (``content_sha256`` in its metadata), checked on every reuse: an entry
changed after it was written (a tool rewriting a run's copy in place, a damaged disk)
is reported in one line and computed again, never reused. Run folders get their own
copy of an entry (:func:`private_copy`), never a hard link into the cache.

Reading a finished entry takes no lock (entries appear by an atomic rename and are
hashed), so a read-only cache serves every entry it holds; only a missing entry,
which must be written, needs the lock, and on a read-only cache that is refused in
one line (:class:`~reachbench.core.errors.ResourceError`).

Several processes may share one cache (the workers of a sweep, two runs started side
by side). Each entry has a lock file ``<key>.lock`` beside it: :meth:`ResultStore.claim`
holds it, :meth:`ResultStore.put` takes it for its write, and
:meth:`ResultStore.get_or_compute` holds it from the lookup to the write, so that a
second process asking for the same missing entry waits for the first one's result
instead of computing it again. The lock is an ``flock`` on that file, which the
kernel drops when its owner dies, so a lock left by a killed process never blocks
anyone: the next claimant takes it at once and says whose it was. The file names
its owner (host and pid) for the messages of those who wait.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import logging
import os
import platform
import threading
import time
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

from reachbench.core.errors import ResourceError
from reachbench.core.hashing import digest
from reachbench.core.value import ValueFunction
from reachbench.harness.integrity import content_digest, file_digest

log = logging.getLogger(__name__)

#: The metadata key of an entry's content hash (see :func:`content_digest`).
CONTENT_KEY = "content_sha256"
#: errno values that mean "this folder cannot be written": read-only, no permission,
#: full, over quota, or a path through a file.
WRITE_ERRNOS = (errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOSPC, errno.EDQUOT,
                errno.ENOTDIR, errno.EEXIST)

#: Locks this process holds, per thread: ``(lock path, thread id) -> depth`` (reentrant,
#: so that ``put`` inside ``get_or_compute`` does not wait for itself).
_HELD: dict[tuple[str, int], int] = {}
_HELD_GUARD = threading.Lock()


def default_results_dir() -> Path:
    """``$REACHBENCH_RESULTS`` or ``./results``."""
    return Path(os.environ.get("REACHBENCH_RESULTS", "results"))


class ResultStore:
    """Cache of value functions keyed by :func:`digest` of their specification."""

    def __init__(self, root: str | os.PathLike | None = None) -> None:
        self.root = Path(root) if root is not None else default_results_dir() / "cache"

    def path(self, kind: str, key: str) -> Path:
        return self.root / kind / key[:2] / f"{key}.npz"

    def lock_path(self, kind: str, key: str) -> Path:
        """The lock file of an entry (see :meth:`claim`)."""
        return self.path(kind, key).with_suffix(".lock")

    def get(self, kind: str, spec: Mapping[str, Any]) -> ValueFunction | None:
        """The cached value function for ``spec``, or ``None`` (also for a bad file).

        An entry is returned only if its stored key is ``spec``'s and its arrays
        match their recorded sha256; anything else is a miss, with a one-line warning.
        """
        key = digest(spec)
        path = self.path(kind, key)
        if not path.is_file():
            return None
        try:
            vf = ValueFunction.load(path)
            found = file_digest(path)
        except Exception as exc:  # a damaged entry is a miss, never a result
            log.warning("ignoring unreadable cache entry %s (%s)", path, exc)
            return None
        if vf.metadata.get("cache_key") != key:
            log.warning("ignoring cache entry %s: its stored key does not match", path)
            return None
        expected = vf.metadata.get(CONTENT_KEY)
        if expected != found:
            why = ("has no content hash (an older reachbench wrote it)" if expected is None
                   else "changed after it was written (its arrays no longer match their sha256)")
            log.warning("ignoring cache entry %s: it %s; computing it again", path, why)
            return None
        return vf

    def put(self, kind: str, spec: Mapping[str, Any], vf: ValueFunction) -> Path:
        """Store ``vf`` under ``spec`` atomically, with its content hash; writers take turns.

        Raises
        ------
        ResourceError
            When the cache cannot be written (read-only, full): one line naming it.
        """
        key = digest(spec)
        meta = dict(vf.metadata, cache_key=key, cache_spec=dict(spec))
        meta[CONTENT_KEY] = content_digest(vf)
        stored = ValueFunction(vf.values, vf.times, vf.grid, meta)
        path = self.path(kind, key)
        with self.claim(kind, spec):
            try:
                stored.save(path)
            except OSError as exc:
                raise self._unwritable(exc, kind, key) from None
        return path

    def _unwritable(self, exc: OSError, kind: str, key: str) -> Exception:
        """The one-line error of a cache that refuses a write (the OSError itself if not)."""
        if exc.errno not in WRITE_ERRNOS:
            return exc
        return ResourceError(f"the cache {self.root} cannot be written ({exc.strerror or exc}), "
                             f"and entry {kind}/{key[:12]} is not in it; point --results at a "
                             "writable folder with free space, or pass --no-cache")

    @contextlib.contextmanager
    def claim(self, kind: str, spec: Mapping[str, Any]) -> Iterator[None]:
        """Hold the entry of ``spec`` against other processes (and threads) while inside.

        Blocks while another process holds it, logging who that is. Reentrant within
        a thread. A lock whose owner died is taken over at once (the kernel released
        it); that is logged too.

        Raises
        ------
        ResourceError
            When the file system refuses locks (some network mounts): the message
            names the cache folder and the fix.
        """
        key = digest(spec)
        lock = self.lock_path(kind, key)
        held = (str(lock), threading.get_ident())
        with _HELD_GUARD:
            depth = _HELD.get(held, 0)
            _HELD[held] = depth + 1
        try:
            if depth:  # this thread holds it already
                yield
                return
            try:
                fd = _acquire(lock)
            except OSError as exc:
                raise self._unwritable(exc, kind, key) from None
            try:
                yield
            finally:
                _release(lock, fd)
        finally:
            with _HELD_GUARD:
                _HELD[held] -= 1
                if not _HELD[held]:
                    del _HELD[held]

    def get_or_compute(self, kind: str, spec: Mapping[str, Any],
                       compute: Callable[[], ValueFunction]) -> tuple[ValueFunction, bool]:
        """``(vf, hit)``: the cached entry, or ``compute()`` stored; computed once across processes.

        A process that finds the entry being computed by another waits for it and
        returns the stored result (``hit=True``) instead of computing it again. A
        finished entry is read without the lock (so a read-only cache serves it).
        """
        path = self.path(kind, digest(spec))
        before = _stamp(path)
        vf = self.get(kind, spec)
        if vf is not None:
            return vf, True
        with self.claim(kind, spec):
            # looked at again only if another process wrote it meanwhile (one warning
            # for an entry that is bad, not two)
            vf = self.get(kind, spec) if _stamp(path) != before else None
            if vf is not None:
                return vf, True
            self.put(kind, spec, compute())
            stored = self.get(kind, spec)
            if stored is None:  # written a moment ago: only a failing disk gets here
                raise ResourceError(f"cache entry {self.path(kind, digest(spec))} could not "
                                      "be read back after writing; check the disk")
            return stored, False


def _stamp(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns


def _owner() -> dict[str, Any]:
    return {"host": platform.node(), "pid": os.getpid(), "since": time.time()}


def _read_owner(fd: int) -> dict[str, Any]:
    try:
        data = json.loads(os.pread(fd, 4096, 0).decode("utf-8") or "{}")
        return data if isinstance(data, dict) else {}
    except (OSError, ValueError):
        return {}


def _alive(owner: Mapping[str, Any]) -> bool | None:
    """Whether the recorded owner still runs (``None``: another host, unknown)."""
    if owner.get("host") != platform.node() or not isinstance(owner.get("pid"), int):
        return None
    try:
        os.kill(owner["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        pass
    return True


def _flock(fd: int, lock: Path, blocking: bool) -> bool:
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | (0 if blocking else fcntl.LOCK_NB))
        return True
    except BlockingIOError:
        return False
    except OSError as exc:
        if exc.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS):
            raise ResourceError(f"the cache {lock.parent.parent.parent} is on a file system "
                                  "without file locks; put --results on a local disk or a "
                                  "mount with locking") from None
        raise


def _acquire(lock: Path) -> int:
    """Open and flock ``lock``; return its descriptor once this process owns it."""
    lock.parent.mkdir(parents=True, exist_ok=True)
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
        try:
            got = _flock(fd, lock, blocking=False)
            if not got:
                owner = _read_owner(fd)
                log.info("waiting for pid %s on %s, which is writing cache entry %s",
                         owner.get("pid", "?"), owner.get("host", "?"), lock.stem[:12])
                got = _flock(fd, lock, blocking=True)
            # The holder removes the file before it unlocks; if it did, this descriptor
            # belongs to a file nobody else will see, so start again on the new one.
            try:
                same = os.fstat(fd).st_ino == os.stat(lock).st_ino
            except FileNotFoundError:
                same = False
            if got and same:
                previous = _read_owner(fd)
                if previous and _alive(previous) is False:
                    log.info("took over the lock of cache entry %s left by pid %s, which no "
                             "longer runs", lock.stem[:12], previous.get("pid"))
                os.ftruncate(fd, 0)
                os.pwrite(fd, json.dumps(_owner()).encode("utf-8"), 0)
                return fd
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)


def _release(lock: Path, fd: int) -> None:
    """Remove the lock file, then unlock: waiters on the old file see it gone and retry."""
    try:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(lock)
    finally:
        os.close(fd)  # closing the descriptor drops the flock
