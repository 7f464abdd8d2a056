"""The one pass for every problem sense, the papers' presets (``--verification``) and the
refusals around them (issue 18, issue 20)."""

from types import SimpleNamespace

import numpy as np
import pytest

from conftest import exact_vf
from reachbench import ValueFunction, make_system
from reachbench.cli import main
from reachbench.core.errors import UsageError
from reachbench.evaluation.certify.conformal import certified_epsilon, outlier_curve
from reachbench.evaluation.settings import EvaluationSettings
from reachbench.evaluation.certify.one_pass import one_pass_delta, one_pass_failure_bound
from reachbench.evaluation.certify.controller import verify_solver


def shifted(vf, by):
    return ValueFunction(vf.values + by, vf.times, vf.grid)


class _Ctx:
    """The slice of a run context that ``verify_solver`` uses."""

    def __init__(self, tmp_path, system, models, options=None):
        self.system, self.models, self.values = system, models, dict(models)
        self.request = SimpleNamespace(reference="grid", options=options or {}, progress=False)
        self.staging = tmp_path
        self.rows, self.notes = [], []
        self.rollout_fields = {}

    def add_metric(self, solver, metric, value, unit, **scope):
        self.rows.append((solver, metric, value))

    def note(self, text):
        self.notes.append(text)

    def metric(self, solver, metric):
        found = [v for s, m, v in self.rows if s == solver and m == metric]
        assert len(found) == 1, (solver, metric, len(found))
        return found[0]


ONE_PASS = EvaluationSettings(samples=1500, dt=0.01, epsilon=0.05, beta=1e-3, rounds=1,
                              record=0, delta_method="one-pass", outliers=0)


# -- one_pass_delta in the reach sense ---------------------------------------------------------
def test_reach_one_pass_takes_the_k_plus_first_smallest_failure_and_steps_below_it():
    values = np.array([-0.9, -0.5, -0.4, -0.3, -0.2, 0.3, 0.5])
    bad = np.array([False, True, True, False, True, True, False])
    res = one_pass_delta(values, bad, epsilon=0.5, beta=0.5, outliers=1, sense="reach")
    # failures claimed at 0: -0.5, -0.4, -0.2 (0.3 is not claimed); the second smallest is -0.4
    assert res.violators == 3 and res.delta == np.nextafter(-0.4, -np.inf)
    assert res.kept_violators == 1  # -0.5 stays claimed: one outlier
    assert res.safe_fraction == pytest.approx(2 / 7)
    assert "able to reach" in res.guarantee and "fails" in res.guarantee
    none = one_pass_delta(values, bad, epsilon=0.5, beta=0.5, outliers=3, sense="reach")
    assert none.delta == 0.0
    with pytest.raises(ValueError, match="sense"):
        one_pass_delta(values, bad, epsilon=0.5, beta=0.5, outliers=0, sense="sideways")


def test_reach_one_pass_is_the_avoid_rule_on_minus_v():
    rng = np.random.default_rng(0)
    v = rng.normal(size=4000)
    bad = rng.random(4000) < 0.05
    reach = one_pass_delta(v, bad, epsilon=0.02, beta=1e-3, sense="reach")
    avoid = one_pass_delta(-v, bad, epsilon=0.02, beta=1e-3, floor=-1e-300)
    assert reach.k == avoid.k and reach.kept_violators == avoid.kept_violators
    assert reach.safe_fraction == avoid.safe_fraction


# -- verify_solver's one pass, one test per sense ------------------------------------------------
def _one_pass_run(tmp_path, system, ref, approx, horizon, options=None, settings=ONE_PASS):
    ctx = _Ctx(tmp_path, system, {"grid": ref, "approx": approx}, options)
    summary = verify_solver(ctx, "approx", "reference", settings, horizon)
    assert summary["delta"]["method"] == "one-pass"  # no silent fall back to the rounds
    assert ctx.metric("approx", "delta_rounds") == 1
    assert "one-pass" in " ".join(ctx.notes) or "split conformal" in " ".join(ctx.notes)
    return ctx, summary


