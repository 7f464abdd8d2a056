"""References as inputs: choosing one, projections through an exact reduction, sampled scores."""

import numpy as np
import pytest

from reachbench.cli import main
from reachbench.core.errors import UsageError
from reachbench.core.grid import Grid
from reachbench.core.projection import ProjectedValue
from reachbench.core.systems import make_system
from reachbench.core.value import ValueFunction
from reachbench.harness.references import plan


def test_the_default_reference_is_the_grid_or_the_systems_projection():
    air3d, c6 = make_system("air3d"), make_system("collision6d")
    assert plan(air3d, ("grid", "neural"), None).name == "grid"
    assert plan(air3d, ("neural",), None) is None
    ref = plan(c6, ("neural",), None)
    assert (ref.name, ref.kind, ref.projection) == ("air3d-projection", "projection", "air3d")
    assert plan(c6, ("neural",), "none") is None
    assert plan(air3d, ("grid", "neural"), "neural").kind == "exact"
    with pytest.raises(UsageError, match="--reference 'magic'.*choose from: grid, neural, none"):
        plan(air3d, ("grid", "neural"), "magic")


@pytest.fixture(scope="module")
def air3d_value():
    """A coarse but honest Air3D solution on the relative domain collision6d needs."""
    import gridsolver as gs

    c6 = make_system("collision6d", {"horizon": 0.2})
    low = c6.projections()["air3d"].system
    grid = Grid.for_system(low, (41, 41, 36))
    return c6, gs.solve(low, grid, [0.0, 0.1, 0.2], gs.SolverSettings.with_accuracy("medium"))


def test_projected_value_is_the_low_value_at_the_image(air3d_value):
    c6, vf = air3d_value
    projection = c6.projections()["air3d"]
    pv = ProjectedValue(vf, projection)
    x = np.random.default_rng(0).uniform(c6.domain.lo, c6.domain.hi, (500, 6))
    np.testing.assert_allclose(pv.value(x, 0.2), vf.value(projection.map_states(x), 0.2,
                                                         outside="clamp"))


class _Smooth:
    """A smooth stand-in for a low value function, with its exact gradient."""

    def value(self, y, tau, outside="clamp"):
        return np.sin(y[:, 0]) * np.cos(y[:, 1]) + 0.3 * np.sin(y[:, 2]) + tau

    def gradient(self, y, tau, outside="clamp"):
        return np.stack([np.cos(y[:, 0]) * np.cos(y[:, 1]), -np.sin(y[:, 0]) * np.sin(y[:, 1]),
                         0.3 * np.cos(y[:, 2])], axis=-1)


def test_projected_gradient_is_the_chain_rule():
    """grad V(x) = J^T grad V_low(phi(x)): checked against central differences of V itself."""
    c6 = make_system("collision6d")
    pv = ProjectedValue(_Smooth(), c6.projections()["air3d"])
    x = np.random.default_rng(1).uniform(c6.domain.lo, c6.domain.hi, (300, 6))
    h = 1e-5
    fd = np.stack([(pv.value(x + h * e, 0.5) - pv.value(x - h * e, 0.5)) / (2 * h)
                   for e in np.eye(6)], axis=-1)
    np.testing.assert_allclose(pv.gradient(x, 0.5), fd, atol=1e-6)


def test_a_6d_grid_solve_agrees_with_the_projected_air3d(air3d_value):
    """The reduction is exact: two independent grid solutions of the same game agree."""
    import gridsolver as gs

    c6, vf = air3d_value
    grid6 = Grid.for_system(c6, (11, 11, 10, 11, 11, 10))
    vf6 = gs.solve(c6, grid6, [0.0, 0.1, 0.2], gs.SolverSettings.with_accuracy("medium"))
    x = grid6.states().reshape(-1, 6)
    pv = ProjectedValue(vf, c6.projections()["air3d"])
    diff = vf6.at(0.2).ravel() - pv.value(x, 0.2)
    inner = np.all(np.abs(x[:, [0, 1, 3, 4]]) < 0.6, axis=1)  # away from the 6-D box's edges
    # the 6-D grid is the coarse one (dx 0.2, against 0.14 for the 3-D one on twice the span)
    assert np.sqrt(np.mean(diff[inner] ** 2)) < 0.03
    assert np.max(np.abs(diff[inner])) < 0.15
    assert np.mean((vf6.at(0.2).ravel() <= 0) == (pv.value(x, 0.2) <= 0)) > 0.98


