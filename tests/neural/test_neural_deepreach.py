"""DeepReach checkpoints (master layout): synthetic state dicts, since none can be downloaded."""

import dataclasses
import math

import numpy as np
import pytest
import torch

import neural
from neural.io.card import AIR3D_CARD
from neural.network.forms import ModelSpec, ValueModel
from reachbench.core.errors import UsageError
from reachbench.core.systems import make_system

WIDTH = 24  # DeepReach uses 512; the layout is the same at any width


def _deepreach_state(width=WIDTH, n_in=4, seed=0):
    """A DeepReach master state dict: in -> width, three width -> width, width -> 1."""
    g = torch.Generator().manual_seed(seed)
    sizes = [n_in, width, width, width, width, 1]
    state = {}
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        bound = 1 / a if i == 0 else math.sqrt(6 / a) / 30
        state[f"net.net.{i}.0.weight"] = (torch.rand(b, a, generator=g) * 2 - 1) * bound
        state[f"net.net.{i}.0.bias"] = (torch.rand(b, generator=g) * 2 - 1) / math.sqrt(a)
    return state


def _by_hand(state, x, t, alpha=1.2, scale=25.0, offset=0.25):
    """DeepReach's forward pass written out: input (t, x1, x2, x3 / (alpha pi))."""
    h = torch.stack([t, x[:, 0], x[:, 1], x[:, 2] / (alpha * math.pi)], dim=-1)
    n = len(state) // 2
    for i in range(n):
        h = h @ state[f"net.net.{i}.0.weight"].T + state[f"net.net.{i}.0.bias"]
        if i < n - 1:
            h = torch.sin(30.0 * h)
    return scale * h[:, 0] + offset


def _points(n=300, seed=0):
    g = torch.Generator().manual_seed(seed)
    x = (torch.rand(n, 3, generator=g) * 2 - 1) * torch.tensor([1.0, 1.0, math.pi])
    t = torch.rand(n, generator=g)
    return x, t


def test_synthetic_checkpoint_evaluates_like_deepreach_and_like_native_weights(tmp_path):
    system = make_system("air3d")
    state = _deepreach_state()
    torch.save(state, tmp_path / "air3d_ckpt.pth")
    loaded = neural.load_deepreach(tmp_path / "air3d_ckpt.pth", system)
    assert (loaded.spec.depth, loaded.spec.width) == (4, WIDTH)  # DeepReach num_hl = 3
    x, t = _points()
    with torch.no_grad():
        got = loaded(x, t)
    np.testing.assert_allclose(got.numpy(), _by_hand(state, x, t).numpy(), rtol=0, atol=2e-5)
    spec = ModelSpec(width=WIDTH, depth=4, form="vanilla", value_scale=25.0, value_offset=0.25,
                     periodic_encoding="scale", angle_alpha=1.2, time_scale=1.0)
    native = ValueModel(system, "brt", spec)
    native.load_state_dict({k.replace("net.net.", "net.linears.").replace(".0.", "."): v
                            for k, v in state.items()})
    with torch.no_grad():
        assert torch.equal(native(x, t), got)
    a, b = neural.NeuralValue(native), neural.NeuralValue(loaded)
    xn = x.double().numpy()
    np.testing.assert_array_equal(a.gradient(xn, 0.9), b.gradient(xn, 0.9))
    round_trip = neural.to_deepreach_state_dict(loaded)
    assert all(torch.equal(round_trip[k], state[k]) for k in state)


def test_normalisation_options_change_the_model_as_documented(tmp_path):
    system = make_system("air3d")
    state = _deepreach_state(seed=1)
    torch.save({"model": state, "epoch": 7}, tmp_path / "ckpt.pth")  # training-style wrapper
    card = dataclasses.replace(AIR3D_CARD, angle_alpha=1.0, value_var=10.0, value_normto=1.0,
                               value_mean=0.0)
    loaded = neural.load_deepreach(tmp_path / "ckpt.pth", system, card=card)
    x, t = _points(seed=2)
    with torch.no_grad():
        np.testing.assert_allclose(loaded(x, t).numpy(),
                                   _by_hand(state, x, t, alpha=1.0, scale=10.0, offset=0.0).numpy(),
                                   atol=1e-5)
    exact = neural.load_deepreach(tmp_path / "ckpt.pth", system,
                                  card=dataclasses.replace(AIR3D_CARD, form="exact"))
    with torch.no_grad():
        v0 = exact(x, torch.zeros_like(t))
    np.testing.assert_allclose(v0.numpy(), exact.boundary(x).numpy(), atol=1e-6)


@pytest.mark.parametrize("mutate,message", [
    (lambda s: {k.replace("net.net.", "layers."): v for k, v in s.items()},
     "unexpected key 'layers.0.0.weight'"),
    (lambda s: {k: v for k, v in s.items() if k != "net.net.2.0.bias"},
     "missing key net.net.2.0.bias"),
    (lambda s: _deepreach_state(n_in=7), r"takes \(7,\) inputs but air3d needs 4"),
    (lambda s: {**s, "net.net.2.0.weight": torch.zeros(WIDTH, WIDTH + 1)},
     r"net.net.2.0.weight is \(24, 25\)"),
    (lambda s: {}, "empty"),
])
def test_wrong_layouts_are_refused_naming_the_mismatch(tmp_path, mutate, message):
    torch.save(mutate(_deepreach_state()), tmp_path / "bad.pth")
    with pytest.raises(UsageError, match=message):
        neural.load_deepreach(tmp_path / "bad.pth", make_system("air3d"))


class _Payload:
    """Not a tensor: ``weights_only`` loading must refuse to unpickle it."""


def test_files_that_are_not_state_dicts_are_refused(tmp_path):
    system = make_system("air3d")
    (tmp_path / "text.pth").write_text("hello")
    torch.save({"net.net.0.0.weight": _Payload()}, tmp_path / "pickle.pth")
    for name in ("text.pth", "pickle.pth", "missing.pth"):
        with pytest.raises(UsageError, match=f"--checkpoint .*{name}"):
            neural.load_deepreach(tmp_path / name, system)


def test_native_and_deepreach_files_point_to_each_other(tmp_path):
    system = make_system("air3d")
    result = neural.train(system, neural.resolve_profile("ci", {"steps": "5"}), tmp_path)
    with pytest.raises(UsageError, match="use --checkpoint-format native"):
        neural.load_deepreach(tmp_path / "model.pt", system)
    torch.save(neural.to_deepreach_state_dict(result.model), tmp_path / "dr.pth")
    with pytest.raises(UsageError, match="--checkpoint-format deepreach"):
        neural.load_native(tmp_path / "dr.pth", system)


def test_horizon_beyond_the_time_range_is_refused(tmp_path):
    torch.save(_deepreach_state(), tmp_path / "ckpt.pth")
    system = make_system("air3d", {"horizon": "1.5"})
    with pytest.raises(UsageError, match=r"outside the checkpoint's time range \[0, 1.1\]"):
        neural.load_deepreach(tmp_path / "ckpt.pth", system)