def test_one_pass_avoid_recovers_an_optimistic_value(tmp_path):
    system = make_system("integrator1d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
    ref = exact_vf(system)
    ctx, summary = _one_pass_run(tmp_path, system, ref, shifted(ref, 0.1), 1.0)
    assert ctx.metric("approx", "delta_violators") > 10
    assert 0.1 - 0.03 <= ctx.metric("approx", "delta_level") <= 0.1 + 0.01
    assert 0 < ctx.metric("approx", "recovered_safe_volume_pct") < 100


def test_one_pass_reach_brt_recovers_an_optimistic_value(tmp_path):
    system = make_system("integrator1d", {"mode": "reach"})
    ref = exact_vf(system)
    ctx, summary = _one_pass_run(tmp_path, system, ref, shifted(ref, -0.1), 1.0)
    assert ctx.metric("approx", "delta_violators") > 10  # failures to reach
    delta = ctx.metric("approx", "delta_level")
    assert -0.1 - 0.03 <= delta < -0.1 + 0.02
    assert 0 < ctx.metric("approx", "recovered_reach_volume_pct") < 100
    assert not any(m == "recovered_safe_volume_pct" for _, m, _ in ctx.rows)
    # nothing the truth cannot reach stays claimed at the recovered level
    claimed = shifted(ref, -0.1).at(1.0) <= delta
    assert not np.any(claimed & (ref.at(1.0) > 1e-9))


def test_one_pass_reach_brs_recovers_an_optimistic_value(tmp_path):
    system = make_system("integrator1d", {"mode": "reach"})
    ref = exact_vf(system, problem="brs")
    ctx, _ = _one_pass_run(tmp_path, system, ref, shifted(ref, -0.1), 1.0, {"problem": "brs"})
    assert -0.1 - 0.03 <= ctx.metric("approx", "delta_level") < -0.1 + 0.02


def test_one_pass_brat_counts_the_obstacle_as_a_failure(tmp_path):
    system = make_system("reachavoid1d")
    ref = exact_vf(system, times=(0.0, 1.0, 2.0), problem="brat")
    settings = EvaluationSettings(samples=1200, dt=0.01, epsilon=0.05, beta=1e-3, rounds=1,
                                  record=0, delta_method="one-pass", outliers=0)
    ctx, _ = _one_pass_run(tmp_path, system, ref, shifted(ref, -0.3), 2.0, settings=settings)
    assert ctx.metric("approx", "rollout_obstacle_hits") > 0
    delta = ctx.metric("approx", "delta_level")
    assert delta < -0.25
    claimed = shifted(ref, -0.3).at(2.0) <= delta
    assert not np.any(claimed & (ref.at(2.0) > 1e-9))


# -- the presets -----------------------------------------------------------------------------
def test_presets_set_the_papers_numbers():
    icra = EvaluationSettings.from_options({"verification": "icra2023"})
    assert (icra.epsilon, icra.beta, icra.rounds, icra.dt, icra.scenario_size) == \
        (1e-3, 1e-16, 5, 0.0025, 75_683)
    assert icra.sampling == "safe" and icra.volume_samples == 1_000_000
    l4dc = EvaluationSettings.from_options({"verification": "l4dc2024"})
    assert (l4dc.samples, l4dc.beta, l4dc.outliers) == (116_485, 1e-16, 0)
    assert l4dc.epsilon == pytest.approx(10 ** -3.5, rel=1e-3)
    assert one_pass_failure_bound(0, 116_485, l4dc.epsilon) <= 1e-16
    more = EvaluationSettings.from_options({"verification": "l4dc2024", "outliers": 36,
                                            "rollout_samples": 368_000})
    assert 2.5e-4 < more.epsilon < 4e-4  # the paper's N ~ 368 K, k = 36: about 10^-3.5


@pytest.mark.parametrize("options, flag", [
    ({"verification": "icra2023", "rollout_epsilon": 0.01}, "--rollout-epsilon"),
    ({"verification": "icra2023", "delta_method": "one-pass"}, "--delta-method"),
    ({"verification": "icra2023", "rollout_samples": 1000}, "--rollout-samples"),
    ({"verification": "icra2023", "outliers": 2}, "--outliers"),
    ({"verification": "l4dc2024", "rollout_epsilon": 1e-3}, "--rollout-epsilon"),
    ({"verification": "l4dc2024", "rollout_beta": 1e-6}, "--rollout-beta"),
    ({"verification": "l4dc2024", "rollout_sampling": "safe"}, "--rollout-sampling"),
    ({"verification": "l4dc2024", "rollout_dt": 0.01}, "--rollout-dt"),
    ({"verification": "l4dc2024", "outliers": -1}, "--outliers"),
    ({"outliers": 3}, "--outliers"),
    ({"verification": "sideways"}, "--verification"),
])
def test_a_contradicting_option_is_refused_in_one_line(options, flag):
    with pytest.raises(UsageError, match=flag) as err:
        EvaluationSettings.from_options(options)
    assert "\n" not in str(err.value)


def test_the_same_value_as_the_preset_is_accepted():
    s = EvaluationSettings.from_options({"verification": "icra2023", "rollout_beta": 1e-16,
                                         "delta_method": "rounds"})
    assert s.beta == 1e-16


def test_l4dc_preset_reports_the_certified_eps_the_assured_volume_and_the_curve(tmp_path):
    system = make_system("integrator1d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
    ref = exact_vf(system)
    settings = EvaluationSettings.from_options(
        {"verification": "l4dc2024", "rollout_samples": 3000, "volume_samples": 20_000,
         "rollout_record": 0})
    settings = EvaluationSettings(**{**settings.to_dict(), "curve_outliers": 12})
    ctx = _Ctx(tmp_path, system, {"grid": ref, "approx": shifted(ref, 0.1)})
    summary = verify_solver(ctx, "approx", "reference", settings, 1.0)
    assert ctx.metric("approx", "delta_samples") == 3000  # the rollout sample, not a second one
    assert ctx.metric("approx", "delta_outliers") == 0
    eps = ctx.metric("approx", "l4dc2024_certified_epsilon")
    assert eps == certified_epsilon(3000, 1e-16, 0)
    assured = ctx.metric("approx", "l4dc2024_assured_safe_volume_pct")
    learned = ctx.metric("approx", "l4dc2024_learned_safe_volume_pct")
    assert 0 < assured < learned < 100
    truth = 100 * float(np.mean(ref.at(1.0) > 0))  # the assured set lies inside the truth
    assert assured <= truth + 1.0
    curve = summary["delta"]["l4dc2024"]["curve"]
    assert [p["k"] for p in curve] == list(range(13))
    eps_k = [p["epsilon"] for p in curve]
    vol_k = [p["volume_pct"] for p in curve]
    assert eps_k == sorted(eps_k) and vol_k == sorted(vol_k)
    assert curve[0]["volume_pct"] == pytest.approx(assured)
    saved = np.load(tmp_path / "outlier_curves" / "approx-reference.npz")
    assert np.array_equal(saved["k"], np.arange(13))


def test_icra_preset_adds_the_volumes_and_the_mass_sampled_rate(tmp_path):
    system = make_system("integrator1d", {"mode": "avoid", "u_max": "0.5", "d_max": "1.0"})
    ref = exact_vf(system)
    # the preset's code path at a test's size (its numbers: test_presets_set_the_papers_numbers)
    settings = EvaluationSettings(verification="icra2023", epsilon=0.02, beta=1e-3, rounds=5,
                                  dt=0.01, record=0, volume_samples=20_000, mass_samples=2000)
    ctx = _Ctx(tmp_path, system, {"grid": ref, "approx": shifted(ref, 0.05)})
    summary = verify_solver(ctx, "approx", "reference", settings, 1.0)
    assert ctx.metric("approx", "rollout_marked_safe") == settings.scenario_size
    delta = ctx.metric("approx", "delta_level")
    assert 0.03 < delta <= 0.05 + 1e-9
    learned = ctx.metric("approx", "icra2023_learned_safe_volume_pct")
    recovered = ctx.metric("approx", "icra2023_recovered_safe_volume_pct")
    assert recovered < learned
    assert ctx.metric("approx", "icra2023_mass_samples") == 2000
    assert ctx.metric("approx", "icra2023_recovered_violation_rate_pct") <= \
        ctx.metric("approx", "icra2023_recovered_violation_ucb_pct") < 1.0
    assert summary["icra2023"]["volume_states"] == 20_000


def test_outlier_curve_points_are_each_a_valid_certificate():
    rng = np.random.default_rng(1)
    v = rng.uniform(-1, 1, 5000)
    bad = (v > 0) & (v < 0.2) & (rng.random(5000) < 0.3)
    curve = outlier_curve(v, bad, 1e-6, 5)
    for p in curve:
        assert one_pass_failure_bound(p.k, 5000, p.epsilon) <= 1e-6
        assert p.kept_violators <= p.k


# -- refusals of flags that would be ignored -------------------------------------------------
def test_filter_margin_without_a_nominal_controller_is_refused(tmp_path, capsys):
    argv = ["run", "integrator1d", "--solvers", "grid", "--grid", "21", "--filter-margin", "0.2",
            "--results", str(tmp_path / "results"), "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--filter-margin" in err[0] and "nominal" in err[0]
    assert not (tmp_path / "run").exists()


def test_l4dc_preset_end_to_end_writes_its_table_section_and_figure(tmp_path):
    out = tmp_path / "run"
    assert main(["run", "integrator1d", "--solvers", "grid", "--grid", "41", "--accuracy", "low",
                 "--verification", "l4dc2024", "--rollout-samples", "1500", "--volume-samples",
                 "4000", "--results", str(tmp_path / "results"), "--out", str(out)]) == 0
    metrics = (out / "metrics.csv").read_text()
    assert "l4dc2024_assured_reach_volume_pct" in metrics
    assert "l4dc2024_certified_epsilon" in metrics
    report = (out / "report.md").read_text()
    assert "Verification in the papers' terms" in report and "figures failed" not in report
    assert (out / "figures" / "eps_volume_grid-reference.png").is_file()
    assert (out / "outlier_curves" / "grid-reference.npz").is_file()


def test_a_preset_conflict_on_the_command_line_is_one_line_and_exit_2(tmp_path, capsys):
    argv = ["run", "integrator1d", "--solvers", "grid", "--grid", "21", "--verification",
            "icra2023", "--rollout-epsilon", "0.01", "--results", str(tmp_path / "results"),
            "--out", str(tmp_path / "run")]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--verification icra2023" in err[0]
    assert not (tmp_path / "run").exists()
