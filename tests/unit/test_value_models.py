"""Every value model declares its `outside` rule, and its defaults are that rule (issue 25).

The rule each class declares is the one its callers got before the declaration: a grid
solution and a network say nothing beyond their box (NaN), a projection, a bound, a
nested pair and the rollouts' fast fields answer there (clamp). Gradients always clamp.
"""

import ast
import importlib
import inspect
from pathlib import Path

import numpy as np
import pytest

from reachbench.core.grid import Grid
from reachbench.core.models import OUTSIDE_RULES, AbstractValueModel
from reachbench.core.value import ValueFunction

ROOT = Path(__file__).resolve().parents[2]
#: What each class gave a caller that named no rule, before the rule was declared.
BEFORE = {"ValueFunction": "nan", "NeuralValue": "nan", "ProjectedValue": "clamp",
          "BoundValue": "clamp", "NestedValue": "clamp", "GridGradient": "clamp",
          "NestedGradient": "clamp", "_FastLow": "clamp", "Recentred": None, "AsIs": None}


def _value_model_classes() -> dict[str, str]:
    """``class name -> module`` of every class in the tree that defines both ``value`` and
    ``gradient`` (found by reading the source, so that none is missed for being unimported)."""
    found = {}
    for pkg in ("reachbench", "neural", "gridsolver"):
        for path in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(path.read_text(encoding="utf-8"))
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef):
                    methods = {n.name for n in node.body if isinstance(n, ast.FunctionDef)}
                    if {"value", "gradient"} <= methods:
                        found[node.name] = module
    found.pop("AbstractValueModel")
    return found


CLASSES = _value_model_classes()


def test_the_scan_finds_the_known_value_models():
    assert set(CLASSES) == set(BEFORE), sorted(CLASSES)


@pytest.mark.parametrize("name", sorted(BEFORE))
def test_each_value_model_declares_the_rule_its_callers_got(name):
    if name == "NeuralValue":
        pytest.importorskip("torch")
    cls = getattr(importlib.import_module(CLASSES[name]), name)
    assert issubclass(cls, AbstractValueModel)
    assert "outside" in vars(cls), f"{name} states no rule of its own"
    rule = inspect.getattr_static(cls, "outside")
    if BEFORE[name] is None:  # a wrapper: its model's rule
        assert isinstance(rule, property)
        return
    assert rule == BEFORE[name] and rule in OUTSIDE_RULES
    for method, default in (("value", rule), ("gradient", "clamp")):
        params = inspect.signature(getattr(cls, method)).parameters
        if "outside" in params:
            assert params["outside"].default == default, (name, method)


def test_a_class_without_a_rule_is_refused():
    with pytest.raises(TypeError, match="outside"):
        class Silent(AbstractValueModel):  # noqa: F841 - defining it is the test
            def value(self, x, tau):
                return x[..., 0]

            def gradient(self, x, tau):
                return x


def test_the_fast_grid_field_answers_outside_by_its_declared_rule():
    from reachbench.evaluation.rollouts.fields import GridGradient

    grid = Grid((-1.0, -1.0), (1.0, 1.0), (11, 11), (False, False))
    x, y = grid.components(sparse=False)
    vf = ValueFunction(np.stack([x + 2 * y, x * y]), np.array([0.0, 1.0]), grid)
    far = np.array([[1.5, 0.2], [-3.0, -0.4], [0.3, 0.1]])
    fast = GridGradient(vf)
    assert np.allclose(fast.value(far, 0.4), vf.value(far, 0.4, outside=fast.outside))
    assert np.isnan(vf.value(far, 0.4)[:2]).all()  # the grid's own rule: no value there
    assert np.allclose(fast.gradient(far, 0.4), vf.gradient(far, 0.4))


def test_recentring_answers_with_its_models_rule():
    from reachbench.core.systems import make_system
    from reachbench.evaluation.rollouts.recentring import Recentred

    grid = Grid.for_system(make_system("integrator2d"), 5)
    vf = ValueFunction(np.zeros((1, *grid.shape)), np.array([0.0]), grid)
    assert Recentred(vf, make_system("integrator2d")).outside == "nan"
