"""Model cards (issue 24): one TOML file instead of the ``--deepreach-*`` flags.

A card is read and checked before torch or any solve; the model it describes is the
model the run-folder and ``.pth`` routes build (bit for bit where it states the same
constants); its channels, per-axis normalisation and diff form agree with a hand
computation in numpy; and the card ``reachbench card RUN_DIR`` prints, given back with
``--card``, scores what ``reachbench verify RUN_DIR`` scores.
"""

import dataclasses
import math
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from reachbench.cli import main
from reachbench.core.card import ModelCard, card_from_dict, read_card, to_toml
from reachbench.core.errors import UsageError
from reachbench.core.systems import make_system

from deepreach_checkout import sine_by_hand
from test_run_folders import FAST, SHARED, _state_dict, make_run

ROOT = Path(__file__).resolve().parents[2]
CARD = """system = "dubins3d"
weights = "w.pth"

[parameters]
goal_r = 0.25

[network]
depth = 2
width = 16
activation = "sine"
input = ["t", "x", "y", "sin(theta)", "cos(theta)", "0"]

[normalisation]
state_mean = [0.1, -0.2, 0.3]
state_var = [0.9, 1.1, 3.0]
value_mean = 0.25
value_var = 0.5
value_normto = 0.02
form = "diff"
tmin = 0.0
tmax = 1.0
"""


def _card(tmp_path, text=CARD, name="card.toml"):
    path = tmp_path / name
    path.write_text(text)
    return path


# -- bad cards: one line naming the key, before anything else ---------------------------------
@pytest.mark.parametrize("edit,needles", [
    (("form = ", "froms = "), ["unknown key 'normalisation.froms'", "did you mean 'form'"]),
    (("tmax = 1.0", "diff_model = true\ntmax = 1.0"), ['a card spells it form = "diff"']),
    (("width = 16\n", ""), ["missing required key 'network.width'"]),
    (("state_var = [0.9, 1.1, 3.0]\n", ""), ["missing required key 'normalisation.state_var'"]),
    (("depth = 2", "depth = 2.5"), ["network.depth = 2.5 is not a positive integer"]),
    (("form = \"diff\"", "form = \"odd\""), ["normalisation.form = 'odd'", "vanilla, diff, exact"]),
    (("state_mean", "angle_alpha = 1.2\nstate_mean"), ["give one of them"]),
    (("\"0\"]", "\"tan(theta)\"]"), ["input channel 'tan(theta)'", "sin(AXIS)"]),
    (("[0.1, -0.2, 0.3]", "[0.1, -0.2]"), ["state_mean has 2 entries", "3 axes"]),
    (("weights = \"w.pth\"", "weights = \"none.pth\""), ["weights = 'none.pth': no such file"]),
    (("system = \"dubins3d\"", "system = \"dubins4d\""), ["unknown system 'dubins4d'"]),
    (("[parameters]", "[parameters]\nvelocity = -1"), ["velocity"]),
    (("tmin = 0.0", "tmin = [0.0"), ["not valid TOML"]),
])
def test_a_bad_card_is_refused_in_one_line_before_any_solve(tmp_path, capsys, edit, needles):
    torch.save(_state_dict(width=16, state_dim=5), tmp_path / "w.pth")
    card = _card(tmp_path, CARD.replace(*edit))
    code = main(["verify", "--card", str(card), "--out", str(tmp_path / "out"), "--results",
                 str(tmp_path / "results"), *FAST])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not (tmp_path / "out").exists() and not (tmp_path / "results" / "cache").exists()


@pytest.mark.parametrize("flag,key", [("--deepreach-angle-alpha", "normalisation.angle_alpha"),
                                      ("--deepreach-value-scale", "value_normto"),
                                      ("--deepreach-value-offset", "normalisation.value_mean"),
                                      ("--deepreach-tmin", "normalisation.tmin"),
                                      ("--deepreach-tmax", "normalisation.tmax"),
                                      ("--deepreach-form", "normalisation.form")])
