"""DeepReach run folders as a user hands them over (issue 18).

A synthetic run folder in the layout of DeepReach's ``public_release`` code (``orig_opt.pickle``
+ ``training/checkpoints``) is built per test: a small SIREN for ``Dubins3D`` in the diff form
whose output layer is zero, so that ``V = l(x)`` exactly and the boundary-condition check
passes. Each test breaks one thing. The two published run folders in ``../shared`` (when
present) are loaded as they are.
"""

import argparse
import math
import os
import pickle
import pickletools
from pathlib import Path

import numpy as np
import pytest
import torch

from reachbench.cli import main
from reachbench.core.errors import UsageError

SHARED = Path(__file__).resolve().parents[2] / ".." / "shared" / "models" / "deepreach-verification"

OPTIONS = {"dynamics_class": "Dubins3D", "goalR": 0.25, "velocity": 0.6, "omega_max": 1.1,
           "set_mode": "avoid", "angle_alpha_factor": 1.2, "diff_model": True, "model": "sine",
           "model_mode": "mlp", "num_hl": 1, "num_nl": 16, "tMin": 0.0, "tMax": 1.0,
           "minWith": "target", "numpoints": 1000, "seed": 0, "experiment_name": "tiny"}
#: Small and fast: the refusals must come before any of this is computed.
FAST = ["--grid", "15", "--times", "3", "--accuracy", "low", "--rollout-samples", "40",
        "--rollout-rounds", "0", "--reference-check", "off"]


def _state_dict(num_hl=1, width=16, state_dim=3, zero_output=True, seed=0):
    gen = torch.Generator().manual_seed(seed)
    sizes = [1 + state_dim] + [width] * (num_hl + 1) + [1]
    sd = {}
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:])):
        sd[f"net.net.{i}.0.weight"] = (torch.rand(n_out, n_in, generator=gen) - 0.5) / n_in
        sd[f"net.net.{i}.0.bias"] = torch.rand(n_out, generator=gen) - 0.5
    if zero_output:
        last = len(sizes) - 2
        sd[f"net.net.{last}.0.weight"].zero_()
        sd[f"net.net.{last}.0.bias"].zero_()
    return sd


def make_run(root: Path, options=None, state_dict=None, epochs=()) -> Path:
    """A DeepReach run folder: ``orig_opt.pickle``, ``model_final.pth``, epoch files."""
    checkpoints = root / "training" / "checkpoints"
    checkpoints.mkdir(parents=True)
    opts = dict(OPTIONS, **(options or {}))
    (root / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(**opts)))
    sd = _state_dict() if state_dict is None else state_dict
    torch.save(sd, checkpoints / "model_final.pth")
    for epoch in epochs:
        torch.save({"model": sd, "optimizer": {}, "epoch": epoch},
                   checkpoints / f"model_epoch_{epoch:04d}.pth")
    return root


def _refused(capsys, code, *needles):
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    return err


def _verify(run, out, *extra):
    return main(["verify", str(run), "--out", str(out), "--results", str(out.parent / "results"),
                 *FAST, *extra])


# -- the options pickle comes from the internet ----------------------------------------------
class _System:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


MARKER = Path(os.environ.get("TMPDIR", "/tmp")) / f"reachbench-pwned-{os.getpid()}"


class _Other:
    """A class of another module (this test module): no code of it may be imported."""


def _hostile(kind: str) -> bytes:
    if kind == "os.system":
        return pickle.dumps(_System())
    if kind == "other class":
        return pickle.dumps(_Other())
    if kind == "namespace holding a callable":
        return pickle.dumps(argparse.Namespace(**OPTIONS, hook=_System()))
    if kind == "a dict":
        return pickle.dumps(dict(OPTIONS))
    if kind == "truncated":
        return pickle.dumps(argparse.Namespace(**OPTIONS))[:-20]
    raise AssertionError(kind)


