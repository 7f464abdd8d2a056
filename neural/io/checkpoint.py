"""Training checkpoints and finished models on disk (atomic, content-hashed, safe loads).

A checkpoint holds everything a resumed run needs to continue bit for bit: the
weights, the optimiser state, the step reached, the training time spent so far,
the last loss and the configuration (to refuse resuming a different run).
Files are loaded with ``torch.load(weights_only=True)``: no pickled code runs.

Every file is written with a sha256 of its content, so that a damaged file is
found before it is trusted:

* ``checkpoint.pt`` (internal) verifies itself: one header line
  ``reachbench-checkpoint/2 sha256=<hex> bytes=<n>`` followed by the
  ``torch.save`` payload it describes, written atomically as one file.
* ``model.pt`` stays a plain state dict (users ``torch.load`` it); its sha256 is
  stored as ``model_sha256`` in the ``config.json`` written after it.
* ``config.json`` records ``config_sha256``, the :func:`reachbench.harness.store.digest`
  of its other entries (a flipped digit in ``omega0`` changes the model as
  surely as one in the weights), and, for trained models, ``log_sha256`` of
  ``training_log.csv``.
* a checkpoint records the length and sha256 of the log it was written with, so
  that a resumed run continues exactly the rows it saw.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import pickle
import pickletools
import zipfile
from pathlib import Path
from typing import Any

import torch

from reachbench.core.errors import UsageError
from reachbench.core.hashing import file_sha256
from reachbench.core.io import atomic_open, write_json

CHECKPOINT = "checkpoint.pt"
MODEL = "model.pt"
CONFIG = "config.json"
LOG = "training_log.csv"
MODEL_HASH = "model_sha256"
CONFIG_HASH = "config_sha256"
LOG_HASH = "log_sha256"
LOG_COLUMNS = ("step", "loss", "pde", "boundary", "tau_max", "lr", "elapsed_s")

_MAGIC = b"reachbench-checkpoint/2"
_HEADER_MAX = 256  # the header line is ~110 bytes; a longer "line" is not a header
_ZIP = b"PK\x03\x04"
#: How ``torch.save``'s older (non-zip) format starts a file: its magic number, pickled.
_LEGACY_HEADER = pickle.dumps(torch.serialization.MAGIC_NUMBER, protocol=2)


class DamagedFile(UsageError):
    """A checkpoint or model whose content does not match its recorded sha256."""


def sha256_bytes(data: bytes) -> str:
    """The sha256 of ``data`` (hex)."""
    return hashlib.sha256(data).hexdigest()


def _torch_bytes(obj: Any) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def save_checkpoint(path: str | os.PathLike, *, model, optimizer, step: int, elapsed: float,
                    loss: float, config: dict[str, Any], **extra: Any) -> None:
    """Write the training state of ``step`` atomically (``extra``: more plain entries)."""
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": int(step),
             "elapsed": float(elapsed), "loss": float(loss), "config": config, **extra}
    payload = _torch_bytes(state)
    header = b"%s sha256=%s bytes=%d\n" % (_MAGIC, sha256_bytes(payload).encode(), len(payload))
    with atomic_open(path) as fh:
        fh.write(header)
        fh.write(payload)


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and verify a checkpoint written by :func:`save_checkpoint`.

    Raises
    ------
    DamagedFile
        When the file is truncated, altered, of the older unhashed format, or not a
        checkpoint at all (the message names the file and what is wrong).
    """
    path = Path(path)
    data = path.read_bytes()
    payload = _verified_payload(path, data)
    try:
        state = torch.load(io.BytesIO(payload), map_location=device, weights_only=True)
    except Exception as exc:  # the hash matched, yet torch cannot read it: still unusable
        raise DamagedFile(f"{path}: verified but unreadable ({_first_line(exc)})") from None
    if not isinstance(state, dict):
        raise DamagedFile(f"{path}: holds a {type(state).__name__}, not a training state")
    return state


