"""The grid solver's generic path: the system's own batched Hamiltonian, numpy or torch.

Where the numerics are the same (global Lax-Friedrichs, the same stencils and the same
``alpha`` from ``dissipation_bounds``, whose formula is the fused kernel's), the generic
path and the fused kernel differ only at round-off (fused multiply-adds, summation
order), so the tolerances below are round-off tolerances.
"""

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

import gridsolver as gs
from gridsolver.generic import uses_generic
from gridsolver.steps import check_steps
from reachbench import Grid, make_system
from reachbench.core.errors import UsageError
from reachbench.core.systems import AbstractSystem, Air3D, Box

torch = pytest.importorskip("torch")


@dataclass(frozen=True)
class TorchAir3D(Air3D):
    """Air3D declared torch-only: the solver must take the generic torch path."""

    name: ClassVar[str] = "air3d_torch"
    array_module: ClassVar[str] = "torch"


@pytest.fixture(scope="module")
def air3d_solves():
    air3d = make_system("air3d")
    grid = Grid.for_system(air3d, 31)  # x3 is periodic
    times = [0.0, 0.05, 0.1]
    settings = gs.SolverSettings.with_accuracy("very_high")
    fused = gs.solve(air3d, grid, times, settings)
    numpy_path = gs.solve(air3d, grid, times, gs.SolverSettings.with_accuracy("very_high", kernel="generic"))
    torch_path = gs.solve(TorchAir3D(), grid, times, gs.SolverSettings.with_accuracy("very_high", threads=1))
    return fused, numpy_path, torch_path


def test_generic_numpy_and_torch_paths_match_the_fused_kernel(air3d_solves):
    fused, numpy_path, torch_path = air3d_solves
    assert fused.metadata["kernel"] == "affine"
    assert numpy_path.metadata["kernel"] == torch_path.metadata["kernel"] == "generic"
    assert torch_path.metadata["array_module"] == "torch"
    assert fused.metadata["n_steps"] == numpy_path.metadata["n_steps"] == torch_path.metadata["n_steps"]
    # the target's cone makes the dissipation matter: a different alpha would show far above this
    assert np.abs(fused.final - fused.values[0]).max() > 1e-2
    np.testing.assert_allclose(numpy_path.values, fused.values, rtol=0, atol=1e-12)
    np.testing.assert_allclose(torch_path.values, fused.values, rtol=0, atol=1e-12)


def test_generic_path_in_float32_matches_the_fused_kernel():
    air3d = make_system("air3d")
    grid = Grid.for_system(air3d, 21)
    fused = gs.solve(air3d, grid, [0.0, 0.1], gs.SolverSettings(dtype="float32"))
    generic = gs.solve(TorchAir3D(), grid, [0.0, 0.1], gs.SolverSettings(dtype="float32"))
    assert generic.metadata["kernel"] == "generic" and generic.values.dtype == np.float32
    np.testing.assert_allclose(generic.values, fused.values, rtol=0, atol=1e-5)


def _tensor(*values):
    for v in values:
        if not isinstance(v, torch.Tensor):
            raise TypeError(f"torch-only system called with {type(v).__name__}")


@dataclass(frozen=True)
class Drift2D(AbstractSystem):
    """``x' = (u + c, d)``, ``|u| <= 1`` maximises, ``|d| <= 0.5`` minimises; any array module."""

    name: ClassVar[str] = "drift2d"
    axis_names: ClassVar[tuple] = ("x", "y")
    periodic_axes: ClassVar[tuple] = (1,)
    mode: ClassVar[str] = "avoid"
    c: float = 0.3
    horizon: float = 0.5

    domain = property(lambda self: Box((-1.0, -1.0), (1.0, 1.0)))
    control_box = property(lambda self: Box((-1.0,), (1.0,)))
    disturbance_box = property(lambda self: Box((-0.5,), (0.5,)))

    def target(self, x, xp):
        return xp.sqrt(x[0] ** 2 + xp.sin(np.pi * x[1]) ** 2) - 0.4

    def dynamics(self, x, u, d, xp):
        return (u[0] + self.c, d[0])

    def hamiltonian(self, x, p, xp):
        return self.c * p[0] + xp.abs(p[0]) - 0.5 * xp.abs(p[1])

    def optimal_control(self, x, p, xp):
        return (xp.sign(p[0]),)

    def optimal_disturbance(self, x, p, xp):
        return (-0.5 * xp.sign(p[1]),)

    def dissipation_bounds(self, x, xp):
        return (self.c + 1.0, 0.5)


