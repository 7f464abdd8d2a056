"""The user's own DeepReach dynamics class, adapted as it is (issue 24, ``--dynamics``).

A DeepReach-style checkout is written per test (``deepreach_checkout.py``: our own code to
DeepReach's public interface, a class ``MyDubins3D`` reachbench does not ship). The run
folders are tiny random networks in the diff form, so that the boundary condition holds;
the published dubins3d folder (when ``../shared`` holds it) is verified once as the
built-in ``Dubins3D`` and once through ``MyDubins3D``, and the two runs must agree.
"""

import argparse
import json
import math
import os
import pickle
import shutil
import sys
import types
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from deepreach_checkout import OPTIONS, state_dict, write_checkout, write_run
from reachbench.cli import main

ROOT = Path(__file__).resolve().parents[2]
SHARED = Path(os.environ.get("REACHBENCH_SHARED_MODELS", ROOT / ".." / "shared" / "models"
                             / "deepreach-verification"))
SMALL = state_dict(output_scale=0.01)  # V = l + 25 out stays close to l: the check passes
FAST = ["--grid", "11", "--times", "2", "--accuracy", "low", "--rollout-samples", "10",
        "--rollout-rounds", "0", "--reference-check", "off", "--rollout-dt", "0.05"]

EXTRA = '''

class NoWrap(MyDubins3D):
    def equivalent_wrapped_state(self, state):
        return torch.clone(state)


class WrapsTwo(MyDubins3D):
    def state_test_range(self):
        return [[-2, 2], [-1, 1], [-math.pi, math.pi]]

    def equivalent_wrapped_state(self, state):
        wrapped = torch.clone(state)
        wrapped[..., 0] = (wrapped[..., 0] + 2) % 4 - 2
        wrapped[..., 2] = (wrapped[..., 2] + math.pi) % (2 * math.pi) - math.pi
        return wrapped


class ExtraChannel(MyDubins3D):
    """One more input channel than the state (a published class appends one too)."""

    def __init__(self, goalR, velocity, omega_max, angle_alpha_factor, set_mode, freeze_model,
                 diff_model=False):
        super().__init__(goalR, velocity, omega_max, angle_alpha_factor, set_mode,
                         freeze_model, diff_model)
        self.input_dim = 5

    def coord_to_input(self, coord):
        base = super().coord_to_input(coord)
        return torch.cat([base, 0.5 * torch.ones_like(base[..., :1])], -1)

    def input_to_coord(self, input):
        return super().input_to_coord(input[..., :4])


class WrongHamiltonian(MyDubins3D):
    def hamiltonian(self, state, dvds):
        drift = self.velocity * (torch.cos(state[..., 2]) * dvds[..., 0]
                                 + torch.sin(state[..., 2]) * dvds[..., 1])
        return drift + 0.5 * self.omega_max * torch.abs(dvds[..., 2])  # half the turn rate


class WrongBounds(MyDubins3D):
    def dissipation_bounds(self, state):
        return torch.full_like(state, 0.1)


class BadInit(MyDubins3D):
    def __init__(self, **kwargs):
        raise RuntimeError("needs a GPU")


class BadDsdt(MyDubins3D):
    def dsdt(self, state, control, disturbance):
        return state.cuda()


class BadInput(MyDubins3D):
    def coord_to_input(self, coord):
        raise ValueError("no such channel")
'''


@pytest.fixture
def checkout(tmp_path):
    return write_checkout(tmp_path / "deepreach", EXTRA)


def _run(tmp_path, name="run", sd=None, **options):
    return write_run(tmp_path / name, options, SMALL if sd is None else sd)


def _refused(capsys, code, *needles):
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)


def _adapted(checkout, tmp_path, cls="MyDubins3D"):
    from neural.io.deepreach.adapter_model import read_user_run

    return read_user_run(_run(tmp_path, f"run-{cls}", dynamics_class=cls), str(checkout))


