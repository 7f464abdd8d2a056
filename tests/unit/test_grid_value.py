import numpy as np
import pytest

from reachbench import Grid, ValueFunction, make_system


def test_periodic_axes_exclude_their_end_point():
    g = Grid.for_system(make_system("air3d"), (5, 5, 8))
    np.testing.assert_allclose(g.axes[0], np.linspace(-1, 1, 5))
    assert g.axes[2][0] == pytest.approx(-np.pi)
    assert g.axes[2][-1] == pytest.approx(np.pi - 2 * np.pi / 8)
    assert g.spacings[2] == pytest.approx(2 * np.pi / 8)


def test_from_axes_round_trip():
    g = Grid.for_system(make_system("air3d"), (7, 6, 9))
    h = Grid.from_axes(g.axes, g.periodic)
    assert h.shape == g.shape and h.periodic == g.periodic
    np.testing.assert_allclose(h.lo, g.lo)
    np.testing.assert_allclose(h.hi, g.hi)


def _linear_vf(grid, times=(0.0, 1.0)):
    """V = a.x + b tau on a grid with no periodic axis (multilinear interpolation is exact)."""
    a = np.array([0.5, -2.0])
    x = grid.states()
    values = np.stack([x @ a + 3.0 * t for t in times])
    return ValueFunction(values, np.array(times), grid), a


def test_interpolation_is_exact_for_linear_fields():
    s = make_system("integrator2d")
    grid = Grid.for_system(s, (11, 9))
    vf, a = _linear_vf(grid)
    rng = np.random.default_rng(0)
    xq = rng.uniform(-2, 2, size=(50, 2))
    for tau in (0.0, 0.3, 1.0):
        np.testing.assert_allclose(vf.value(xq, tau), xq @ a + 3.0 * tau, atol=1e-12)
        np.testing.assert_allclose(vf.gradient(xq, tau), np.broadcast_to(a, (50, 2)), atol=1e-12)


def test_outside_the_box_is_nan_or_clamped():
    grid = Grid.for_system(make_system("integrator2d"), (11, 9))
    vf, a = _linear_vf(grid)
    xq = np.array([[3.0, 0.0]])
    assert np.isnan(vf.value(xq, 0.0)).all()
    assert vf.value(xq, 0.0, outside="clamp")[0] == pytest.approx(2.0 * a[0])
    with pytest.raises(ValueError, match="outside the saved times"):
        vf.value(xq, 1.5)


def test_interpolation_wraps_periodic_axes():
    s = make_system("advection2d")
    grid = Grid.for_system(s, (32, 24))
    x = grid.components()
    vf = ValueFunction(np.broadcast_to(s.target(x, np), grid.shape)[None], np.array([0.0]), grid)
    rng = np.random.default_rng(1)
    xq = rng.uniform(-np.pi, np.pi, size=(40, 2))
    shifted = xq + np.array([2 * np.pi, -4 * np.pi])
    np.testing.assert_allclose(vf.value(xq, 0.0), vf.value(shifted, 0.0), atol=1e-12)
    # across the seam the interpolant stays close to the smooth function
    seam = np.array([[np.pi - 1e-3, 0.3], [-np.pi + 1e-3, 0.3]])
    exact = s.target(tuple(seam.T), np)
    np.testing.assert_allclose(vf.value(seam, 0.0), exact, atol=2e-2)
    np.testing.assert_allclose(vf.gradient(seam, 0.0)[:, 0], np.cos(seam[:, 0]), atol=2e-2)


def test_save_and_load_round_trip(tmp_path):
    grid = Grid.for_system(make_system("air3d"), (5, 4, 6))
    values = np.random.default_rng(2).normal(size=(3,) + grid.shape)
    vf = ValueFunction(values, np.array([0.0, 0.5, 1.0]), grid, {"solver": "test"})
    path = tmp_path / "value.npz"
    vf.save(path)
    with np.load(path, allow_pickle=False) as data:
        assert {"values", "times", "axis0", "axis1", "axis2"} <= set(data.files)
        np.testing.assert_array_equal(data["axis2"], grid.axes[2])
    back = ValueFunction.load(path)
    np.testing.assert_array_equal(back.values, values)
    assert back.grid.periodic == grid.periodic and back.metadata["solver"] == "test"
    assert [p.name for p in tmp_path.iterdir()] == ["value.npz"]  # no temp file left


def test_value_function_rejects_mismatched_shapes():
    grid = Grid.for_system(make_system("integrator1d"), 11)
    with pytest.raises(ValueError, match="does not match"):
        ValueFunction(np.zeros((2, 10)), np.array([0.0, 1.0]), grid)
    with pytest.raises(ValueError, match="increasing"):
        ValueFunction(np.zeros((2, 11)), np.array([1.0, 0.0]), grid)