@pytest.mark.parametrize("kind,needle", [
    ("os.system", "refused to load the global"),
    ("other class", "refused to load the global"),
    ("namespace holding a callable", "refused to load the global"),
    ("a dict", "not the argparse.Namespace"),
    ("truncated", "not a readable options pickle"),
])
def test_hostile_options_pickles_run_no_code(tmp_path, capsys, kind, needle):
    MARKER.unlink(missing_ok=True)
    run = make_run(tmp_path / "run")
    data = _hostile(kind)
    (run / "orig_opt.pickle").write_bytes(data)
    if kind in ("os.system", "namespace holding a callable"):  # the file does name os.system
        globals_named = [arg for op, arg, _ in pickletools.genops(data)
                         if op.name in ("GLOBAL", "STACK_GLOBAL", "SHORT_BINUNICODE")]
        assert any("system" in str(a) for a in globals_named)
    err = _refused(capsys, _verify(run, tmp_path / "out"), needle)
    if "global" in needle:
        assert "posix.system" in err or "os.system" in err or "_Other" in err, err
    assert not MARKER.exists(), "the pickle's code ran"
    assert not (tmp_path / "out").exists()


# -- bad input: one line, exit 2, nothing written, before any solve ---------------------------
def test_a_folder_without_options_is_refused(tmp_path, capsys):
    run = make_run(tmp_path / "run")
    (run / "orig_opt.pickle").unlink()
    _refused(capsys, _verify(run, tmp_path / "out"), "no orig_opt.pickle")
    assert not (tmp_path / "out").exists()


def test_an_unknown_dynamics_class_names_it_and_the_way_to_give_a_system(tmp_path, capsys):
    run = make_run(tmp_path / "run", {"dynamics_class": "RocketLanding"})
    _refused(capsys, _verify(run, tmp_path / "out"), "'RocketLanding'", "my_system.py:MySystem")


def test_a_state_dict_of_the_wrong_shape_is_refused(tmp_path, capsys):
    run = make_run(tmp_path / "run", state_dict=_state_dict(width=8))
    _refused(capsys, _verify(run, tmp_path / "out"), "num_nl=16", "not this run's model")
    run = make_run(tmp_path / "run2", state_dict=_state_dict(state_dim=9))
    _refused(capsys, _verify(run, tmp_path / "out"))
    assert not (tmp_path / "out").exists()


def test_an_epoch_that_does_not_exist_lists_those_that_do(tmp_path, capsys):
    run = make_run(tmp_path / "run", epochs=(1000, 2000))
    _refused(capsys, _verify(run, tmp_path / "out", "--checkpoint-epoch", "1500"),
             "no epoch 1500", "epochs saved: 1000, 2000")
    assert not (tmp_path / "out").exists()


def test_a_flag_or_set_that_contradicts_the_folder_names_both_values(tmp_path, capsys):
    run = make_run(tmp_path / "run")
    common = ["--out", str(tmp_path / "out"), "--results", str(tmp_path / "r"), *FAST]
    code = main(["run", "dubins3d", "--solvers", "neural", "--checkpoint", str(run),
                 "--set", "velocity=0.8", *common])
    _refused(capsys, code, "0.8", "0.6")
    card = tmp_path / "card.toml"
    assert main(["card", str(run), "--out", str(card)]) == 0
    card.write_text(card.read_text().replace("3.7699111843077517", "3.141592653589793"))
    code = main(["run", "dubins3d", "--solvers", "neural", "--checkpoint", str(run),
                 "--card", str(card), *common])
    _refused(capsys, code, "is a DeepReach run folder, which describes its model itself",
             "drop --card")
    code = main(["run", "air3d", "--solvers", "neural", "--checkpoint", str(run), *common])
    _refused(capsys, code, "Dubins3D")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("extent", ["1.05", "0.5", "2"])
def test_a_set_that_changes_the_trained_domain_is_refused(tmp_path, capsys, extent):
    # issue 26: extent=1.05 was scored on a box the network never saw, exit 0
    run = make_run(tmp_path / "run")
    _refused(capsys, _verify(run, tmp_path / "out", "--set", f"extent={extent}"),
             f"--set extent={extent}:", "trained on x in [-1, 1], y in [-1, 1]",
             "outside what it learnt", "drop --set extent")
    code = main(["run", "dubins3d", "--solvers", "neural", "--checkpoint", str(run), "--set",
                 f"extent={extent}", "--out", str(tmp_path / "out"), "--results",
                 str(tmp_path / "r"), *FAST])
    _refused(capsys, code, f"--set extent={extent}:", "drop --set extent")
    assert not (tmp_path / "out").exists()


def test_a_set_of_the_trained_extent_is_no_contradiction(tmp_path):
    from neural.io.deepreach.folder import load_run_folder
    from reachbench.core.systems import make_system

    run = make_run(tmp_path / "run")
    system = make_system("dubins3d", {"extent": 1.0, "horizon": 0.5})
    assert load_run_folder(run, system=system).model.system is system