# -- the import ---------------------------------------------------------------------------------
def test_the_checkout_s_utils_is_importable_during_the_import_only(checkout, monkeypatch):
    from neural.io.deepreach.user_module import import_dynamics

    other = types.ModuleType("utils")
    monkeypatch.setitem(sys.modules, "utils", other)
    path_before = list(sys.path)
    user = import_dynamics(checkout)
    assert Path(user.module.LOADED_UTILS.__file__) == checkout / "utils" / "diff_operators.py"
    assert sys.modules["utils"] is other and "utils.diff_operators" not in sys.modules
    assert sys.path == path_before
    assert import_dynamics(checkout / "dynamics" / "dynamics.py").module is user.module


def test_periodic_axes_are_found_by_probing_the_wrap(checkout, tmp_path):
    assert _adapted(checkout, tmp_path).system.periodic_axes == (2,)
    assert _adapted(checkout, tmp_path, "NoWrap").system.periodic_axes == ()
    wraps_two = _adapted(checkout, tmp_path, "WrapsTwo").system
    assert wraps_two.periodic_axes == (0, 2) and wraps_two.domain.lo[0] == -2


def test_the_adapted_system_calls_the_class_and_fills_in_what_it_lacks(checkout, tmp_path):
    s = _adapted(checkout, tmp_path).system
    assert (s.name, s.mode, s.control_box.hi, s.disturbance_box.dim) == ("MyDubins3D", "avoid",
                                                                          (1.1,), 0)
    x = (np.array([0.3, -0.5]), np.array([0.1, 0.2]), np.array([0.5, -2.0]))
    p = (np.array([1.0, -2.0]), np.array([0.5, 0.5]), np.array([-0.3, 0.7]))
    np.testing.assert_allclose(s.target(x, np), np.hypot(x[0], x[1]) - 0.25)
    h = 0.6 * (np.cos(x[2]) * p[0] + np.sin(x[2]) * p[1]) + 1.1 * np.abs(p[2])
    np.testing.assert_allclose(s.hamiltonian(x, p, np), h)  # H = p . dsdt(x, u*): NotImplemented
    a = s.dissipation_bounds(x, np)
    np.testing.assert_allclose(a[0], 1.5 * 0.6 * np.abs(np.cos(x[2])))  # 1.5 x |dsdt| at u*
    np.testing.assert_allclose(a[2], 1.5 * 1.1)
    grid = (np.zeros((3, 1, 1)), np.zeros((1, 4, 1)), np.zeros((1, 1, 5)))  # broadcast grids
    assert s.target(grid, np).shape == (3, 4, 5)
    from neural.io.deepreach.adapter_model import read_user_run

    reach = read_user_run(_run(tmp_path, "reach", set_mode="reach"), str(checkout)).system
    assert reach.mode == "reach" and reach.parameters() != s.parameters()
    np.testing.assert_allclose(reach.optimal_control(x, p, np)[0], -1.1 * np.sign(p[2]))
    np.testing.assert_allclose(reach.hamiltonian(x, p, np), h - 2 * 1.1 * np.abs(p[2]))


def test_extra_input_channels_and_the_diff_model_need_no_flag(checkout, tmp_path):
    from neural.inference import NeuralValue
    from neural.io.deepreach.adapter_model import build_class_model, read_user_run

    sd = state_dict(n_in=5, output_scale=0.01)
    run = read_user_run(_run(tmp_path, sd=sd, dynamics_class="ExtraChannel"), str(checkout))
    model = build_class_model(run)
    x = np.array([[0.3, -0.2, 2.0], [0.0, 0.9, 3.5]])
    v = NeuralValue(model, project=False).value(x, 0.7)
    # by hand: input (t, x, y, wrap(theta) / (1.2 pi), 0.5), V = 25 out + l (diff_model)
    theta = (x[:, 2] + math.pi) % (2 * math.pi) - math.pi
    inp = np.column_stack([np.full(2, 0.7), x[:, 0], x[:, 1], theta / (1.2 * math.pi),
                           np.full(2, 0.5)])
    z = torch.tensor(inp, dtype=torch.float32)
    for i in range(2):
        z = torch.sin(30 * (z @ sd[f"net.net.{i}.0.weight"].T + sd[f"net.net.{i}.0.bias"]))
    out = (z @ sd["net.net.2.0.weight"].T + sd["net.net.2.0.bias"]).squeeze(-1).double().numpy()
    np.testing.assert_allclose(v, 25 * out + np.hypot(x[:, 0], x[:, 1]) - 0.25, atol=1e-5)
    assert model.spec.gradients == "io_to_dv" and model.spec.input_dim == 5


