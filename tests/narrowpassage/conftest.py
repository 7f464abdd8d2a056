"""Shared fixtures of the narrow-passage tests."""

import numpy as np
import pytest


class LinearField:
    """A synthetic value model ``V = a . x + b`` (a trained network in a real run):
    ``value(x, tau)`` and the constant ``gradient(x, tau) = a``."""

    def __init__(self, a, b):
        self.a, self.b = np.asarray(a, float), float(b)

    def value(self, x, tau):
        return np.asarray(x) @ self.a + self.b

    def gradient(self, x, tau):
        return np.broadcast_to(self.a, np.asarray(x).shape).copy()


@pytest.fixture
def linear_field():
    """The :class:`LinearField` class, to build synthetic value models."""
    return LinearField