def _verified_payload(path: Path, data: bytes) -> bytes:
    if data.startswith(b"PK\x03\x04"):  # a bare torch.save zip: the pre-hash format
        raise DamagedFile(f"{path}: written in the older format without a content hash, "
                          "so it cannot be verified")
    end = data.find(b"\n", 0, _HEADER_MAX)
    fields = data[:end].split(b" ") if end > 0 else []
    if len(fields) != 3 or fields[0] != _MAGIC:
        raise DamagedFile(f"{path}: not a reachbench checkpoint (no {_MAGIC.decode()} header)")
    try:
        expected = fields[1].removeprefix(b"sha256=").decode("ascii")
        size = int(fields[2].removeprefix(b"bytes="))
    except ValueError:
        raise DamagedFile(f"{path}: the checkpoint header is damaged") from None
    payload = data[end + 1:]
    if len(payload) != size:
        raise DamagedFile(f"{path}: {len(payload)} bytes of payload where the header "
                          f"records {size} (truncated or damaged)")
    if sha256_bytes(payload) != expected:
        raise DamagedFile(f"{path}: the content does not match its recorded sha256 (damaged)")
    return payload


def start_log(path: str | os.PathLike) -> None:
    """An empty training log (the header row), written atomically."""
    with atomic_open(path, "w") as fh:
        csv.DictWriter(fh, LOG_COLUMNS, lineterminator="\n").writeheader()


def append_log(path: str | os.PathLike, row: dict[str, Any]) -> None:
    """Append one row; a row lost to a kill is cut off on resume (:func:`logged_rows`)."""
    with open(path, "a", newline="", encoding="utf-8") as fh:
        csv.DictWriter(fh, LOG_COLUMNS, lineterminator="\n").writerow(row)


def logged_rows(path: str | os.PathLike, state: dict[str, Any], checkpoint: os.PathLike) -> bytes:
    """The log at ``path`` as the checkpoint ``state`` saw it: a verified prefix of the file.

    Rows appended after the checkpoint (by a run killed later) are cut off; a log
    that differs from the recorded one raises :class:`DamagedFile`.
    """
    path = Path(path)
    rows = path.read_bytes()[:state["log_bytes"]] if path.is_file() else b""
    if len(rows) != state["log_bytes"] or sha256_bytes(rows) != state["log_sha256"]:
        raise DamagedFile(f"{path} does not hold the rows recorded in {checkpoint} (damaged "
                          "or edited)")
    return rows


def save_model(folder: str | os.PathLike, model, config: dict[str, Any]) -> None:
    """``model.pt`` (a plain state dict) and ``config.json`` (how to rebuild it).

    ``config.json`` is written second and records the sha256 of ``model.pt``: its
    presence marks a finished model, and the hash lets a reader verify the weights.
    """
    folder = Path(folder)
    data = _torch_bytes({k: v.detach().cpu() for k, v in model.state_dict().items()})
    with atomic_open(folder / MODEL) as fh:
        fh.write(data)
    write_config(folder / CONFIG, {**config, MODEL_HASH: sha256_bytes(data)})


def write_config(path: str | os.PathLike, config: dict[str, Any]) -> None:
    """Write ``config`` as JSON with its own ``config_sha256``."""
    from reachbench.core.hashing import canonical_json

    # Hash what a reader will get back: JSON-native values only.
    plain = json.loads(canonical_json({k: v for k, v in config.items() if k != CONFIG_HASH}))
    write_json(path, {**plain, CONFIG_HASH: _config_digest(plain)})


def check_config_hash(config: dict[str, Any], where: str) -> None:
    """Raise :class:`DamagedFile` unless ``config`` matches its ``config_sha256``."""
    if config.get(CONFIG_HASH) != _config_digest(config):
        raise DamagedFile(f"{where}: {CONFIG} does not match its recorded {CONFIG_HASH} "
                          "(damaged or edited)")


def _config_digest(config: dict[str, Any]) -> str:
    from reachbench.core.hashing import digest

    return digest({k: v for k, v in config.items() if k != CONFIG_HASH})


