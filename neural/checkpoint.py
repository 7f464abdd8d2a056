"""Training checkpoints and finished models on disk (atomic writes, safe loads).

A checkpoint holds everything a resumed run needs to continue bit for bit: the
weights, the optimiser state, the step reached, the training time spent so far,
the last loss and the configuration (to refuse resuming a different run).
Files are loaded with ``torch.load(weights_only=True)``: no pickled code runs.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import torch

from reachbench.errors import UsageError
from reachbench.io import atomic_open, write_json

CHECKPOINT = "checkpoint.pt"
MODEL = "model.pt"
CONFIG = "config.json"
LOG = "training_log.csv"


def save_checkpoint(path: str | os.PathLike, *, model, optimizer, step: int, elapsed: float,
                    loss: float, config: dict[str, Any], **extra: Any) -> None:
    """Write the training state of ``step`` atomically (``extra``: more plain entries)."""
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), "step": int(step),
             "elapsed": float(elapsed), "loss": float(loss), "config": config, **extra}
    with atomic_open(path) as fh:
        torch.save(state, fh)


def load_checkpoint(path: str | os.PathLike, device: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint written by :func:`save_checkpoint`."""
    return torch.load(path, map_location=device, weights_only=True)


def save_model(folder: str | os.PathLike, model, config: dict[str, Any]) -> None:
    """``model.pt`` (a plain state dict) and ``config.json`` (how to rebuild it)."""
    folder = Path(folder)
    state = {k: v.detach().cpu() for k, v in model.state_dict().items()}
    with atomic_open(folder / MODEL) as fh:
        torch.save(state, fh)
    write_json(folder / CONFIG, config)


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """A state dict from ``path``, or a one-line :class:`UsageError` saying why not.

    Accepts a plain state dict or a dict holding one under ``"model"`` /
    ``"state_dict"`` (as training checkpoints do).
    """
    path = Path(path)
    if not path.is_file():
        raise UsageError(f"--checkpoint {path}: no such file")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # a foreign pickle, a truncated file, not a torch file at all
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UsageError(f"--checkpoint {path}: not a loadable torch state dict ({first[:160]})") from None
    if isinstance(data, dict):
        for key in ("model", "state_dict", "model_state_dict"):
            if isinstance(data.get(key), dict):
                data = data[key]
                break
    if not isinstance(data, dict) or not all(isinstance(v, torch.Tensor) for v in data.values()):
        raise UsageError(f"--checkpoint {path}: expected a state dict of tensors, found "
                         f"{type(data).__name__}")
    return data


def read_config(path: str | os.PathLike) -> dict[str, Any]:
    with open(path, encoding="utf-8") as fh:
        return json.load(fh)
