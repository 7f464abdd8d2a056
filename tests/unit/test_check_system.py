"""`reachbench check-system`: the contract checks catch a user's wrong system, pass a right one."""

import textwrap
from pathlib import Path

import pytest

from reachbench.cli import main
from reachbench.core.systems import make_system
from reachbench.core.systems.contract import CHECKS, run_checks

EXAMPLE = (Path(__file__).resolve().parents[2] / "reports" / "examples" / "user_system"
           / "my_system.py")

WRONG = '''
from dataclasses import dataclass
from typing import ClassVar

from reachbench.core.systems.air3d import Air3D
from reachbench.core.systems.analytic import Integrator1D, Integrator2D


@dataclass(frozen=True)
class FlippedAir3D(Air3D):
    """A sign slip: -H instead of H (the optimal inputs are still right)."""
    name: ClassVar[str] = "flipped_air3d"

    def hamiltonian(self, x, p, xp):
        return -super().hamiltonian(x, p, xp)


@dataclass(frozen=True)
class SwappedRoles(Integrator1D):
    """A consistent but wrong game: the control minimises although the mode says avoid."""
    name: ClassVar[str] = "swapped_roles"

    @property
    def control_sign(self):
        return -1.0 if self.mode == "avoid" else 1.0


@dataclass(frozen=True)
class SmallDissipation(Integrator2D):
    """Lax-Friedrichs bounds at a fifth of their value, below |dH/dp|: an unstable grid scheme."""
    name: ClassVar[str] = "small_dissipation"

    def dissipation_bounds(self, x, xp):
        return tuple(0.2 * a for a in super().dissipation_bounds(x, xp))


@dataclass(frozen=True)
class NumpyOnlyTarget(Integrator1D):
    """A target whose torch branch uses another radius."""
    name: ClassVar[str] = "numpy_only_target"

    def target(self, x, xp):
        import numpy
        return xp.abs(x[0]) - (self.radius if xp is numpy else 1.1 * self.radius)


@dataclass(frozen=True)
class ColumnTarget(Integrator1D):
    """A target of shape (N, 1) for states of shape (N,): the solvers would misalign it."""
    name: ClassVar[str] = "column_target"

    def target(self, x, xp):
        return (xp.abs(x[0]) - self.radius)[..., None]
'''


@pytest.fixture
def wrong_file(tmp_path):
    path = tmp_path / "wrong_systems.py"
    path.write_text(textwrap.dedent(WRONG))
    return path


@pytest.mark.parametrize("cls, check, words", [
    ("FlippedAir3D", "hamiltonian", "H(x, p) != p . f(x, u*, d*)"),
    ("SwappedRoles", "hamiltonian", "beats optimal_control"),
    ("SmallDissipation", "dissipation", "is below |dH/dp_0|"),
    ("NumpyOnlyTarget", "parity", "target differs between numpy and torch"),
    ("ColumnTarget", "shapes", "target(x) has shape (50, 1)"),
])
def test_a_wrong_system_fails_its_check_in_one_line(wrong_file, capsys, cls, check, words):
    rc = main(["check-system", f"{wrong_file}:{cls}"])
    out = capsys.readouterr().out
    assert rc == 1
    fails = [line for line in out.splitlines() if line.startswith("FAIL ")]
    assert any(line.startswith(f"FAIL {check}: ") and words in line for line in fails), out
    assert "failed: " in out.splitlines()[-1] and check in out.splitlines()[-1]


def test_the_library_check_is_the_one_the_cli_runs(wrong_file):
    system = make_system(f"{wrong_file}:FlippedAir3D")
    assert CHECKS["hamiltonian"](system)  # fails
    assert not CHECKS["parity"](system)  # numpy and torch agree on the wrong H
    assert ("hamiltonian", CHECKS["hamiltonian"](system)[0]) in run_checks(system)


def test_the_example_user_system_passes(capsys):
    rc = main(["check-system", f"{EXAMPLE}:DoubleIntegrator", "--set", "u_max=0.5"])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "FAIL" not in out
    assert out.splitlines()[-1] == f"{len(CHECKS)} of {len(CHECKS)} checks passed"
    assert "u_max" in out and "axes: p, v" in out


def test_a_builtin_passes_by_name(capsys):
    assert main(["check-system", "integrator1d"]) == 0


@pytest.mark.parametrize("spec", ["no_such_file.py:X", "integrator1d_typo"])
def test_bad_input_is_exit_2(capsys, spec):
    assert main(["check-system", spec]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and spec.split(":")[0] in err
