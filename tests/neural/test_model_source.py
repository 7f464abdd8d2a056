"""A model is resolved and loaded once per run (issue 25).

``reachbench verify RUN_DIR`` asks about its checkpoint from the command line (the
folder's system), from the checks before any folder exists (the whole model, its
boundary condition) and from the solver; one :class:`neural.io.source.ModelSource`
answers all three. The counts below are of the calls that read the files, whatever
module makes them: on main 49b388e the options were unpickled 4 times, the weights
loaded twice and the boundary condition checked twice.
"""

import argparse
import pathlib
import pickle

import torch

import neural.boundary_check
from neural.io.source import resolve
from reachbench.cli import main
from test_run_folders import FAST, OPTIONS, make_run


def _count_reads(monkeypatch) -> dict[str, int]:
    reads = {"options": 0, "weights": 0, "boundary checks": 0}
    read_bytes, load = pathlib.Path.read_bytes, torch.load
    check = neural.boundary_check.boundary_check

    def counted_read_bytes(path):
        reads["options"] += path.name == "orig_opt.pickle"
        return read_bytes(path)

    def counted_load(f, *args, **kwargs):
        reads["weights"] += str(f).endswith(".pth")
        return load(f, *args, **kwargs)

    def counted_check(*args, **kwargs):
        reads["boundary checks"] += 1
        return check(*args, **kwargs)

    monkeypatch.setattr(pathlib.Path, "read_bytes", counted_read_bytes)
    monkeypatch.setattr(torch, "load", counted_load)
    monkeypatch.setattr(neural.boundary_check, "boundary_check", counted_check)
    return reads


def test_verify_reads_the_options_and_the_weights_once(tmp_path, monkeypatch, capsys):
    run = make_run(tmp_path / "run", epochs=(100,))
    reads = _count_reads(monkeypatch)
    code = main(["verify", str(run), "--checkpoint-epoch", "100", "--out", str(tmp_path / "out"),
                 "--results", str(tmp_path / "results"), *FAST])
    assert code == 0, capsys.readouterr().err
    assert reads == {"options": 1, "weights": 1, "boundary checks": 1}, reads


def test_an_edited_run_folder_is_read_again(tmp_path):
    run = make_run(tmp_path / "run")
    first = resolve(run)
    assert resolve(str(run)) is first and first.run.overrides["velocity"] == 0.6
    (run / "orig_opt.pickle").write_bytes(pickle.dumps(argparse.Namespace(
        **dict(OPTIONS, velocity=0.5))))
    again = resolve(run)
    assert again is not first and again.run.overrides["velocity"] == 0.5
