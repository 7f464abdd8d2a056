"""The in-place inference passes (fused.value_and_input_grad, fused.forward_value) and the
query batch sizes of NeuralValue: the same numbers as the module and autograd paths."""

import numpy as np
import pytest
import torch

import neural
from neural.network import fused
from neural.network.forms import value_and_derivatives
from neural.inference import NeuralValue
from reachbench.core.systems import make_system


def _model(system, dtype, activation="sine", depth=4, width=32):
    config = neural.TrainingConfig(width=width, depth=depth, activation=activation,
                                   form="vanilla", periodic_encoding="scale",
                                   tau0_fraction=0.2)
    return neural.build_model(system, system.default_problem, config, seed=5).to(dtype).eval()


def _features(model, n, seed=0, dtype=torch.float32):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(n, model.encoding.n_features, generator=g, dtype=dtype) * 2 - 1


@pytest.mark.parametrize("depth", [1, 2, 4])
def test_in_place_input_gradient_equals_the_kept_pass_and_leaves_its_input(depth):
    model = _model(make_system("multivehicle9d"), torch.float32, depth=depth)
    e = _features(model, 300)
    before = e.clone()
    y, g = fused.value_and_input_grad(model.net, e)
    y_ref, g_ref, _ = fused.forward_with_input_grad(model.net, e)
    assert torch.equal(e, before)  # the first layer's input is never overwritten
    assert torch.equal(y, y_ref) and torch.equal(g, g_ref)  # the same products, same order
    assert g.shape == e.shape and y.shape == (300,)


def test_in_place_input_gradient_equals_autograd_in_float64():
    model = _model(make_system("multivehicle9d"), torch.float64)
    e = _features(model, 200, dtype=torch.float64).requires_grad_(True)
    y_auto = model.net(e)
    (g_auto,) = torch.autograd.grad(y_auto.sum(), e)
    y, g = fused.value_and_input_grad(model.net, e.detach())
    np.testing.assert_allclose(y.numpy(), y_auto.detach().numpy(), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(g.numpy(), g_auto.numpy(), rtol=1e-10, atol=1e-10)


def test_in_place_forward_is_the_module_forward_bit_for_bit():
    system = make_system("dubins3d")
    model = _model(system, torch.float32, width=64)
    e = _features(model, 500, seed=1)
    assert torch.equal(fused.forward_value(model.net, e), model.net(e))
    g = torch.Generator().manual_seed(2)
    x = torch.rand(500, 3, generator=g) * 2 - 1
    tau = torch.rand(500, generator=g)
    with torch.no_grad():
        assert torch.equal(fused.value(model, x, tau), model(x, tau))


@pytest.mark.parametrize("activation", ["sine", "tanh"])
def test_queries_do_not_depend_on_the_batch_sizes(activation):
    system = make_system("multivehicle9d")
    model = _model(system, torch.float32, activation=activation)
    x = np.random.default_rng(4).uniform(system.domain.lo, system.domain.hi, (1000, 9))
    big = NeuralValue(model, batch_size=4096, grad_batch=4096, threads=1)
    small = NeuralValue(model, batch_size=37, grad_batch=129, threads=1)
    assert big._fused == (activation == "sine")
    np.testing.assert_allclose(small.value(x, 0.6), big.value(x, 0.6), rtol=1e-6, atol=1e-7)
    for a, b in zip(small.derivatives(x, 0.6), big.derivatives(x, 0.6)):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # and the fused gradient query is the autograd one (float32: rounding only)
    xt = torch.tensor(x, dtype=torch.float32)
    tau = torch.full((1000,), 0.6)
    _, _, dx = value_and_derivatives(model, xt, tau, create_graph=False)
    scale = float(np.abs(dx.numpy()).max())
    np.testing.assert_allclose(big.gradient(x, 0.6), dx.numpy(), rtol=1e-4, atol=1e-5 * scale)