def check_file_hash(path: str | os.PathLike, expected: str | None, where: str) -> None:
    """Raise :class:`DamagedFile` (prefixed ``where``) unless ``path`` hashes to ``expected``."""
    path = Path(path)
    if not path.is_file() or file_sha256(path) != expected:
        raise DamagedFile(f"{where}: {path.name} does not match the sha256 recorded in its "
                          f"{CONFIG} (damaged or replaced)")


def not_a_file(path: Path, where: str) -> str:
    """The one line for a ``--checkpoint`` that is not a file: missing, or a folder."""
    if path.is_dir():
        return (f"{where}: is a folder, and not a DeepReach run folder (no orig_opt.pickle); "
                "give a checkpoint file (a model.pt, a .pth) or a run folder")
    return f"{where}: no such file"


def read_state_dict(path: str | os.PathLike, where: str | None = None) -> dict[str, torch.Tensor]:
    """A state dict from ``path``, or a one-line :class:`UsageError` saying why not.

    Accepts a plain state dict or a dict holding one under ``"model"`` /
    ``"state_dict"`` (as training checkpoints do). ``where`` starts the messages
    (default ``--checkpoint PATH``).
    """
    path = Path(path)
    where = where or f"--checkpoint {path}"
    if not path.is_file():
        raise UsageError(not_a_file(path, where))
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a foreign pickle, a truncated file, not a torch file at all
        raise UsageError(_unloadable(path, where, exc)) from None
    if isinstance(data, dict):
        for key in ("model", "state_dict", "model_state_dict"):
            if isinstance(data.get(key), dict):
                data = data[key]
                break
    if not isinstance(data, dict) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise UsageError(f"{where}: expected a state dict of tensors, found {type(data).__name__}")
    return data


def _unloadable(path: Path, where: str, exc: Exception) -> str:
    """The one line for a file ``torch.load`` refuses: a torch file cut short or altered
    says so and how to get it back; anything else, torch's first sentence."""
    named = "the file" if str(path) in where else str(path)
    with open(path, "rb") as fh:
        head = fh.read(16)
    # A zip (torch's format) keeps its directory at the end: cut, it is no zip. A file of
    # the older format is five pickles and the raw tensors: cut in the pickles, they do not
    # parse; cut after them, torch fails on anything but its weights-only refusal.
    legacy = _starts_as(head, _LEGACY_HEADER)
    if isinstance(exc, EOFError) or "corrupt" in str(exc) \
            or _starts_as(head, _ZIP) and not zipfile.is_zipfile(path) \
            or legacy and (_pickles_cut(path) or "weights only" not in str(exc).lower()):
        return (f"{where}: {named} is truncated or damaged ({path.stat().st_size} bytes, not a "
                "complete torch file); download or export it again")
    return f"{where}: not a loadable torch state dict ({_first_line(exc)})"


def _starts_as(head: bytes, magic: bytes) -> bool:
    """Whether ``head`` begins with ``magic``, or ends inside it."""
    n = min(len(head), len(magic))
    return head[:n] == magic[:n]


def _pickles_cut(path: Path) -> bool:
    """Whether the five pickles an older-format torch file starts with are cut (parsed by
    :mod:`pickletools`, which runs nothing)."""
    with open(path, "rb") as fh:
        try:
            for _ in range(5):
                for _op in pickletools.genops(fh):
                    pass
        except ValueError:  # pickletools' "pickle exhausted before seeing STOP"
            return True
    return False


def _first_line(exc: Exception) -> str:
    """The exception's type and first sentence (torch's messages run over many lines)."""
    text = str(exc).strip()
    sentence = text.splitlines()[0].split(". ")[0].rstrip(".") if text else ""
    if len(sentence) > 160:
        sentence = sentence[:160].rsplit(" ", 1)[0] + " ..."
    return f"{type(exc).__name__}: {sentence}" if sentence else type(exc).__name__


def read_config(path: str | os.PathLike) -> dict[str, Any]:
    """``config.json`` as a dict (unchecked: see :func:`neural.load_native`)."""
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)