def test_the_cache_key_holds_the_source_of_the_user_s_module(checkout, tmp_path):
    from reachbench.core.hashing import digest

    before = _adapted(checkout, tmp_path).system.parameters()
    with open(checkout / "dynamics" / "dynamics.py", "a") as fh:
        fh.write("\n# an edit\n")
    after = _adapted(checkout, tmp_path / "again").system.parameters()
    assert before["source"] != after["source"] and digest(before) != digest(after)


# -- end to end ---------------------------------------------------------------------------------
def test_verify_with_dynamics_runs_end_to_end(checkout, tmp_path, capsys):
    run = _run(tmp_path)
    out = tmp_path / "out"
    code = main(["verify", str(run), "--dynamics", str(checkout), "--out", str(out),
                 "--results", str(tmp_path / "results"), *FAST])
    assert code == 0, capsys.readouterr().err
    metrics = pd.read_csv(out / "metrics.csv")
    mse = metrics[(metrics.solver == "neural") & (metrics.metric == "mse")].value
    assert len(mse) == 2 and all(math.isfinite(v) for v in mse)
    assert set(metrics[metrics.metric == "rollout_marked_safe"].solver) == {"grid", "neural"}
    described = json.loads((out / "neural" / "model.json").read_text())
    assert described["dynamics_class"] == "MyDubins3D" and described["gradients"] == "io_to_dv"
    manifest = (out / "manifest.json").read_text()
    assert "estimated: 1.5 x the largest |dsdt|" in manifest and "NotImplementedError" in manifest


def test_the_api_reads_dynamics_like_its_flag(checkout, tmp_path):
    import reachbench

    result = reachbench.verify(str(_run(tmp_path)), dynamics=str(checkout), solvers="neural",
                               out=tmp_path / "api", results=tmp_path / "results",
                               reference="none", grid=11, times=2, rollout_samples=0)
    assert (result.folder / "neural" / "model.json").is_file()
    assert any("MyDubins3D" in note and "io_to_dv" in note for note in result.notes)


# -- bad input: one line, exit 2, nothing written, before any solve ----------------------------
@pytest.mark.parametrize("change,needles", [
    ({"dynamics_class": "Nope"}, ["defines no class 'Nope'", "MyDubins3D"]),
    ({"dynamics_class": "BadInit"}, ["building BadInit", "needs a GPU"]),
    ({"dynamics_class": "BadDsdt"}, ["BadDsdt.dsdt raised", "first call"]),
    ({"dynamics_class": "BadInput"}, ["coord_to_input", "no such channel"]),
    ({"goalR": None}, ["MyDubins3D(goalR=...)", "'goalR'", "lacks"]),
])
def test_a_class_that_cannot_be_used_is_refused_in_one_line(checkout, tmp_path, capsys, change,
                                                            needles):
    opts = dict(OPTIONS, **change)
    opts = {k: v for k, v in opts.items() if v is not None}
    run = tmp_path / "run"
    write_run(run, sd=SMALL)
    (run / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(**opts)))
    code = main(["verify", str(run), "--dynamics", str(checkout), "--out", str(tmp_path / "o"),
                 "--results", str(tmp_path / "r"), *FAST])
    _refused(capsys, code, *needles)
    assert not (tmp_path / "o").exists()


