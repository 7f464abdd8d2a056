"""Rollouts for every problem type: avoid BRT, reach BRT/BRS, reach-avoid BRAT.

Exact value functions (closed forms) must succeed, or stay safe, from every state
they mark, up to the states within a grid cell of the boundary; value functions
shifted on purpose must fail exactly where the shift lies. Early stop must not
change a verdict; leaving the disturbance field's box in reach of the target makes
a good outcome "unverified".
"""

from dataclasses import dataclass
from types import SimpleNamespace
from typing import ClassVar

import numpy as np
import pytest

import gridsolver as gs
from conftest import exact_vf
from reachbench import Grid, ValueFunction, make_system
from reachbench.core.systems import Integrator1D
from reachbench.evaluation.rollouts.sampling import sample_marked, sample_uniform
from reachbench.evaluation.rollouts.simulation import simulate
from reachbench.evaluation.settings import EvaluationSettings, rollouts_supported
from reachbench.evaluation.certify.statistics import recover_delta
from reachbench.evaluation.certify.controller import verify_solver


def shifted(vf, by):
    return ValueFunction(vf.values + by, vf.times, vf.grid)


class Constant:
    """A field whose gradient is the same everywhere (steers one way, whatever the state)."""

    def __init__(self, p):
        self.p = np.asarray(p, dtype=float)

    def gradient(self, x, tau):
        return np.broadcast_to(self.p, x.shape).copy()


@pytest.fixture(scope="module")
def reach1d():
    """1-D reach game the control wins by 0.5 per second: BRT |x| <= r + 0.5 tau."""
    system = make_system("integrator1d", {"mode": "reach"})
    return system, exact_vf(system)


@pytest.fixture(scope="module")
def air3d():
    system = make_system("air3d")
    grid = Grid.for_system(system, 25)
    vf = gs.solve(system, grid, np.linspace(0, 1, 6), gs.SolverSettings.with_accuracy("low"))
    return system, vf


# -- early stop ------------------------------------------------------------------------
def test_early_stop_keeps_every_air3d_verdict_and_saves_steps(air3d):
    system, vf = air3d
    x0 = sample_uniform(system, 3000, np.random.default_rng(0))
    # the grid's own controller, and one that only ever turns left (many violations)
    for controller in (vf, Constant([0.0, 0.0, 1.0])):
        full = simulate(system, x0, controller, vf, horizon=1.0, dt=0.01)
        fast = simulate(system, x0, controller, vf, horizon=1.0, dt=0.01, early_stop=True,
                        chunk=700)
        assert np.array_equal(full.failed, fast.failed)
        assert np.array_equal(full.unverified, fast.unverified)
        hit = full.failed
        assert np.array_equal(full.target_time[hit], fast.target_time[hit])
        assert 100 < full.violations < 2900 and full.unverified_count > 0
        assert np.all(full.steps_simulated == 100)
        assert fast.steps_simulated.mean() < 0.8 * full.steps_simulated.mean()
        never = fast.steps_simulated == 100
        assert np.array_equal(full.min_target[never], fast.min_target[never])


def test_recording_and_chunks_do_not_change_early_stopped_results(reach1d):
    system, vf = reach1d
    x0 = np.linspace(-2.0, 2.0, 101)[:, None]
    a = simulate(system, x0, vf, vf, horizon=1.0, dt=0.01, early_stop=True)
    b = simulate(system, x0, vf, vf, horizon=1.0, dt=0.01, early_stop=True, chunk=17,
                 record=[0, 50, 100])
    for field in ("failed", "unverified", "min_target", "target_time", "steps_simulated"):
        assert np.array_equal(getattr(a, field), getattr(b, field), equal_nan=True), field
    # x = 0 starts in the target: one state, then nothing (stopped)
    assert np.allclose(b.trajectories[1, 0], 0.0) and np.isnan(b.trajectories[1, 1:]).all()
    assert np.allclose(b.trajectories[:, 0, 0], [-2.0, 0.0, 2.0])