def test_scores_on_samples_equal_scores_on_nodes_at_the_nodes(tmp_path):
    """Sampling the grid's own nodes reproduces the node metrics exactly."""
    from reachbench.evaluation.scoring.values import score_samples, score_values
    from reachbench.harness.context import RunContext
    from reachbench.harness.spec import RunSpec

    system = make_system("air3d")
    grid = Grid.for_system(system, (21, 21, 20))
    rng = np.random.default_rng(2)
    base = system.target(grid.components(sparse=False), np)
    ref = ValueFunction(np.stack([base, base - 0.1]), np.array([0.0, 1.0]), grid)
    app = ValueFunction(ref.values + 0.02 * rng.standard_normal(ref.values.shape), ref.times, grid)
    spec = RunSpec.build(system, ("grid",), (21, 21, 20), 2, tmp_path / "run",
                         results_dir=tmp_path / "r")
    on_nodes, on_samples = RunContext(spec, tmp_path), RunContext(spec, tmp_path)
    score_values(on_nodes, "x", app, ref, (1.0,), 0.05)
    score_samples(on_samples, "x", app, ref, grid.states().reshape(-1, 3), (1.0,), 0.05)
    nodes = {r["metric"]: r["value"] for r in on_nodes.rows}
    samples = {r["metric"]: r["value"] for r in on_samples.rows}
    for key in ("mse", "mae", "max_error", "band_mse", "false_safe_pct", "false_unsafe_pct",
                "volume_error_pct", "iou"):
        assert samples[key] == pytest.approx(nodes[key], rel=1e-9, abs=1e-12), key
    assert samples["false_safe_ucb95_pct"] > samples["false_safe_pct"]


@pytest.mark.parametrize("extra,flag", [
    (["--reference", "magic"], "--reference"),
    (["--reference", "air3d-projection"], "--reference"),  # not a projection of air3d
    (["--reference-grid", "2"], "--reference-grid"),
    (["--eval-samples", "0"], "--eval-samples"),
    (["--eval-samples", str(10**12)], "--eval-samples"),
    (["--solvers", "grid,neural", "--reference", "neural", "--reference-check", "on"],
     "--reference-check"),
    (["--reference", "slabs"], "--reference"),  # a bound of integrator2d, not of air3d
    (["--rollout-box", "0.5"], "--rollout-box"),
    (["--rollout-box", "nan"], "--rollout-box"),
])
def test_bad_reference_options_are_one_line_errors(tmp_path, capsys, extra, flag):
    code = main(["run", "air3d", "--grid", "11", "--accuracy", "low", "--out",
                 str(tmp_path / "run"), "--results", str(tmp_path / "r"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and flag in err, err
    assert list(tmp_path.iterdir()) == []


def test_a_grid_reference_carries_its_own_error_bar(tmp_path, capsys):
    import pandas as pd

    args = ["run", "integrator2d", "--grid", "41", "--accuracy", "low", "--results",
            str(tmp_path / "r")]
    assert main([*args, "--out", str(tmp_path / "on")]) == 0
    frame = pd.read_csv(tmp_path / "on" / "metrics.csv")
    own = frame[(frame.solver == "grid") & frame.metric.str.startswith("reference_")]
    assert {"reference_value_rms", "reference_band_rms", "reference_volume_uncertainty_pct"} \
        <= set(own.metric)
    assert (own.value >= 0).all()
    assert "own error" in (tmp_path / "on" / "report.md").read_text()
    assert main([*args, "--out", str(tmp_path / "off"), "--reference-check", "off"]) == 0
    off = pd.read_csv(tmp_path / "off" / "metrics.csv")
    assert not off.metric.str.startswith("reference_").any()
    capsys.readouterr()