def test_a_module_that_raises_on_import_or_a_missing_checkout_is_refused(tmp_path, capsys):
    broken = write_checkout(tmp_path / "broken", "\nraise RuntimeError('half-edited file')\n")
    run = _run(tmp_path)
    args = ["--out", str(tmp_path / "o"), "--results", str(tmp_path / "r"), *FAST]
    _refused(capsys, main(["verify", str(run), "--dynamics", str(broken), *args]),
             "importing", "half-edited file")
    _refused(capsys, main(["verify", str(run), "--dynamics", str(tmp_path / "nowhere"), *args]),
             "--dynamics", "no such checkout")
    _refused(capsys, main(["run", "air3d", "--dynamics", str(broken), *args]),
             "--dynamics", "--checkpoint RUN_DIR")
    assert not (tmp_path / "o").exists()


# -- check-system ---------------------------------------------------------------------------------
def test_check_system_passes_the_class_and_catches_a_wrong_hamiltonian_and_bounds(
        checkout, tmp_path, capsys):
    good = _run(tmp_path, "good")
    assert main(["check-system", str(good), "--dynamics", str(checkout)]) == 0
    assert "10 of 10 checks passed" in capsys.readouterr().out
    wrong_h = _run(tmp_path, "wrong-h", dynamics_class="WrongHamiltonian")
    assert main(["check-system", str(wrong_h), "--dynamics", str(checkout)]) == 1
    out = capsys.readouterr().out
    assert "FAIL class-hamiltonian: WrongHamiltonian.hamiltonian != dvds . dsdt" in out, out
    assert "the network's gradients" in out
    wrong_b = _run(tmp_path, "wrong-b", dynamics_class="WrongBounds")
    assert main(["check-system", str(wrong_b), "--dynamics", str(checkout)]) == 1
    out = capsys.readouterr().out
    assert "FAIL class-dissipation: dissipation bound of axis 0" in out, out
    assert "FAIL dissipation:" in out  # the contract's check (|dH/dp|) agrees


# -- the published dubins3d folder, read through MyDubins3D ------------------------------------
@pytest.mark.skipif(not (SHARED / "dubins3dexpertavoidtube").is_dir(),
                    reason="../shared/models/deepreach-verification absent")
def test_the_published_dubins3d_through_my_class_gives_the_built_in_run(checkout, tmp_path,
                                                                        capsys):
    from neural.io.deepreach.safe_pickle import load_namespace

    folder = tmp_path / "ufold"
    shutil.copytree(SHARED / "dubins3dexpertavoidtube", folder)
    for p in (folder, *folder.rglob("*")):
        p.chmod(0o755 if p.is_dir() else 0o644)
    opts = load_namespace(folder / "orig_opt.pickle", "test")
    opts["dynamics_class"] = "MyDubins3D"
    (folder / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(**opts)))
    common = ["--results", str(tmp_path / "r"), *FAST, "--rollout-samples", "20"]
    assert main(["verify", str(SHARED / "dubins3dexpertavoidtube"), "--out",
                 str(tmp_path / "builtin"), *common]) == 0
    # the same Lax-Friedrichs bounds as the built-in (its |dsdt| at u*): the same grid solve
    assert main(["verify", str(folder), "--dynamics", str(checkout), "--set",
                 "dissipation_factor=1", "--out", str(tmp_path / "mine"), *common]) == 0, \
        capsys.readouterr().err
    a, b = (pd.read_csv(tmp_path / r / "metrics.csv").set_index(["solver", "metric", "tau"])
            for r in ("builtin", "mine"))
    # the grid solves are the same computation (float64, the same bounds): 1e-9; the
    # network's V is float32 with the value head written two ways (25 out and out 0.5 / 0.02):
    # 1e-7 of V, which is 1e-5 of the errors V - V_grid the scores are made of
    counts = ["rollout_marked_safe", "rollout_violations", "rollout_unverified",
              "volume_error_pct", "brt_volume_pct", "iou", "false_safe_pct"]
    errors = ["mse", "mae", "max_error", "band_mse"]
    checked = 0
    for key, row in a.iterrows():
        if key[1] in counts:
            assert b.loc[key, "value"] == pytest.approx(row.value, rel=1e-9, abs=1e-12), key
        elif key[1] in errors:
            assert b.loc[key, "value"] == pytest.approx(row.value, rel=1e-5), key
        checked += key[1] in counts + errors
    assert checked >= 20
