"""The layers import in one direction only, and no module imports itself round a circle.

core <- solvers (gridsolver, neural) <- harness <- evaluation <- reporting <- the command
line. Every import counts, those inside functions included: a lazy import is still a
dependency (the circle evaluation -> runners/grid -> runner -> evaluation was lazy).
The rooms inside a layer count as the layer (``reachbench.evaluation.scoring`` is
evaluation's); ``reachbench.harness.cluster`` is the one dask set-up, for the sweeps and
the evaluation's rollouts alike.
"""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("reachbench", "gridsolver", "neural")
#: The application layer: the command line and the one module that wires the stages.
TOP = {"reachbench", "reachbench.cli", "reachbench.cli.run", "reachbench.cli.folders",
       "reachbench.cli.systems", "reachbench.cli.card", "reachbench.cli.__main__",
       "reachbench.pipeline", "reachbench.api"}
LAYERS = {"reachbench.core": 0, "gridsolver": 1, "neural": 1, "reachbench.harness": 2,
          "reachbench.evaluation": 3, "reachbench.reporting": 4, "reachbench.sweeps": 5}
SOLVER_RUNNERS = {"gridsolver": "reachbench.harness.runners.grid",
                  "neural": "reachbench.harness.runners.neural"}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (ROOT / pkg).rglob("*.py"):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if not node.level:
        return node.module or ""
    is_pkg = MODULES[module].name == "__init__.py"
    base = module.split(".")
    base = base if is_pkg else base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str) -> set[str]:
    """Every in-project module ``module`` imports (a package means its ``__init__``)."""
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            names = [f"{target}.{a.name}" if f"{target}.{a.name}" in MODULES else target
                     for a in node.names]
        else:
            continue
        for name in names:
            while name and name not in MODULES:  # import a.b.c of an attribute: module a.b
                name = name.rpartition(".")[0]
            if name and name != module:
                found.add(name)
    return found


GRAPH = {m: _imports(m) for m in MODULES}


def _layer(module: str) -> tuple[str, int]:
    if module in TOP:
        return "top", 5
    for prefix in sorted(LAYERS, key=len, reverse=True):
        if module == prefix or module.startswith(prefix + "."):
            return prefix, LAYERS[prefix]
    raise AssertionError(f"{module} belongs to no layer; place it in one of {sorted(LAYERS)}")


def _check_layers(module: str, targets) -> None:
    """Fail on an import of ``module`` that points up the layers or reaches into a solver."""
    here, level = _layer(module)
    for target in targets:
        there, target_level = _layer(target)
        assert target_level <= level, f"{module} ({here}) imports {target} ({there}), a layer above"
        if level == 1 and target_level == 1:
            assert here == there, f"solver {module} imports the other solver {target}"
        if there in SOLVER_RUNNERS and here != there:
            assert module == SOLVER_RUNNERS[there], (
                f"{module} imports the solver {target}; only its runner "
                f"{SOLVER_RUNNERS[there]} may")


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_point_down_the_layers(module):
    _check_layers(module, GRAPH[module])


@pytest.mark.parametrize("module, target", [
    ("reachbench.core.value", "reachbench.evaluation.scoring.metrics"),
    ("reachbench.harness.cluster", "reachbench.evaluation.distributed.pool"),
    ("reachbench.evaluation.rollouts.simulation", "reachbench.reporting.report"),
    ("reachbench.evaluation.certify.controller", "reachbench.sweeps.engine"),
    ("reachbench.harness.references", "gridsolver.solver"),
])
def test_the_checker_fails_on_an_upward_import(module, target):
    """Guard the guard: a synthetic import up the layers (or into a solver) is refused,
    from the evaluation's rooms as from any module."""
    assert module in MODULES and target in MODULES
    with pytest.raises(AssertionError, match="a layer above|only its runner"):
        _check_layers(module, {target})


def test_one_dask_set_up_serves_the_sweeps_and_the_rollouts():
    assert _layer("reachbench.harness.cluster") == ("reachbench.harness", 2)
    for user in ("reachbench.sweeps.engine", "reachbench.evaluation.distributed.pool"):
        assert "reachbench.harness.cluster" in GRAPH[user], user


def test_no_import_circles():
    state: dict[str, int] = {}  # 1: on the path, 2: done
    path: list[str] = []

    def visit(m):
        state[m] = 1
        path.append(m)
        for t in sorted(GRAPH[m]):
            if state.get(t) == 1:
                circle = path[path.index(t):] + [t]
                raise AssertionError("import circle: " + " -> ".join(circle))
            if t not in state:
                visit(t)
        path.pop()
        state[m] = 2

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_the_checker_sees_lazy_imports():
    """Guard the guard: the runner's lazy import of its solver is in the graph."""
    assert "gridsolver" in GRAPH["reachbench.harness.runners.grid"] or any(
        t.startswith("gridsolver") for t in GRAPH["reachbench.harness.runners.grid"])
    assert "reachbench.evaluation.stage" in GRAPH["reachbench.pipeline"]