# -- reach BRT / BRS ---------------------------------------------------------------------
@pytest.mark.parametrize("problem", ["brt", "brs"])
def test_exact_reach_controller_reaches_from_every_state_it_marks(reach1d, problem):
    system, _ = reach1d
    vf = exact_vf(system, problem=problem)  # c > 0: BRS and BRT coincide
    h = vf.grid.spacings[0]
    x0, v0, _ = sample_marked(system, vf, 3000, 1.0, np.random.default_rng(1), sense="reach")
    assert np.all(v0 <= 0)
    res = simulate(system, x0, vf, vf, horizon=1.0, dt=0.01, problem=problem, early_stop=True)
    assert res.sense == "reach" and res.unverified_count == 0
    edge = np.abs(np.abs(x0[:, 0]) - 1.0) <= h
    assert not res.failed[~edge].any()
    # success means entering the target: the time is where the closing speed says
    t = res.target_time[~edge]
    assert np.allclose(t, np.maximum(np.abs(x0[~edge, 0]) - 0.5, 0) / 0.5, atol=0.011)


def test_optimistic_reach_value_fails_where_it_overclaims_and_delta_recovers_it(reach1d):
    system, ref = reach1d
    approx = shifted(ref, -0.1)  # claims |x| <= 1.1 can reach; the truth is |x| <= 1
    h = ref.grid.spacings[0]
    x0 = np.linspace(-2.0, 2.0, 801)[:, None]
    res = simulate(system, x0, approx, ref, horizon=1.0, dt=0.01, early_stop=True)
    truth = np.abs(x0[:, 0]) <= 1.0
    off = np.abs(np.abs(x0[:, 0]) - 1.0) > h
    assert np.array_equal(res.failed[off], ~truth[off])
    claimed = approx.value(x0, 1.0) <= 0
    assert np.sum(claimed & res.failed & off) > 30  # (1, 1.1] on both sides, 0.005 apart

    def sample(delta, n, rng):
        return sample_marked(system, approx, n, 1.0, rng, level=delta, sense="reach")[:2]

    def verify(states):
        out = simulate(system, states, approx, ref, horizon=1.0, dt=0.01, early_stop=True)
        return out.failed | out.unverified

    rec = recover_delta(sample, verify, epsilon=0.01, beta=1e-3, max_rounds=6, seed=0,
                        sense="reach")
    assert rec.verified and rec.rounds[0].violations > 20
    assert -0.1 - 0.02 <= rec.delta < -0.1 + 0.02
    recovered = approx.at(1.0) <= rec.delta
    assert not np.any(recovered & (ref.at(1.0) > 1e-9))


def test_reach_delta_steps_below_the_worst_failing_value():
    x = np.array([[0.0], [1.0]])
    first = (x, np.array([-0.5, -0.2]), np.array([False, True]))

    def sample(delta, n, rng):
        values = rng.uniform(-1.0, delta, size=n)
        return values[:, None], values

    rec = recover_delta(sample, lambda s: s[:, 0] > -0.3, epsilon=0.05, beta=0.01,
                        first=first, sense="reach", max_rounds=8)
    assert rec.rounds[0].max_violating_value == -0.2 and rec.rounds[1].delta < -0.2
    assert rec.verified and -0.31 < rec.delta < -0.29
    with pytest.raises(ValueError, match="sense"):
        recover_delta(sample, lambda s: s[:, 0] > 0, sense="sideways")


# -- reach-avoid BRAT ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def brat1d():
    system = make_system("reachavoid1d")
    return system, exact_vf(system, times=(0.0, 1.0, 2.0), problem="brat")


def test_exact_brat_controller_reaches_without_the_obstacle(brat1d):
    system, vf = brat1d
    h = vf.grid.spacings[0]
    x0, _, _ = sample_marked(system, vf, 2000, 2.0, np.random.default_rng(2), sense="reach")
    res = simulate(system, x0, vf, vf, horizon=2.0, dt=0.01, early_stop=True)
    assert res.problem == "brat"
    # the BRAT at T = 2 is [-1.5, 1.0): the target's reach, cut off by the obstacle at 1.0
    assert x0.min() >= -1.5 - h and x0.max() < 1.0
    edge = (np.abs(x0[:, 0] + 1.5) <= h) | (np.abs(x0[:, 0] - 1.0) <= h)
    assert not res.failed[~edge].any()
    assert np.isnan(res.obstacle_time).all()