def test_a_wrong_normalisation_stops_the_run_at_the_boundary_check(tmp_path, capsys):
    # the vanilla form on a network trained as a diff model: V(x, 0) is a constant
    run = make_run(tmp_path / "run", {"diff_model": False})
    _refused(capsys, _verify(run, tmp_path / "out"), "boundary")
    assert not (tmp_path / "out").exists()


# -- what loads, loads as the folder says -----------------------------------------------------
def test_the_folder_decides_system_form_and_normalisation(tmp_path):
    from neural.io.deepreach.folder import load_run_folder

    run = make_run(tmp_path / "run", {"set_mode": "reach", "velocity": 0.5}, epochs=(100,))
    loaded = load_run_folder(run)
    assert loaded.system_name == "dubins3d" and loaded.overrides["velocity"] == 0.5
    assert loaded.model.spec.form == "diff" and loaded.model.spec.width == 16
    x = torch.tensor([[0.3, -0.2, 2.0], [0.0, 0.9, -3.0]], dtype=torch.float32)
    v = loaded.model(x, torch.tensor([0.0, 0.7])).detach().numpy().ravel()
    l = np.hypot(x[:, 0].numpy(), x[:, 1].numpy()) - 0.25
    np.testing.assert_allclose(v, l, atol=1e-6)  # zero output layer: V = l(x) for a diff model
    again = load_run_folder(run / "training" / "checkpoints" / "model_final.pth")
    assert again.system_name == "dubins3d"
    assert load_run_folder(run, epoch=100).model.spec.width == 16


def test_per_layer_activations_are_read_from_the_options(tmp_path):
    from neural.io.deepreach.folder import load_run_folder

    run = make_run(tmp_path / "run", {"num_hl": 2, "model": "relu,sine,relu"},
                   state_dict=_state_dict(num_hl=2))
    model = load_run_folder(run).model
    names = [type(a).__name__ for a in model.net.acts]
    assert names == ["ReLU", "Sine", "ReLU"], names
    with pytest.raises(UsageError, match="does not fit"):
        load_run_folder(make_run(tmp_path / "run2", {"model": "relu,sine,relu"}))


def test_a_synthetic_run_folder_verifies_end_to_end(tmp_path, capsys):
    import pandas as pd

    run = make_run(tmp_path / "run")
    code = _verify(run, tmp_path / "out")
    assert code == 0, capsys.readouterr().err
    metrics = pd.read_csv(tmp_path / "out" / "metrics.csv")
    mse = metrics[(metrics.solver == "neural") & (metrics.metric == "mse")].value
    assert len(mse) == 2 and all(math.isfinite(v) and v > 0 for v in mse)  # V = l is no BRT
    violations = metrics[metrics.metric == "rollout_violations"].set_index("solver").value
    assert violations["grid"] == 0 and violations["neural"] > 0  # the verdict tells them apart
    report = (tmp_path / "out" / "report.md").read_text()
    assert "Dubins3D" in report and "numpoints" in report  # the folder's training options


# -- the published run folders, where ../shared holds them ----------------------------------
@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/models/deepreach-verification absent")
@pytest.mark.parametrize("name,system,dim", [("dubins3dexpertavoidtube", "dubins3d", 3),
                                             ("multivehiclecollisionavoidtube", "multivehicle9d", 9)])
def test_the_published_run_folders_load_and_meet_their_boundary_condition(name, system, dim):
    from neural.boundary_check import GROSS, boundary_check
    from neural.io.deepreach.folder import load_run_folder

    loaded = load_run_folder(SHARED / name)
    assert loaded.system_name == system and loaded.model.system.state_dim == dim
    assert (loaded.model.spec.depth, loaded.model.spec.width) == (4, 512)
    check = boundary_check(loaded.model)
    assert check.max < GROSS * check.span and check.rms < 0.02 * check.span, check


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/models/deepreach-verification absent")
def test_the_published_model_refuses_a_domain_it_was_not_trained_on(tmp_path, capsys):
    _refused(capsys, _verify(SHARED / "dubins3dexpertavoidtube", tmp_path / "out", "--set",
                             "extent=1.05"),
             "--set extent=1.05:", "x in [-1, 1]", "drop --set extent")
    assert not (tmp_path / "out").exists()
