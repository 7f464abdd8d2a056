"""The system and gradient fields of a verification as plain data, for rollouts on other workers.

:func:`pack` turns the objects a rollout needs (the system, the controller's field, the
disturbance's field) into a graph of plain entries -- dicts, lists, strings, numbers and
numpy arrays -- and :func:`unpack` rebuilds the same objects from it in a worker
process. No object of the run is pickled, and nothing a user handed over (a file, a
module) travels: a worker re-creates a system from its name or spec and parameters
(:func:`reachbench.core.systems.make_system`), a user's DeepReach class adapted with
``--dynamics`` from its file, class name, constructor arguments and source digest (the
worker imports that ``dynamics.py`` as the lead process did, the checkout's root
importable during the import only, and refuses another source), a grid value function
from its arrays, a network from its :class:`neural.network.forms.ModelSpec` (or, read
through a user's class, its layers) and weights, and projections by their name from the
system they belong to. Shared objects stay shared (the rollouts compare
fields by identity: the grid's own controller against the grid reference).

What a worker runs with them is in :mod:`reachbench.evaluation.distributed.worker`.

What cannot be described so -- a model handed over in Python (a torch module of the
user's or a callable), a system instance that came by no name -- is refused with one
line before any rollout is shipped.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from reachbench.core.errors import UsageError

__all__ = ["kinds", "pack", "rebuildable", "unpack"]

#: Bumped when the layout of a node changes; a worker refuses another format.
FORMAT = 1


def pack(system, *fields) -> dict[str, Any]:
    """``system`` and ``fields`` as plain data (see the module docstring).

    Parameters
    ----------
    system : AbstractSystem
        The run's system: the one whose projections and bounds the fields use.
    *fields : object
        Value functions, networks (:class:`neural.NeuralValue`) and their wrappers.

    Returns
    -------
    dict
        ``{"format", "version", "nodes", "roots"}``: ``roots[0]`` is the system,
        ``roots[1:]`` the fields, each an index into ``nodes``.

    Raises
    ------
    UsageError
        For an object that cannot be rebuilt on a worker from plain data.
    """
    packer = _Packer(system)
    roots = [packer.add(system)] + [packer.add(f) for f in fields]
    return {"format": FORMAT, "version": _version(), "nodes": packer.nodes, "roots": roots}


def unpack(payload: dict[str, Any]) -> list[Any]:
    """The objects of :func:`pack`, rebuilt: ``[system, *fields]``.

    Raises
    ------
    RuntimeError
        When this process runs another reachbench version or another packing format,
        or an outside system's source differs from the one packed.
    """
    here = _version()
    if payload.get("format") != FORMAT or payload.get("version") != here:
        raise RuntimeError(f"rollout worker: packed by reachbench {payload.get('version')} "
                           f"(format {payload.get('format')}), this worker runs {here} "
                           f"(format {FORMAT}); install the same version")
    nodes, built = payload["nodes"], {}

    def get(i: int) -> Any:
        if i not in built:
            built[i] = _build(nodes[i], get)
        return built[i]

    return [get(i) for i in payload["roots"]]


def _version() -> str:
    """The installed reachbench's version (the package itself is a layer above)."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("reachbench")
    except PackageNotFoundError:
        return "unknown"


def kinds(payload: dict[str, Any]) -> set[str]:
    """The kinds of node in ``payload`` (``"grid"``, ``"neural"``, ...)."""
    return {node["kind"] for node in payload["nodes"]}


class _Packer:
    def __init__(self, system) -> None:
        self.system = system
        self.nodes: list[dict[str, Any]] = []
        self.memo: dict[int, int] = {}
        self.keep: list[Any] = []  # the packed objects stay alive: their ids stay unique

    def add(self, obj: Any) -> int:
        if id(obj) in self.memo:
            return self.memo[id(obj)]
        node = self._node(obj)
        self.nodes.append(node)
        self.keep.append(obj)
        self.memo[id(obj)] = len(self.nodes) - 1
        return self.memo[id(obj)]

    def _node(self, obj: Any) -> dict[str, Any]:
        from reachbench.core.bounds import BoundValue
        from reachbench.core.nested import NestedValue
        from reachbench.core.projection import ProjectedValue
        from reachbench.core.systems import AbstractSystem
        from reachbench.core.value import ValueFunction
        from reachbench.evaluation.rollouts.query import AsIs
        from reachbench.evaluation.rollouts.recentring import Recentred

        if isinstance(obj, AbstractSystem):
            return _system_node(obj)
        if type(obj) is ValueFunction:
            return {"kind": "grid", "values": np.asarray(obj.values), "times": obj.times,
                    "grid": obj.grid.to_dict()}
        if type(obj) is NestedValue:
            return {"kind": "nested", "inner": self.add(obj.inner), "outer": self.add(obj.outer)}
        if type(obj) is ProjectedValue:
            return {"kind": "projected", "low": self.add(obj.low),
                    "owner": self.add(self.system), "projection": _projection_name(
                        self.system, obj.projection)}
        if type(obj) is BoundValue:
            return {"kind": "bound", "members": [self.add(m) for m in obj.members],
                    "side": obj.side, "names": list(obj.names)}
        if type(obj) is Recentred:
            return {"kind": "recentred", "model": self.add(obj.model),
                    "system": self.add(obj.system)}
        if type(obj) is AsIs:
            return {"kind": "raw", "model": self.add(obj.model)}
        if type(obj).__name__ == "NeuralValue" and type(obj).__module__ == "neural.inference":
            return self._neural(obj)
        raise UsageError(f"--scheduler/--rollout-workers: a {type(obj).__name__} cannot be sent "
                         "to dask workers as plain data (a model handed over in Python is "
                         "verified in this process); drop the option")

    def _neural(self, nv) -> dict[str, Any]:
        from reachbench.harness.runners.neural import plain_network

        node = plain_network(nv)
        if node is None:
            raise UsageError(f"--scheduler/--rollout-workers: the network is a "
                             f"{type(nv.model).__name__}, not a reachbench model, so workers "
                             "cannot rebuild it from its weights; drop the option")
        return {"kind": "neural", "system": self.add(nv.model.system), **node}