def test_the_removed_flags_name_the_card_key(tmp_path, capsys, flag, key):
    code = main(["run", "air3d", "--solvers", "neural", flag, "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1 and f"{flag} is gone" in err and key in err
    import reachbench

    with pytest.raises(UsageError, match=f"^{flag} is gone: .*{key}"):
        reachbench.verify(str(tmp_path / "m.pth"), "air3d", **{flag[2:].replace("-", "_"): 1})
    assert not (tmp_path / "o").exists()


def test_reading_a_card_and_the_help_import_no_torch(tmp_path):
    card = _card(tmp_path)
    (tmp_path / "w.pth").write_bytes(b"")
    code = ("import sys; from reachbench.core.card import read_card; "
            f"read_card({str(card)!r}); from reachbench.cli import build_parser; build_parser(); "
            "print('torch' in sys.modules, 'numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         cwd=ROOT, check=True).stdout
    assert out.split() == ["False", "False"]


def test_a_card_goes_to_toml_and_back(tmp_path):
    (tmp_path / "w.pth").write_bytes(b"")
    card = read_card(_card(tmp_path))
    again = card_from_dict(tomllib.loads(to_toml(card.to_dict(), header="a\nb")), base=tmp_path)
    assert dataclasses.replace(again, source=card.source) == card



def test_a_card_is_read_once_and_again_only_after_an_edit(tmp_path, monkeypatch):
    """The request, the model's loading and the manifest each ask for the card."""
    (tmp_path / "w.pth").write_bytes(b"")
    path = _card(tmp_path)
    reads = []
    real = Path.read_text
    monkeypatch.setattr(Path, "read_text", lambda self, *a, **k: reads.append(self) or real(self, *a, **k))
    first = read_card(path)
    assert read_card(path) is first and len(reads) == 1
    path.write_text(CARD + "\n# edited\n")
    assert read_card(path) is not first and len(reads) == 2


# -- the model a card describes ----------------------------------------------------------------
def _by_hand(state, x, t, mean, var, scale, goal_r):
    """The card's network in numpy (float64): its channels, SIREN layers and diff form."""
    theta = (x[:, 2] + math.pi) % (2 * math.pi) - math.pi
    z = (np.stack([x[:, 0], x[:, 1], theta], 1) - mean) / var
    h = np.stack([t, z[:, 0], z[:, 1], np.sin(x[:, 2]), np.cos(x[:, 2]), 0 * t], 1)
    return sine_by_hand(state, h) * scale + np.hypot(x[:, 0], x[:, 1]) - goal_r


def test_channels_per_axis_normalisation_and_the_diff_form_match_a_hand_computation(tmp_path):
    from neural.io.card import model_from_card

    state = _state_dict(width=16, state_dim=5, zero_output=False, seed=3)
    torch.save(state, tmp_path / "w.pth")
    card = read_card(_card(tmp_path))
    system = make_system("dubins3d")
    model = model_from_card(card, system)
    gen = np.random.default_rng(0)
    x = gen.uniform(-1, 1, (64, 3)) * [1, 1, 6]  # headings beyond [-pi, pi): wrapped
    t = gen.uniform(0, 1, 64)
    with torch.no_grad():
        got = model(torch.tensor(x, dtype=torch.float32), torch.tensor(t, dtype=torch.float32))
    want = _by_hand(state, x, t, np.array(card.state_mean), np.array(card.state_var), 25.0, 0.25)
    assert np.abs(want).max() > 0.1  # the output layer is not zero: the network counts
    np.testing.assert_allclose(got.numpy(), want, rtol=0, atol=2e-5)
    with pytest.raises(UsageError, match="takes .6,. inputs but dubins3d needs 4"):
        model_from_card(dataclasses.replace(card, channels=None), system)


def test_a_card_of_the_built_in_normalisations_builds_todays_models_bit_for_bit(tmp_path):
    import neural
    from neural.io.card import AIR3D_CARD, model_from_card
    from neural.io.deepreach.folder import load_run_folder
    from neural.io.deepreach.weights import load_layers, _layers
    from neural.network.forms import ModelSpec, ValueModel

    x = torch.rand(256, 3) * 2 - 1
    x[:, 2] *= 4
    t = torch.rand(256)
    # the .pth route's Air3D constants, as the --deepreach-* defaults built them
    state = _state_dict(num_hl=2, width=16, zero_output=False)
    torch.save(state, tmp_path / "air3d.pth")
    air3d = make_system("air3d")
    spec = ModelSpec(width=16, depth=3, omega0=30.0, periodic_encoding="scale", time_scale=1.0,
                     activation="sine", form="vanilla", value_scale=25.0, value_offset=0.25,
                     angle_alpha=1.2)
    today = load_layers(ValueModel(air3d, "brt", spec), _layers(state, "air3d.pth"))
    card = dataclasses.replace(AIR3D_CARD, depth=3, width=16, channels=("t", "x1", "x2", "x3"))
    with torch.no_grad():
        assert torch.equal(model_from_card(card, air3d, weights=tmp_path / "air3d.pth")(x, t),
                           today(x, t))
        assert torch.equal(neural.load_deepreach(tmp_path / "air3d.pth", air3d)(x, t), today(x, t))
    # a Dubins3D run folder, and the card `reachbench card` prints of it
    run = make_run(tmp_path / "run", state_dict=_state_dict(zero_output=False, seed=5))
    assert main(["card", str(run), "--out", str(tmp_path / "cards" / "dubins.toml")]) == 0
    card = read_card(tmp_path / "cards" / "dubins.toml")
    assert card.weights == (run / "training" / "checkpoints" / "model_final.pth").resolve()
    with torch.no_grad():
        assert torch.equal(model_from_card(card, make_system("dubins3d"))(x, t),
                           load_run_folder(run).model(x, t))


def test_the_card_command_prints_and_refuses_to_overwrite(tmp_path, capsys):
    run = make_run(tmp_path / "run")
    assert main(["card", str(run)]) == 0
    printed = tomllib.loads(capsys.readouterr().out)
    assert printed["system"] == "dubins3d" and printed["network"]["depth"] == 2
    assert Path(printed["weights"]).is_absolute() and printed["normalisation"]["form"] == "diff"
    assert printed["normalisation"]["state_var"][2] == pytest.approx(1.2 * math.pi)
    out = tmp_path / "card.toml"
    out.write_text("mine")
    assert main(["card", str(run), "--out", str(out)]) == 2
    assert "exists; pass --overwrite" in capsys.readouterr().err and out.read_text() == "mine"
    assert main(["card", str(run), "--out", str(out), "--overwrite"]) == 0
    assert tomllib.loads(out.read_text())["weights"] == \
        "run/training/checkpoints/model_final.pth"
    assert main(["card", str(tmp_path)]) == 2
    assert "not a DeepReach run folder" in capsys.readouterr().err


# -- end to end: the card of a folder scores what the folder scores -----------------------------
def _scores(folder: Path) -> pd.DataFrame:
    frame = pd.read_csv(folder / "metrics.csv")
    keep = ~frame["metric"].str.contains("time") & (frame["metric"] != "cache_hit")
    columns = ["solver", "metric", "tau", "disturbance", "value", "details"]
    return frame.loc[keep, columns].reset_index(drop=True)


def _round_trip(tmp_path, run):
    results = ["--results", str(tmp_path / "results"), *FAST, "--grid", "11",
               "--rollout-samples", "20"]
    assert main(["verify", str(run), "--out", str(tmp_path / "a"), *results]) == 0
    card = tmp_path / "model.toml"
    assert main(["card", str(run), "--out", str(card)]) == 0
    weights = str(run / "training" / "checkpoints" / "model_final.pth")
    assert main(["verify", "--card", str(card), "--checkpoint-format", "deepreach",
                 "--out", str(tmp_path / "b"), *results]) == 0
    pd.testing.assert_frame_equal(_scores(tmp_path / "a"), _scores(tmp_path / "b"))
    report = (tmp_path / "b" / "report.md").read_text()
    assert "model card [normalisation]" in report and "state_var = [1.0, 1.0, 3.76991" in report
    assert "model card [network]" in (tmp_path / "a" / "report.md").read_text()
    return weights


def test_the_card_of_a_run_folder_scores_what_the_folder_scores(tmp_path):
    _round_trip(tmp_path, make_run(tmp_path / "run", state_dict=_state_dict(seed=2)))


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/models/deepreach-verification absent")
def test_the_card_of_the_published_dubins3d_folder_scores_what_the_folder_scores(tmp_path):
    _round_trip(tmp_path, SHARED / "dubins3dexpertavoidtube")


def test_a_card_without_weights_takes_the_checkpoint(tmp_path, capsys):
    run = make_run(tmp_path / "run")
    assert main(["card", str(run), "--out", str(tmp_path / "c.toml")]) == 0
    text = "\n".join(l for l in (tmp_path / "c.toml").read_text().splitlines()
                     if not l.startswith("weights"))
    card = _card(tmp_path, text, "noweights.toml")
    common = ["--out", str(tmp_path / "o"), "--results", str(tmp_path / "r"), *FAST]
    assert main(["verify", "--card", str(card), *common]) == 2
    assert "names no weights file" in capsys.readouterr().err
    assert main(["run", "air3d", "--card", str(card), *common]) == 2
    assert "describes a model of system 'dubins3d', not 'air3d'" in capsys.readouterr().err
    assert main(["run", "dubins3d", "--card", str(card), "--set", "velocity=0.8", *common]) == 2
    assert "the card sets it (velocity = 0.6" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
    weights = run / "training" / "checkpoints" / "model_final.pth"
    assert main(["run", "dubins3d", "--solvers", "neural", "--card", str(card),
                 "--checkpoint", str(weights), "--rollout-samples", "0", *common]) == 0
    assert isinstance(read_card(card), ModelCard)


def test_the_api_takes_a_card_as_the_command_line_does(tmp_path):
    import reachbench

    run = make_run(tmp_path / "run")
    assert main(["card", str(run), "--out", str(tmp_path / "c.toml")]) == 0
    result = reachbench.verify(None, card=str(tmp_path / "c.toml"), solvers="neural", grid=9,
                               times=2, results=tmp_path / "r", out=tmp_path / "o",
                               rollout_samples=0)
    assert result.manifest["model_card"]["normalisation"]["form"] == "diff"
    assert result.manifest["system"]["name"] == "dubins3d"
    with pytest.raises(UsageError, match="normalisation.tmax = 0 must exceed"):
        bad = tmp_path / "bad.toml"
        bad.write_text((tmp_path / "c.toml").read_text().replace("tmax = 1.0", "tmax = 0"))
        reachbench.verify(None, card=str(bad), out=tmp_path / "o2", results=tmp_path / "r")
    assert not (tmp_path / "o2").exists()
