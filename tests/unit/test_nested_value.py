"""A fine reference nested in a wider solve: who answers where, and what is extrapolated."""

import numpy as np
import pytest

from reachbench.core.grid import Grid
from reachbench.core.nested import EDGE_CELLS, NestedValue
from reachbench.core.value import ValueFunction


def _field(extent, n, offset):
    """V = x1 + offset on [-extent, extent] x [-pi, pi) (a periodic second axis)."""
    grid = Grid((-extent, -np.pi), (extent, np.pi), (n, 16), (False, True))
    x1, x2 = grid.components(sparse=False)
    v = x1 + 0.0 * x2 + offset
    return ValueFunction(np.stack([v, v]), np.array([0.0, 1.0]), grid)


def test_the_inner_solution_answers_inside_and_the_outer_one_elsewhere():
    inner, outer = _field(1.0, 21, 0.0), _field(2.0, 21, 10.0)
    nested = NestedValue(inner, outer)
    h = inner.grid.spacings[0]
    x = np.array([[0.0, 0.3], [1.0 - (EDGE_CELLS + 0.5) * h, 3.0], [1.0 - h, 0.0],
                  [1.5, -3.0], [-1.9, 1.0]])
    got = nested.value(x, 1.0)
    np.testing.assert_allclose(got, x[:, 0] + np.array([0, 0, 10, 10, 10]), atol=1e-12)
    np.testing.assert_allclose(nested.gradient(x, 1.0)[:, 0], 1.0, atol=1e-9)
    # only states beyond the outer box's non-periodic edges are extrapolated
    far = np.array([[2.5, 0.0], [-1.99, 100.0], [0.0, -100.0]])
    np.testing.assert_array_equal(nested.extrapolated(far), [True, False, False])


def test_an_outer_box_that_does_not_hold_the_inner_one_is_refused():
    with pytest.raises(ValueError, match="does not hold"):
        NestedValue(_field(2.0, 21, 0.0), _field(1.0, 21, 0.0))


def test_the_rollouts_fast_gradient_is_the_nested_gradient():
    from reachbench.evaluation.rollouts.fields import NestedGradient, gradient_field

    rng = np.random.default_rng(0)
    inner, outer = _field(1.0, 21, 0.0), _field(2.0, 21, 10.0)
    inner = ValueFunction(inner.values + rng.normal(size=inner.values.shape) * 0.1,
                          inner.times, inner.grid)
    nested = NestedValue(inner, outer)
    fast = gradient_field(nested)
    assert isinstance(fast, NestedGradient)
    x = np.column_stack([rng.uniform(-2, 2, 500), rng.uniform(-np.pi, np.pi, 500)])
    np.testing.assert_allclose(fast.gradient(x, 0.7), nested.gradient(x, 0.7), atol=1e-12)
    # the controller's own gradient reused inside the inner box
    query = x.copy()
    query[:, 0] = np.clip(query[:, 0], -1, 1)  # the controller's query: clamped to its box
    own = gradient_field(inner).gradient(query, 0.7)
    np.testing.assert_allclose(fast.gradient(x, 0.7, inner=own), nested.gradient(x, 0.7),
                               atol=1e-12)
