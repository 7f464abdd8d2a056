"""Strict, small and deterministic: tiny grids, few threads, warnings are errors."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")
os.environ.setdefault("OMP_NUM_THREADS", "2")

import numpy as np
import pytest


@pytest.fixture(autouse=True)
def _strict_numpy():
    with np.errstate(all="raise"):
        yield


@pytest.fixture(autouse=True)
def _quiet_machine(monkeypatch):
    # A run's thread choice, wait policy and "busy machine" warning read the busy cores
    # (reachbench.core.threads); a test's output must not depend on what else the
    # machine runs. Tests of that policy fake the load themselves.
    from reachbench.core import threads

    monkeypatch.setattr(threads, "busy_cores", lambda window=0.25: 0.0)