def _system_node(system) -> dict[str, Any]:
    from reachbench.core.systems import external, system_spec
    from reachbench.harness.runners.neural import plain_system

    spec = system_spec(system)
    adapted = plain_system(system) if spec is None else None
    if adapted is not None:  # a user's DeepReach class: re-created from its file and options
        return {"kind": "adapted", "spec": adapted}
    if spec is None:
        raise UsageError(f"--scheduler/--rollout-workers: system {system.name!r} came by no "
                         "name or spec (an instance handed over in Python), so workers cannot "
                         "re-create it; give it as FILE.py:CLASS or MODULE:CLASS, or drop the "
                         "option")
    node = {"kind": "system", "spec": spec, "parameters": system.parameters(), "source": None}
    if spec != system.name:  # from outside the package: the workers must run the same code
        node["source"] = _source_digest(external.module_source(type(system)))
    return node


def rebuildable(system) -> bool:
    """Whether workers can re-create ``system``: it came by a name or spec, or it is a
    user's DeepReach class adapted with ``--dynamics``."""
    from reachbench.core.systems import system_spec
    from reachbench.harness.runners.neural import plain_system

    return system_spec(system) is not None or plain_system(system) is not None


def _source_digest(path: str | None) -> str | None:
    from reachbench.harness.cluster import file_digest

    return None if path is None else file_digest(path)


def _projections(system) -> list[Any]:
    found = list(system.projections().values())
    for bound in system.bounds().values():
        found.extend(bound.members)
    return found


def _projection_name(system, projection) -> str:
    """The name that finds ``projection`` again among ``system``'s projections and bounds."""
    same = [p for p in _projections(system) if p.name == projection.name]
    if len(same) != 1 or not (same[0] == projection or (
            type(same[0]) is type(projection) and same[0].system == projection.system)):
        raise UsageError(f"--scheduler/--rollout-workers: the projection {projection.name!r} "
                         f"is not one of {system.name}'s own, so workers cannot rebuild it; "
                         "drop the option")
    return projection.name


def _build(node: dict[str, Any], get) -> Any:
    kind = node["kind"]
    if kind == "system":
        return _build_system(node)
    if kind == "adapted":
        from reachbench.harness.runners.neural import system_from_plain

        return system_from_plain(node["spec"])
    if kind == "grid":
        from reachbench.core.grid import Grid
        from reachbench.core.value import ValueFunction

        g = node["grid"]
        grid = Grid(tuple(g["lo"]), tuple(g["hi"]), tuple(g["shape"]), tuple(g["periodic"]))
        return ValueFunction(node["values"], node["times"], grid)
    if kind == "nested":
        from reachbench.core.nested import NestedValue

        return NestedValue(get(node["inner"]), get(node["outer"]))
    if kind == "projected":
        from reachbench.core.projection import ProjectedValue

        owner = get(node["owner"])
        (projection,) = [p for p in _projections(owner) if p.name == node["projection"]]
        return ProjectedValue(get(node["low"]), projection)
    if kind == "bound":
        from reachbench.core.bounds import BoundValue

        return BoundValue([get(m) for m in node["members"]], node["side"], node["names"])
    if kind == "recentred":
        from reachbench.evaluation.rollouts.recentring import Recentred

        return Recentred(get(node["model"]), get(node["system"]))
    if kind == "raw":
        from reachbench.evaluation.rollouts.query import AsIs

        return AsIs(get(node["model"]))
    if kind == "neural":
        return _build_neural(node, get)
    raise RuntimeError(f"rollout worker: unknown packed node {kind!r}")


def _build_system(node: dict[str, Any]) -> Any:
    from reachbench.core.systems import external, make_system

    system = make_system(node["spec"], node["parameters"])
    if node["source"] is not None:
        here = _source_digest(external.module_source(type(system)))
        if here != node["source"]:
            raise RuntimeError(f"rollout worker: the source of {node['spec']} differs from "
                               "the one the run loaded; give the workers the same file")
    return system


def _build_neural(node: dict[str, Any], get) -> Any:
    from reachbench.harness.runners.neural import network_from_plain

    return network_from_plain(node, get(node["system"]))