@dataclass(frozen=True)
class TorchOnlyDrift2D(Drift2D):
    """The same problem, every method refusing numpy input (an adapted DeepReach class does)."""

    name: ClassVar[str] = "drift2d_torch"
    array_module: ClassVar[str] = "torch"

    def target(self, x, xp):
        _tensor(*x)
        return super().target(x, xp)

    def hamiltonian(self, x, p, xp):
        _tensor(*x, *p)
        self.threads_seen.append(torch.get_num_threads())
        return super().hamiltonian(x, p, xp)

    def dissipation_bounds(self, x, xp):
        _tensor(*x)
        return tuple(torch.full_like(x[0], a) for a in super().dissipation_bounds(x, xp))

    threads_seen: ClassVar[list] = []


def test_a_torch_only_system_solves_like_its_numpy_twin():
    grid = Grid.for_system(Drift2D(), (41, 40))
    settings = gs.SolverSettings(threads=1)
    with pytest.raises(TypeError, match="torch-only"):
        TorchOnlyDrift2D().hamiltonian(grid.components(sparse=True), (0.0, 0.0), np)
    TorchOnlyDrift2D.threads_seen.clear()
    original = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        torch_vf = gs.solve(TorchOnlyDrift2D(), grid, [0.0, 0.25, 0.5], settings)
        assert torch.get_num_threads() == 2  # torch got its own setting back ...
    finally:
        torch.set_num_threads(original)
    assert set(TorchOnlyDrift2D.threads_seen) == {1}  # ... after running on one thread
    numpy_vf = gs.solve(Drift2D(), grid, [0.0, 0.25, 0.5], settings)
    # the run's step count, checked before any solve, reads the torch system's bounds too
    assert check_steps(TorchOnlyDrift2D(), grid, [0.0, 0.25, 0.5], settings) == torch_vf.metadata["n_steps"]
    assert torch_vf.metadata["kernel"] == "generic" and torch_vf.metadata["array_module"] == "torch"
    assert np.abs(torch_vf.final - torch_vf.values[0]).max() > 0.1
    # torch's and numpy's sqrt/sin/abs loops round differently in the last bit
    np.testing.assert_allclose(torch_vf.values, numpy_vf.values, rtol=0, atol=1e-12)


def test_which_path_a_system_takes():
    air3d = make_system("air3d")
    assert not uses_generic(air3d, gs.SolverSettings())
    assert uses_generic(air3d, gs.SolverSettings(kernel="generic"))
    assert uses_generic(TorchAir3D(), gs.SolverSettings())
    assert uses_generic(Drift2D(), gs.SolverSettings())
    with pytest.raises(UsageError, match="kernel 'fused' is not valid"):
        gs.SolverSettings(kernel="fused")
    assert "kernel" not in gs.SolverSettings(kernel="generic").to_dict()  # round-off only


@pytest.mark.parametrize("system", [Drift2D(), TorchOnlyDrift2D()], ids=["numpy", "torch"])
def test_the_hamiltonian_in_blocks_and_threads_changes_nothing(system, monkeypatch):
    import gridsolver.generic as generic

    grid = Grid.for_system(system, (41, 40))
    whole = gs.solve(system, grid, [0.0, 0.25], gs.SolverSettings(threads=1))
    TorchOnlyDrift2D.threads_seen.clear()
    seen = []
    monkeypatch.setattr(generic, "BLOCK_NODES", 200)  # 5 leading slabs of 40 nodes a block
    close = generic.GenericStage.close
    monkeypatch.setattr(generic.GenericStage, "close", lambda self: (
        seen.append((len(self.blocks), self.pool is not None)), close(self)))
    blocked = gs.solve(system, grid, [0.0, 0.25], gs.SolverSettings(threads=2))
    assert seen[-1] == (9, True)  # the blocks go to a thread pool ...
    assert set(TorchOnlyDrift2D.threads_seen) <= {1}  # ... whose torch ops run on one thread each
    np.testing.assert_array_equal(blocked.values, whole.values)
