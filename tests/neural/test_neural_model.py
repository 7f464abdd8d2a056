"""The network, value forms and derivatives: finite differences and the fused path."""

import math
from dataclasses import dataclass

import numpy as np
import pytest
import torch

import neural
from neural.network import fused
from neural.network.forms import value_and_derivatives
from neural.training.losses import hji_residual, training_loss
from neural.network.model import MLP
from reachbench.core.errors import UsageError
from reachbench.core.systems import Integrator1D, make_system


def _model(system, dtype=torch.float64, **settings):
    config = neural.TrainingConfig(width=16, depth=3, tau0_fraction=0.2, **settings)
    return neural.build_model(system, system.default_problem, config, seed=3).to(dtype)


def _samples(system, n=64, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor(system.domain.lo, dtype=dtype)
    hi = torch.tensor(system.domain.hi, dtype=dtype)
    x = lo + torch.rand(n, system.state_dim, generator=g, dtype=dtype) * (hi - lo)
    tau = torch.rand(n, generator=g, dtype=dtype) * system.horizon
    return x, tau


CASES = [
    ("air3d", dict(form="exact", periodic_encoding="sincos")),
    ("air3d", dict(form="vanilla", periodic_encoding="scale")),
    ("air3d", dict(form="exact", activation="tanh")),
    ("advection2d", dict(form="exact", periodic_encoding="sincos")),
    ("integrator2d", dict(form="vanilla", activation="relu")),
]


@pytest.mark.parametrize("name,settings", CASES)
def test_input_gradients_match_central_differences(name, settings):
    system = make_system(name)
    model = _model(system, **settings)
    x, tau = _samples(system)
    _, dvdt, dvdx = value_and_derivatives(model, x, tau, create_graph=False)
    h = 1e-6
    with torch.no_grad():
        for i in range(system.state_dim):
            e = torch.zeros_like(x)
            e[:, i] = h
            fd = (model(x + e, tau) - model(x - e, tau)) / (2 * h)
            np.testing.assert_allclose(dvdx[:, i].numpy(), fd.numpy(), rtol=1e-5, atol=1e-6)
        fd_t = (model(x, tau + h) - model(x, tau - h)) / (2 * h)
    np.testing.assert_allclose(dvdt.numpy(), fd_t.numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("form,encoding", [("exact", "sincos"), ("vanilla", "scale")])
def test_fused_derivatives_and_weight_gradients_equal_autograd(form, encoding):
    system = make_system("air3d")
    model = _model(system, form=form, periodic_encoding=encoding)
    x, tau = _samples(system, n=200)
    tau[:40] = 0.0
    b = model.boundary(x)

    def loss_fn(v, dvdt, dvdx):
        return training_loss(system, "brt", form, x, tau, v, dvdt, dvdx, b, pde_active=True,
                             pde_weight=0.5, kind="l2")

    v, dvdt, dvdx = value_and_derivatives(model, x, tau, create_graph=True)
    reference = loss_fn(v, dvdt, dvdx)
    reference.total.backward()
    expected = [p.grad.clone() for p in model.parameters()]
    model.zero_grad(set_to_none=True)
    terms = fused.loss_and_gradients(model, x, tau, loss_fn)
    assert float(terms.total.detach()) == pytest.approx(float(reference.total.detach()), rel=1e-12)
    for p, g in zip(model.parameters(), expected):
        np.testing.assert_allclose(p.grad.numpy(), g.numpy(), rtol=1e-9, atol=1e-12)
    v2, dt2, dx2 = fused.closed_form_derivatives(model, x, tau)
    np.testing.assert_allclose(v2.numpy(), v.detach().numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(dt2.numpy(), dvdt.detach().numpy(), rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(dx2.numpy(), dvdx.detach().numpy(), rtol=1e-10, atol=1e-10)


def test_exact_form_meets_the_boundary_condition_and_vanilla_does_not_have_to():
    system = make_system("air3d")
    x, _ = _samples(system)
    zero = torch.zeros(x.shape[0], dtype=x.dtype)
    exact = _model(system, form="exact")
    with torch.no_grad():
        assert torch.equal(exact(x, zero), exact.boundary(x))
        vanilla = _model(system, form="vanilla")
        assert not torch.allclose(vanilla(x, zero), vanilla.boundary(x), atol=1e-3)


def test_sincos_encoding_is_periodic_in_the_heading():
    system = make_system("air3d")
    model = _model(system, form="exact", periodic_encoding="sincos")
    x, tau = _samples(system)
    shifted = x.clone()
    shifted[:, 2] += 2 * math.pi
    with torch.no_grad():
        np.testing.assert_allclose(model(x, tau).numpy(), model(shifted, tau).numpy(), atol=1e-12)


def test_sine_initialisation_follows_deepreach():
    net = MLP(4, 64, 3, "sine", 30.0)
    first, *rest = net.linears
    assert float(first.weight.detach().abs().max()) <= 1 / 4
    for layer in rest:
        assert float(layer.weight.detach().abs().max()) <= math.sqrt(6 / layer.weight.shape[1]) / 30
    assert len(net.linears) == 4  # depth hidden layers + the linear output


def test_residuals_of_each_problem():
    system = make_system("integrator1d")
    x = torch.tensor([[1.0]])
    v, dvdt, dvdx = torch.tensor([0.2]), torch.tensor([-0.1]), torch.tensor([[1.0]])
    h = system.hamiltonian((x[:, 0],), (dvdx[:, 0],), torch)  # reach: -(u_max - d_max)|p|
    pde = float(dvdt - h)
    assert float(hji_residual(system, "brs", x, v, dvdt, dvdx)) == pytest.approx(pde)
    l = float(system.target((x[:, 0],), torch))
    assert float(hji_residual(system, "brt", x, v, dvdt, dvdx)) == pytest.approx(max(pde, 0.2 - l))
    walled = _WalledIntegrator()
    g = float(walled.obstacle((x[:, 0],), torch))
    expected = min(max(pde, 0.2 - l), 0.2 - g)
    assert float(hji_residual(walled, "brat", x, v, dvdt, dvdx)) == pytest.approx(expected)
    assert walled.default_problem == "brat"


def test_negative_residuals_weigh_negative_weight_times_more():
    """The loss is the weighted mean |r| (l1) or r^2 (l2); weight 1 is the plain mean."""
    system = make_system("integrator1d")
    x = torch.tensor([[5.0], [5.0], [5.0]])  # far outside the target: V - l < 0, r = pde
    h = system.hamiltonian((x[:, 0],), (torch.zeros(3),), torch)
    dvdt = torch.tensor([0.3, -0.1, -0.2]) + h
    v, dvdx = torch.zeros(3), torch.zeros(3, 1)
    r = [0.3, -0.1, -0.2]

    def loss(kind, w):
        return float(training_loss(system, "brt", "exact", x, torch.ones(3), v, dvdt, dvdx, None,
                                   pde_active=True, pde_weight=1.0, kind=kind,
                                   negative_weight=w).total)

    assert loss("l1", 1.0) == pytest.approx(sum(abs(a) for a in r) / 3)
    assert loss("l1", 4.0) == pytest.approx((0.3 + 4 * 0.1 + 4 * 0.2) / 3)
    assert loss("l2", 4.0) == pytest.approx((0.09 + 4 * 0.01 + 4 * 0.04) / 3)
    with pytest.raises(UsageError, match="negative_weight"):
        neural.resolve_profile("ci", {"negative_weight": "-1"})


@dataclass(frozen=True)
class _WalledIntegrator(Integrator1D):
    """integrator1d with an obstacle around x = 1 (a reach-avoid problem for the tests)."""

    def obstacle(self, x, xp):
        return 0.3 - xp.abs(x[0] - 1.0)


def test_overrides_are_validated_with_one_line_errors():
    base = neural.resolve_profile("ci")
    assert base.replace({"steps": "2e3", "lr": "1e-4"}).steps == 2000
    with pytest.raises(UsageError, match="unknown neural setting 'stepz'.*valid: width"):
        neural.resolve_profile("ci", {"stepz": "3"})
    with pytest.raises(UsageError, match="steps takes a finite integer"):
        neural.resolve_profile("ci", {"steps": "many"})
    with pytest.raises(UsageError, match="activation='swish'"):
        neural.resolve_profile("ci", {"activation": "swish"})
    with pytest.raises(UsageError, match="exceed 1"):
        neural.resolve_profile("ci", {"tau0_fraction": "0.6", "level_fraction": "0.6"})
    with pytest.raises(UsageError, match="--profile 'fast'"):
        neural.resolve_profile("fast")


def test_profiles_describe_what_the_issue_asks_for():
    paper = neural.PROFILES["paper"]
    assert (paper.depth - 1, paper.width, paper.points) == (3, 512, 65000)
    assert (paper.pretrain_steps, paper.steps, paper.form) == (10000, 100000, "vanilla")
    assert neural.PROFILES["quick"].form == "exact"
    assert neural.PROFILES["ci"].total_steps <= 500


def test_keep_freed_memory_is_applied_once_and_yields_to_the_users_settings(monkeypatch):
    import sys

    from neural import device

    monkeypatch.setattr(device, "_allocator_tuned", False)
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "131072")
    assert device.keep_freed_memory() is False  # the user's own malloc settings win
    monkeypatch.delenv("MALLOC_MMAP_THRESHOLD_")
    monkeypatch.setenv("REACHBENCH_KEEP_FREED_MEMORY", "0")
    assert device.keep_freed_memory() is False
    monkeypatch.delenv("REACHBENCH_KEEP_FREED_MEMORY")
    expected = sys.platform.startswith("linux")  # glibc on Linux CI and dev machines
    assert device.keep_freed_memory() is expected
    assert device._allocator_tuned is expected
    assert device.keep_freed_memory() is expected  # idempotent
