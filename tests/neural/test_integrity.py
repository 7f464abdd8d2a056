"""Damaged neural files are never trusted; ``--no-cache`` never touches the cache."""

import hashlib
import json
import logging

import numpy as np
import pytest
import torch

import neural
import neural.training.trainer
from neural.io.checkpoint import CHECKPOINT, CONFIG, LOG, MODEL, load_checkpoint
from neural.training.losses import LossTerms
from reachbench.core.errors import TrainingDiverged, UsageError
from reachbench.harness.context import RunContext
from reachbench.harness.spec import RunSpec
from reachbench.harness.runners import neural as runner
from reachbench.core.systems import make_system

OPTIONS = {"profile": "ci", "device": "cpu", "seed": 0, "resume": False, "checkpoint": None,
           "checkpoint_format": "native", "neural_overrides": {"steps": "40"}, "threads": 1}


def _run(tmp_path, name, use_cache=True, **options):
    """One neural run of integrator1d on 21 nodes, in its own staging folder."""
    request = RunSpec.build(make_system("integrator1d"), ("neural",), 21, 3, tmp_path / name,
                               options={**OPTIONS, **options}, use_cache=use_cache,
                               results_dir=tmp_path / "results")
    runner.validate_options(request)
    (tmp_path / f".{name}").mkdir()
    ctx = RunContext(request, tmp_path / f".{name}")
    runner.run(ctx)
    return ctx


def _workdir(ctx):
    return ctx.store.root / "neural" / ctx.manifest["neural_solver"]["cache_key"]


def _sha256(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _flip_weights(path, payload_of):
    """Flip 8 bytes inside the stored first-layer weights: the file still loads."""
    data = bytearray(path.read_bytes())
    weights = payload_of(path)["net.linears.1.weight"].numpy().tobytes()
    at = data.find(weights[:64]) + 16
    assert at > 16, "the weights' bytes must be found in the file"
    data[at:at + 8] = bytes(b ^ 0xFF for b in data[at:at + 8])
    path.write_bytes(bytes(data))


def _truncate(path, _):
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _edit_config(workdir):
    cfg = json.loads((workdir / CONFIG).read_text())
    cfg["spec"]["omega0"] = 31.0  # one digit changes the function the weights compute
    (workdir / CONFIG).write_text(json.dumps(cfg))


@pytest.mark.parametrize("damage", [
    lambda w: _flip_weights(w / MODEL, lambda p: torch.load(p, weights_only=True)),
    lambda w: _truncate(w / MODEL, None),
    _edit_config,
    lambda w: (w / LOG).write_text((w / LOG).read_text().replace("40,", "41,")),
], ids=["flipped-model", "truncated-model", "edited-config", "edited-log"])
def test_a_damaged_cache_entry_is_recomputed_with_a_warning(tmp_path, caplog, damage):
    first = _run(tmp_path, "first")
    workdir = _workdir(first)
    weights = _sha256(workdir / MODEL)
    damage(workdir)
    with caplog.at_level(logging.WARNING, logger="reachbench.harness.runners.neural"):
        again = _run(tmp_path, "again")
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "damaged cache entry" in warnings[0], warnings
    assert "\n" not in warnings[0] and "--checkpoint" not in warnings[0]
    assert not any("reused" in n or "--checkpoint" in n for n in again.notes), again.notes
    assert not any("restarted from scratch" in n for n in again.notes)
    assert [r for r in again.rows if r["metric"] == "cache_hit"][0]["value"] == 0.0
    np.testing.assert_array_equal(again.values["neural"].values, first.values["neural"].values)
    assert _sha256(workdir / MODEL) == weights  # retrained into the same weights
    third = _run(tmp_path, "third")  # and trusted again from now on
    assert any("reused the trained model" in n for n in third.notes)


def _unfinished(tmp_path):
    """A cache entry with a checkpoint at step 40 and no finished model."""
    workdir = _workdir(_run(tmp_path, "first"))
    for name in (MODEL, CONFIG):
        (workdir / name).unlink()
    return workdir


def _plain_format(path, _):
    torch.save(load_checkpoint(path), path)  # the format before checkpoints had a hash


@pytest.mark.parametrize("damage", [
    lambda p: _flip_weights(p, lambda q: load_checkpoint(q)["model"]),
    lambda p: _truncate(p, None),
    lambda p: _plain_format(p, None),
], ids=["flipped", "truncated", "old-format"])
def test_resume_refuses_a_damaged_checkpoint_and_publishes_nothing(tmp_path, damage):
    workdir = _unfinished(tmp_path)
    damage(workdir / CHECKPOINT)
    log_before = (workdir / LOG).read_bytes()
    with pytest.raises(UsageError) as info:
        _run(tmp_path, "resumed", resume=True)
    message = str(info.value)
    assert str(workdir / CHECKPOINT) in message and "run without --resume" in message
    assert "\n" not in message
    assert not (workdir / MODEL).exists() and not (workdir / CONFIG).exists()
    assert (workdir / LOG).read_bytes() == log_before
    assert not (tmp_path / ".resumed" / "neural" / MODEL).exists()
    fresh = _run(tmp_path, "fresh")  # the way out the message names works
    assert any("restarted from scratch" in n for n in fresh.notes)


def test_resume_refuses_a_log_that_differs_from_the_checkpoints(tmp_path):
    workdir = _unfinished(tmp_path)
    (workdir / LOG).write_text((workdir / LOG).read_text().replace("10,", "11,", 1))
    with pytest.raises(UsageError, match=r"training_log.csv does not hold the rows.*"
                                         r"run without --resume"):
        _run(tmp_path, "resumed", resume=True)


def _tree(root):
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(root.rglob("*")) if p.is_file()}


