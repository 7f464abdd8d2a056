"""Neural options are refused up front, in one line, before anything is written or trained."""

import tracemalloc
from pathlib import Path

import pytest
import torch

import neural
from reachbench.core import resources
from reachbench.cli import main
from reachbench.core.errors import UsageError
from reachbench.harness.spec import RunSpec
from reachbench.harness.runners import neural as runner
from reachbench.core.systems import make_system

TINY = ["--profile", "ci", "--neural-set", "steps=5", "--threads", "1"]


@pytest.fixture
def deepreach_file(tmp_path):
    config = neural.TrainingConfig(width=8, depth=2, periodic_encoding="scale")
    model = neural.build_model(make_system("air3d"), "brt", config, 0)
    path = tmp_path / "air3d.pth"
    torch.save(neural.to_deepreach_state_dict(model), path)
    return str(path)


def _refused(tmp_path, capsys, system, *args):
    """Run the CLI; return its one-line error after checking exit 2 and no run folder."""
    out = tmp_path / "run"
    code = main(["run", system, "--solvers", "neural", "--grid", "9", "--times", "2", "--out",
                 str(out), "--results", str(tmp_path / "results"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert not out.exists() and not (tmp_path / "results" / "cache").exists()
    return err


@pytest.mark.parametrize("args,message", [
    (["--deepreach-value-scale", "2"], "--deepreach-value-scale is gone: describe the model in "
                                       "a card (--card CARD.toml) with normalisation.value_var"),
    (["--checkpoint", "m.pt", "--deepreach-tmax", "2"], "with normalisation.tmax"),
    (["--neural-set", "steps=inf"], "--neural-set steps='inf': steps takes a finite integer"),
    (["--neural-set", "points=nan"], "points takes a finite integer"),
    (["--neural-set", "lr=inf"], "lr=inf: must be positive and finite"),
    (["--no-cache", "--resume"], "--resume continues a cached training run; it cannot be "
                                 "combined with --no-cache"),
])
def test_bad_training_options(tmp_path, capsys, args, message):
    assert message in _refused(tmp_path, capsys, "integrator1d", *TINY, *args)


def _request(**options):
    return RunSpec.build(make_system("integrator1d"), ("neural",), 9, 2, "unused",
                            options={"profile": "ci", **options})


def test_seeds_are_checked_against_what_torch_and_numpy_accept():
    """The CLI's type checks the range too; a request built in code meets this check."""
    for seed in (10**23, 2**63, -1, 1.5, "7"):
        with pytest.raises(UsageError, match=r"^--seed .*: must lie in 0 \.\. 2\*\*63 - 1$"):
            runner.validate_options(_request(seed=seed))
    request = _request(seed=2**63 - 1)
    runner.validate_options(request)  # the largest is accepted, and trains under that seed
    assert runner.cache_spec(request, runner.training_config(request.options))["seed"] == 2**63 - 1


AIR3D_CARD = """system = "air3d"
[network]
depth = 2
width = 8
[normalisation]
angle_alpha = 1.2
value_mean = 0.25
value_var = 0.5
value_normto = 0.02
form = "exact"
tmin = 0.0
tmax = 1.1
"""


@pytest.mark.parametrize("edit,message", [
    (("angle_alpha = 1.2", "angle_alpha = 0"), "normalisation.angle_alpha = 0 must be positive"),
    (("value_var = 0.5", "value_var = nan"), "normalisation.value_var = nan is not a finite"),
    (("value_normto = 0.02", "value_normto = -25"), "value_normto = -25 must be positive"),
    (("value_mean = 0.25", "value_mean = inf"), "normalisation.value_mean = inf is not a finite"),
    (("tmax = 1.1", "tmax = 0"), "normalisation.tmax = 0 must exceed tmin = 0.0"),
])
def test_bad_deepreach_constants(tmp_path, capsys, deepreach_file, edit, message):
    card = tmp_path / "card.toml"
    card.write_text(AIR3D_CARD.replace(*edit))
    err = _refused(tmp_path, capsys, "air3d", "--checkpoint", deepreach_file, "--card",
                   str(card))
    assert message in err


@pytest.mark.parametrize("legacy", [False, True], ids=["zip", "legacy"])
@pytest.mark.parametrize("keep", [0.98, 0.7, 0.5, 0.2, 0.0])
def test_a_truncated_checkpoint_says_so_in_one_whole_line(tmp_path, capsys, deepreach_file,
                                                          legacy, keep):
    # issue 26: torch's multi-line text was cut mid-sentence at 160 characters
    state = torch.load(deepreach_file, weights_only=True)
    torch.save(state, deepreach_file, _use_new_zipfile_serialization=not legacy)
    data = Path(deepreach_file).read_bytes()
    Path(deepreach_file).write_bytes(data[:int(len(data) * keep)])
    err = _refused(tmp_path, capsys, "air3d", "--checkpoint", deepreach_file,
                   "--checkpoint-format", "deepreach")
    assert err == (f"reachbench: error: --checkpoint {deepreach_file}: the file is truncated "
                   f"or damaged ({int(len(data) * keep)} bytes, not a complete torch file); "
                   "download or export it again"), err


class _Payload:
    """Not a tensor: ``weights_only`` loading refuses to unpickle it."""


def test_a_file_torch_refuses_is_named_by_whole_sentences(tmp_path):
    from neural.io.checkpoint import read_state_dict

    torch.save({"w": _Payload()}, tmp_path / "foreign.pth")  # a whole file, not a state dict
    (tmp_path / "text.pth").write_text("hello, not a torch file at all")
    for name, ending in (("foreign.pth", "(UnpicklingError: Weights only load failed)"),
                         ("text.pth", ")")):
        with pytest.raises(UsageError) as info:
            read_state_dict(tmp_path / name, "--checkpoint X")
        message = str(info.value)
        assert message.startswith("--checkpoint X: not a loadable torch state dict (")
        assert message.endswith(ending) and "\n" not in message, message


@pytest.mark.parametrize("text,message", [
    ("{not json", "is not readable JSON (Expecting property name"),
    ('{"format": "reachbench-neural/1", "system": "integrator1d"}',
     "lacks parameters, problem, spec; restore the config.json"),
    ("[1, 2]", "holds a JSON list"),
    ('{"format": "reachbench-neural/1", "system": "integrator1d", "parameters": {}, '
     '"problem": "brt", "spec": {"width": 8}}', "config.json does not describe a model"),
    ('{"format": "reachbench-neural/1", "system": "integrator1d", "parameters": {}, '
     '"problem": "brt", "spec": 3}', "spec and parameters must be JSON objects"),
])
def test_a_malformed_config_beside_a_checkpoint(tmp_path, capsys, text, message):
    folder = tmp_path / "model"
    folder.mkdir()
    torch.save({}, folder / "model.pt")
    (folder / "config.json").write_text(text)
    err = _refused(tmp_path, capsys, "integrator1d", "--checkpoint", str(folder / "model.pt"))
    assert f"--checkpoint {folder / 'model.pt'}: " in err and message in err


def test_a_grid_too_large_to_sample_is_refused_before_training(tmp_path, capsys):
    err = _refused(tmp_path, capsys, "air3d", *TINY, "--grid", "100000")
    assert err.startswith("reachbench: error: sampling the neural V on grid "
                          "100000x100000x100000 at 2 times needs an estimated")
    assert "(80% of MemAvailable); use a smaller --grid or fewer --times" in err


def test_the_memory_limit_is_80_percent_of_what_is_available(monkeypatch):
    from neural.inference import check_grid_memory, on_grid_bytes

    grid = RunSpec.build(make_system("integrator2d"), ("neural",), 50, 3, "unused").grid
    need = on_grid_bytes(grid, 3, 32)
    monkeypatch.setattr(resources, "available_memory", lambda: (need / 0.8 + 8, "test"))
    assert check_grid_memory(grid, 3, 32) == need
    monkeypatch.setattr(resources, "available_memory", lambda: (need / 0.8 - 8, "test"))
    with pytest.raises(neural.inference.ResourceError, match=r"over .* GiB \(80% of test\)"):
        check_grid_memory(grid, 3, 32)


def test_the_estimate_bounds_what_sampling_allocates():
    """numpy's peak (tracemalloc sees it, not torch's) lies within the estimate, and close."""
    system = make_system("air3d")
    grid = RunSpec.build(system, ("neural",), 41, 4, "unused").grid
    model = neural.build_model(system, "brt", neural.TrainingConfig(width=16, depth=2), 0)
    nv = neural.NeuralValue(model, batch_size=4096)
    tracemalloc.start()
    try:
        nv.on_grid(grid, [0.0, 0.3, 0.6, 1.0])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    estimate = neural.inference.on_grid_bytes(grid, 4, 16, batch_size=4096)
    assert peak <= estimate <= 2 * peak, (peak, estimate)

