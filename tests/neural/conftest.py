"""Neural tests run on one torch thread: small nets, repeatable timings, no contention."""

import pytest
import torch

from reachbench.core import threads as thread_policy


@pytest.fixture(autouse=True)
def _one_thread(monkeypatch):
    # a NeuralValue or training without threads asks the thread policy: one here too
    monkeypatch.setattr(thread_policy, "threads",
                        lambda requested=None: 1 if requested is None else int(requested))
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
