"""What keeps a cache entry honest: the sha256 of its arrays, and copies that cannot write back.

:class:`reachbench.harness.store.ResultStore` records :func:`content_digest` of every
entry it writes and compares it with :func:`file_digest` of the file on every reuse.
Run folders receive entries through :func:`private_copy`: a hard link would let a tool
that rewrites a run's ``value.npz`` in place rewrite the cache entry too, and the next
run would reuse the changed numbers as ground truth.
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shutil
from collections.abc import Mapping
from typing import Any

import numpy as np

from reachbench.core.value import ValueFunction

#: Linux's FICLONE ioctl: a copy-on-write clone (btrfs, XFS), which cannot write through.
_FICLONE = 0x40049409


def content_digest(vf: ValueFunction) -> str:
    """sha256 of the arrays :meth:`ValueFunction.save` writes (what :func:`file_digest` reads)."""
    arrays = {"values": vf.values, "times": vf.times,
              "periodic": np.asarray(vf.grid.periodic),
              **{f"axis{i}": a for i, a in enumerate(vf.grid.axes)}}
    return _arrays_digest(arrays)


def file_digest(path: str | os.PathLike) -> str:
    """sha256 of the arrays of a ``value.npz`` (every member but its metadata)."""
    with np.load(path, allow_pickle=False) as data:
        return _arrays_digest({k: data[k] for k in data.files if k != "metadata"})


def _arrays_digest(arrays: Mapping[str, Any]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape};".encode("utf-8"))
        h.update(memoryview(a).cast("B") if a.size else b"")
    return h.hexdigest()


def private_copy(src: str | os.PathLike, dst: str | os.PathLike) -> str:
    """Make ``dst`` a copy of the cache entry ``src`` that cannot write through to it.

    A reflink (copy-on-write clone) where the file system offers one, else a byte
    copy; never a hard link, through which rewriting a run's file would change the
    cache entry. Returns ``"reflink"`` or ``"copy"``.
    """
    with open(src, "rb") as fin, open(dst, "wb") as fout:
        try:
            fcntl.ioctl(fout.fileno(), _FICLONE, fin.fileno())
            return "reflink"
        except OSError:  # not supported here (ext4, tmpfs, another device): copy
            shutil.copyfileobj(fin, fout, 16 * 2**20)
    return "copy"
