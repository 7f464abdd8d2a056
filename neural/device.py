"""Where a model runs: the torch device and the number of CPU threads."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch

from reachbench.errors import UsageError


def resolve_device(device: str) -> torch.device:
    """``cpu`` or ``cuda[:i]`` as a torch device, or a :class:`UsageError` saying why not."""
    text = str(device)
    if text != "cpu" and not text.startswith("cuda"):
        raise UsageError(f"--device {text!r}: choose cpu or cuda")
    if text.startswith("cuda") and not torch.cuda.is_available():
        raise UsageError(f"--device {text}: CUDA is not available to torch {torch.__version__} "
                         "on this machine; use --device cpu")
    try:
        return torch.device(text)
    except RuntimeError:
        raise UsageError(f"--device {text!r}: not a valid torch device; use cpu or cuda") from None


@contextlib.contextmanager
def torch_threads(threads: int | None) -> Iterator[None]:
    """Use ``threads`` intra-op threads inside the block (``None``: leave as is)."""
    if threads is None:
        yield
        return
    before = torch.get_num_threads()
    torch.set_num_threads(int(threads))
    try:
        yield
    finally:
        torch.set_num_threads(before)