def test_no_cache_neither_reads_nor_writes_the_cache(tmp_path):
    alone = _run(tmp_path, "alone", use_cache=False)
    assert not (tmp_path / "results" / "cache").exists()  # not even a .lock
    assert [p.name for p in alone.staging.iterdir()] == ["neural"]  # no training folder left
    assert {MODEL, CONFIG, LOG} <= {p.name for p in (alone.staging / "neural").iterdir()}
    cached = _run(tmp_path, "cached")
    before = _tree(tmp_path / "results")
    again = _run(tmp_path, "again", use_cache=False)
    assert _tree(tmp_path / "results") == before
    assert not any("reused" in n for n in again.notes)
    np.testing.assert_array_equal(again.values["neural"].values, cached.values["neural"].values)


def test_a_user_checkpoint_is_checked_against_its_recorded_hash(tmp_path):
    system = make_system("integrator1d")
    config = neural.resolve_profile("ci", {"steps": "5"})
    neural.train(system, config, tmp_path, seed=0)
    _flip_weights(tmp_path / MODEL, lambda p: torch.load(p, weights_only=True))
    with pytest.raises(UsageError, match=r"model.pt does not match the sha256 recorded in its "
                                         r"config.json.*delete model_sha256"):
        neural.load_native(tmp_path / MODEL)
    cfg = json.loads((tmp_path / CONFIG).read_text())
    del cfg["model_sha256"]  # a file written before hashes existed still loads
    (tmp_path / CONFIG).write_text(json.dumps(cfg))
    assert neural.load_native(tmp_path / MODEL).spec.width == config.width


def test_divergence_before_the_first_checkpoint_names_none(tmp_path, monkeypatch):
    real = neural.training.trainer.training_loss

    def poisoned(*args, **kwargs):
        terms = real(*args, **kwargs)
        return LossTerms(terms.total * float("nan"), terms.pde, terms.boundary)

    monkeypatch.setattr(neural.training.trainer, "training_loss", poisoned)
    config = neural.resolve_profile("ci", {"steps": "30", "checkpoint_every": "20"})
    with pytest.raises(TrainingDiverged) as info:
        neural.train(make_system("integrator1d"), config, tmp_path, seed=0)
    message = str(info.value)
    assert message.startswith("training diverged at step 1: the loss is nan; no checkpoint "
                              "was written yet (the first is due at step 20)"), message
    assert "step 0" not in message and not (tmp_path / CHECKPOINT).exists()