def test_optimistic_brat_value_fails_in_and_behind_the_obstacle(brat1d):
    system, ref = brat1d
    approx = shifted(ref, -0.3)  # claims the obstacle [1, 1.5] and the states behind it
    x0 = np.linspace(-2.0, 2.0, 401)[:, None]
    res = simulate(system, x0, approx, ref, horizon=2.0, dt=0.01)
    claimed = approx.value(x0, 2.0) <= 0
    truth = ref.value(x0, 2.0) <= 0
    h = ref.grid.spacings[0]
    off = np.min(np.abs(x0 - np.array([-1.5, 1.0])), axis=1) > h
    assert np.array_equal(res.failed[off], ~truth[off])
    inside = (x0[:, 0] > 1.0) & (x0[:, 0] < 1.5)
    assert np.all(claimed[inside]) and np.all(res.obstacle_time[inside] == 0.0)
    behind = claimed & (x0[:, 0] > 1.5 + h)
    assert behind.sum() > 10 and res.failed[behind].all()
    # the first failure event of a BRAT is meeting the obstacle
    assert np.array_equal(res.first_violation, res.obstacle_time, equal_nan=True)


# -- avoid BRT on the 2-D integrator -------------------------------------------------------
@pytest.fixture(scope="module")
def avoid2d():
    system = make_system("integrator2d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
    return system, exact_vf(system, n=81)


def test_exact_avoid_controller_is_safe_from_every_state_it_marks(avoid2d):
    system, vf = avoid2d
    x0, _, _ = sample_marked(system, vf, 3000, 1.0, np.random.default_rng(3))
    res = simulate(system, x0, vf, vf, horizon=1.0, dt=0.01, early_stop=True)
    cell = max(vf.grid.spacings) * np.sqrt(2)
    near = vf.value(x0, 1.0) <= cell  # |grad V| <= 1: within a cell of the boundary
    assert not res.failed[~near].any()
    assert res.unverified_count == 0  # the disturbance wins inwards: nobody leaves the box


def test_optimistic_avoid_value_violates_where_it_overclaims(avoid2d):
    system, ref = avoid2d
    approx = shifted(ref, 0.1)
    x0 = sample_uniform(system, 4000, np.random.default_rng(4))
    v_ref = ref.value(x0, 1.0)
    res = simulate(system, x0, approx, ref, horizon=1.0, dt=0.01, early_stop=True)
    cell = max(ref.grid.spacings) * np.sqrt(2)
    off = np.abs(v_ref) > cell
    assert np.array_equal(res.failed[off], v_ref[off] <= 0)
    claimed_bad = (approx.value(x0, 1.0) > 0) & res.failed
    assert claimed_bad.sum() > 50


# -- unverified ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_box():
    """1-D avoid game the control wins, on a box [-1, 1]: l = 0.5 at its edge."""
    return make_system("integrator1d", {"mode": "avoid", "u_max": "1.0", "d_max": "0.5",
                                        "extent": "1.0"})


def test_leaving_the_box_in_reach_of_the_target_is_unverified(small_box):
    system = small_box
    vf = exact_vf(system, n=201)
    # moving out at 0.5/s: 0.9 leaves at t = 0.2 with l = 0.5 <= R (1 - 0.2) = 1.2;
    # 0.55 would leave at t = 0.9, but l > R t_left from t = 0.725 on: safe for sure
    x0 = np.array([[0.9], [-0.95], [0.55]])
    res = simulate(system, x0, vf, vf, horizon=1.0, dt=0.01, early_stop=True)
    assert res.unverified.tolist() == [True, True, False]
    assert not res.failed.any()
    # a reference solved on a wider box makes the same exits harmless
    big = exact_vf(make_system("integrator1d", {"mode": "avoid", "u_max": "1.0",
                                                "d_max": "0.5", "extent": "2.0"}), n=201)
    res_big = simulate(system, x0, vf, big, horizon=1.0, dt=0.01)
    assert not res_big.unverified.any() and res_big.left_domain[:2].all()


def test_failures_count_as_failures_wherever_the_trajectory_was(small_box):
    system = make_system("integrator1d", {"mode": "avoid", "u_max": "3.0", "d_max": "0.5",
                                          "extent": "1.0"})
    drive = Constant([1.0])  # u = +3, d = -0.5: 2.5 to the right, through the target
    x0 = np.array([[-0.6], [-1.2], [0.6]])
    res = simulate(system, x0, drive, drive, horizon=1.0, dt=0.01, early_stop=True)
    # -0.6 enters, then leaves the box; -1.2 starts outside, enters later; 0.6 leaves
    # at t = 0.16 with l = 0.5 <= R (1 - 0.16): that one is not shown safe
    assert res.failed.tolist() == [True, True, False]
    assert res.unverified.tolist() == [False, False, True]
    assert res.target_time[:2] == pytest.approx([0.04, 0.28], abs=0.011)


@dataclass(frozen=True)
class _Unbounded(Integrator1D):
    """The 1-D integrator without a Lipschitz constant: no rate bound is known."""

    name: ClassVar[str] = "unbounded1d"
    target_lipschitz: ClassVar = None


def test_without_a_rate_bound_nothing_stops_early_and_every_exit_counts():
    system = _Unbounded(mode="avoid", u_max=1.0, d_max=0.5, extent=1.0)
    vf = exact_vf(system, n=201)
    x0 = np.array([[0.9], [0.55], [0.2]])
    res = simulate(system, x0, vf, vf, horizon=1.0, dt=0.01, early_stop=True)
    assert res.unverified.tolist() == [True, True, False]  # 0.55 leaves at t = 0.9
    assert res.failed.tolist() == [False, False, True]  # 0.2 starts in the target
    assert res.steps_simulated.tolist() == [100, 100, 0]


# -- what the evaluation accepts, and verify_solver on the new problems ----------------------
def test_rollouts_supported_covers_every_problem_with_a_criterion():
    reach = make_system("integrator1d", {"mode": "reach"})
    avoid = make_system("integrator1d", {"mode": "avoid"})
    assert rollouts_supported(reach, {}) is None
    assert rollouts_supported(reach, {"problem": "brs"}) is None
    assert rollouts_supported(avoid, {"problem": "brt"}) is None
    assert rollouts_supported(make_system("reachavoid1d"), {}) is None
    assert "BRS" in rollouts_supported(avoid, {"problem": "brs"})
    assert "obstacle" in rollouts_supported(reach, {"problem": "brat"})


class _Ctx:
    """The slice of a run context that ``verify_solver`` uses."""

    def __init__(self, tmp_path, system, models, options):
        self.system, self.models, self.values = system, models, dict(models)
        self.request = SimpleNamespace(reference="grid", options=options, progress=False)
        self.staging = tmp_path
        self.rows, self.notes = [], []
        self.rollout_fields = {}

    def add_metric(self, solver, metric, value, unit, **scope):
        self.rows.append((solver, metric, scope.get("disturbance"), value))

    def note(self, text):
        self.notes.append(text)

    def metric(self, solver, metric):
        found = [v for s, m, _, v in self.rows if s == solver and m == metric]
        assert len(found) == 1, (solver, metric)
        return found[0]


SETTINGS = EvaluationSettings(samples=600, dt=0.01, epsilon=0.02, beta=1e-3, rounds=5, record=4)


def test_verify_solver_names_reach_metrics_and_recovers_the_reach_offset(tmp_path, reach1d):
    system, ref = reach1d
    ctx = _Ctx(tmp_path, system, {"grid": ref, "optimist": shifted(ref, -0.05)}, {})
    for name in ("grid", "optimist"):
        verify_solver(ctx, name, "reference", SETTINGS, 1.0)
    assert ctx.metric("grid", "rollout_marked_reach") == 600
    assert ctx.metric("grid", "rollout_failures") <= 3  # boundary cells only
    assert ctx.metric("optimist", "rollout_failures") > 10
    assert ctx.metric("optimist", "rollout_failure_ucb_pct") > ctx.metric(
        "optimist", "rollout_failure_rate_pct")
    assert -0.05 - 0.02 <= ctx.metric("optimist", "delta_level") < -0.05 + 0.01
    assert ctx.metric("optimist", "delta_verified") == 1
    assert ctx.metric("optimist", "recovered_false_reach_pct") == 0
    assert ctx.metric("optimist", "conservatism_pct") == 0
    assert not any(m == "rollout_violations" for _, m, _, _ in ctx.rows)
    assert ctx.metric("grid", "rollout_steps_simulated_pct") < 100
    saved = np.load(tmp_path / "rollouts" / "optimist-reference.npz")
    assert saved["failed"].sum() == ctx.metric("optimist", "rollout_failures")
    assert str(saved["problem"]) == "brt" and str(saved["sense"]) == "reach"


def test_verify_solver_on_a_brat_counts_obstacle_hits(tmp_path, brat1d):
    system, ref = brat1d
    ctx = _Ctx(tmp_path, system, {"grid": ref, "optimist": shifted(ref, -0.3)}, {})
    settings = EvaluationSettings(samples=400, dt=0.01, epsilon=0.05, beta=1e-2, rounds=4,
                                  record=0)
    verify_solver(ctx, "optimist", "reference", settings, 2.0)
    assert ctx.metric("optimist", "rollout_obstacle_hits") > 0
    assert ctx.metric("optimist", "rollout_failures") >= ctx.metric("optimist",
                                                                     "rollout_obstacle_hits")
    assert ctx.metric("optimist", "delta_verified") == 1
    assert ctx.metric("optimist", "delta_level") < -0.25


def test_unverified_rollouts_are_reported_and_bounded_apart(tmp_path, small_box):
    """Everything the controller marks leaves the box in reach of the target: the count and
    the bound that treats those rollouts as failed say so; the violation bound and the
    delta-level count real failures only (see verify.bad)."""
    system = small_box
    vf = exact_vf(system, n=201)
    ctx = _Ctx(tmp_path, system, {"grid": vf}, {})
    settings = EvaluationSettings(samples=300, dt=0.01, epsilon=0.1, beta=1e-2, rounds=3,
                                  record=0)
    verify_solver(ctx, "grid", "reference", settings, 1.0)
    assert ctx.metric("grid", "rollout_violations") == 0
    assert ctx.metric("grid", "rollout_unverified") > 100
    assert ctx.metric("grid", "rollout_unverified_as_failed_ucb_pct") > 30
    assert ctx.metric("grid", "rollout_violation_ucb_pct") < 1.5
    assert ctx.metric("grid", "delta_verified") == 1


def test_without_a_disturbance_leaving_the_box_is_recorded_but_never_unverified(air3d):
    """No field plays a worst case for car5d (both inputs are controls): a rollout is the
    closed loop itself wherever it goes. Air3D's pursuer field is trusted in its box only."""
    from reachbench.evaluation.rollouts.outcomes import Rules, Tracker

    car = make_system("car5d")
    assert car.disturbance_box.dim == 0
    for system, adversary in ((car, False), (air3d[0], True)):
        rules = Rules.build(system, None, 10, 0.1, Constant(np.zeros(system.state_dim)))
        assert rules.adversary is adversary
        lo, hi = np.asarray(system.domain.lo), np.asarray(system.domain.hi)
        x = np.array([0.5 * (lo + hi)])
        x[0, 0] = hi[0] + 0.01  # just beyond the box, the outcome still open
        track = Tracker(system, rules, 1)
        track.observe(x, 0)
        assert track.left.all() and not track.decided.any()
        assert bool(track.out.any()) is adversary
