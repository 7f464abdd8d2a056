"""Value and BRT metrics on hand-made arrays with known answers."""

import numpy as np
import pytest

from reachbench.evaluation.scoring.metrics import (METRICS, boundary_band, brt_errors, split_names,
                                                    value_errors)


def test_value_errors_known_answer():
    ref = np.zeros(4)
    app = np.array([1.0, -2.0, 3.0, 0.0])
    out = value_errors(ref, app)
    assert out["mse"] == pytest.approx(14 / 4)
    assert out["mae"] == pytest.approx(6 / 4)
    assert out["max_error"] == 3.0
    assert out["count"] == 4


def test_value_errors_mask_and_non_finite_nodes():
    ref = np.array([[0.0, 1.0], [2.0, np.nan]])
    app = np.array([[0.5, 1.0], [0.0, 5.0]])
    assert value_errors(ref, app)["count"] == 3  # the nan node is left out
    band = value_errors(ref, app, mask=np.array([[True, False], [False, True]]))
    assert band == {"mse": 0.25, "mae": 0.5, "max_error": 0.5, "count": 1}
    empty = value_errors(ref, app, mask=np.zeros((2, 2), bool))
    assert empty["count"] == 0 and np.isnan(empty["mse"])


def test_value_errors_reject_mismatched_shapes():
    with pytest.raises(ValueError, match="shape"):
        value_errors(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="mask"):
        value_errors(np.zeros(3), np.zeros(3), mask=np.ones(4, bool))


def test_brt_errors_known_answer():
    # 10 equal cells: reference BRT = nodes 0-3, approx BRT = nodes 2-6.
    ref = np.array([-1, -1, -1, -1, 1, 1, 1, 1, 1, 1], float)
    app = np.array([1, 1, -1, -1, -1, -1, -1, 1, 1, 1], float)
    out = brt_errors(ref, app)
    assert out["false_safe_pct"] == pytest.approx(20.0)   # nodes 0, 1
    assert out["false_unsafe_pct"] == pytest.approx(30.0)  # nodes 4, 5, 6
    assert out["volume_error_pct"] == pytest.approx(50.0)
    assert out["iou"] == pytest.approx(2 / 7)
    assert out["reference_volume_pct"] == pytest.approx(40.0)
    assert out["approx_volume_pct"] == pytest.approx(50.0)
    assert out["volume_difference_pct"] == pytest.approx(10.0)


def test_brt_errors_name_the_sides_by_the_sense():
    """Issue 26: in a reach problem {V <= 0} is the set that reaches the target, so a node
    marked in it that truly is not (nodes 4-6 above) is the dangerous false reach."""
    ref = np.array([-1, -1, -1, -1, 1, 1, 1, 1, 1, 1], float)
    app = np.array([1, 1, -1, -1, -1, -1, -1, 1, 1, 1], float)
    reach = brt_errors(ref, app, "reach")
    assert reach["false_reach_pct"] == pytest.approx(30.0)  # nodes 4, 5, 6
    assert reach["false_unreach_pct"] == pytest.approx(20.0)  # nodes 0, 1
    assert not {"false_safe_pct", "false_unsafe_pct"} & set(reach)
    assert reach["volume_error_pct"] == brt_errors(ref, app, "avoid")["volume_error_pct"]
    assert split_names("reach") == ("false_reach_pct", "false_unreach_pct",
                                    "false_reach_ucb95_pct")
    assert split_names("avoid")[2] == "false_safe_ucb95_pct"
    assert all(name in METRICS for sense in ("avoid", "reach") for name in split_names(sense))
    assert "dangerous" in METRICS["false_reach_pct"].help
    with pytest.raises(ValueError, match="sense 'brat'"):
        brt_errors(ref, app, "brat")


def test_brt_boundary_value_zero_is_inside():
    out = brt_errors(np.array([0.0, 1.0]), np.array([1e-12, 1.0]))
    assert out["false_safe_pct"] == 50.0 and out["false_unsafe_pct"] == 0.0


def test_brt_errors_identical_and_empty_sets():
    v = np.linspace(-1, 1, 11)
    same = brt_errors(v, v.copy())
    assert same["volume_error_pct"] == 0.0 and same["iou"] == 1.0
    none = brt_errors(np.ones(5), np.ones(5))
    assert none["iou"] == 1.0 and none["volume_error_pct"] == 0.0


def test_brt_errors_on_a_3d_grid_counts_cells():
    ref = np.ones((4, 5, 6))
    app = np.ones((4, 5, 6))
    ref[0, 0, :] = -1  # 6 of 120 cells
    out = brt_errors(ref, app)
    assert out["false_safe_pct"] == pytest.approx(5.0)
    assert out["iou"] == 0.0


def test_boundary_band():
    v = np.array([-0.2, -0.05, 0.0, 0.04, 0.3])
    assert boundary_band(v, 0.05).tolist() == [False, True, True, True, False]
    with pytest.raises(ValueError):
        boundary_band(v, -1.0)


def test_registry_directions_are_valid():
    assert {m.better for m in METRICS.values()} <= {"lower", "higher", "equal", "info"}
    assert METRICS["false_safe_pct"].better == "lower" and METRICS["iou"].better == "higher"
