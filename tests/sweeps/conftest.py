"""Sweeps of the `ci` profile on tiny Air3D grids: seconds a cell."""

import textwrap

import pytest

#: The issue's spec shape, made cheap: 21^3 grid, 3 saved times, 60 training steps,
#: 20 rollouts with a coarse step and no delta rounds.
TINY = """
system = "air3d"
solvers = ["grid", "neural"]
[options]
profile = "ci"
grid = 21
times = 3
steps = 60
rollout_samples = 20
rollout_rounds = 0
rollout_dt = 0.01
[parameters]
activation = ["sine", "relu"]
seed = [0, 1]
"""


@pytest.fixture(scope="session")
def tiny_spec():
    """The text of the 2 x 2 sweep the end-to-end tests run."""
    return TINY


@pytest.fixture
def write_spec(tmp_path):
    """``write_spec(text, name="spec.toml")``: the path of a spec file holding ``text``."""
    def write(text, name="spec.toml"):
        path = tmp_path / name
        path.write_text(textwrap.dedent(text), encoding="utf-8")
        return path

    return write


@pytest.fixture(scope="session")
def run_command():
    from reachbench.cli.run import run_command

    return run_command()
