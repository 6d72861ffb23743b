"""Scenarios: a network (signalized and unsignalized variants from one source), a demand
table, the controlled intersections, and metadata. Found by name or by folder path.

On-disk format: a folder with ``scenario.json`` naming ``signalized_net``,
``unsignalized_net``, ``demand`` (CSV) and ``controlled`` (junction ids), plus
provenance, licence and defaults. Built-in: ``colorado_springs`` and ``grid-RxC``.
"""
from __future__ import annotations

import copy
import json
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

from .demand import DemandTable
from .network.intersections import Intersections, build_intersections
from .network.netxml import NetworkError
from .network.lanegraph import LaneGraph, load_lane_graph
from .network.routes import CompiledRoutes, compile_routes

VARIANTS = ("signalized", "unsignalized")
_GRID = re.compile(r"^grid-(\d+)x(\d+)$")
#: name or path -> the scenario loaded once per process; never handed out (see shared_scenario)
_LOADED: dict[str, "Scenario"] = {}


class ScenarioError(ValueError):
    """An unknown scenario name or a malformed scenario folder."""


@dataclass(eq=False)
class Scenario:
    name: str
    folder: Path
    description: str
    nets: dict[str, Path]
    demand: DemandTable
    controlled: tuple[str, ...]
    metadata: dict = field(default_factory=dict)
    defaults: dict = field(default_factory=dict)

    @property
    def kept_signals(self) -> tuple[str, ...]:
        """Controlled intersections that keep their traffic lights in the unsignalized
        variant (``kept_signals`` in scenario.json; see ``narl scenario keep-signals``):
        there the signals run in every junction mode and RVs are not asked."""
        return tuple(self.metadata.get("kept_signals", ()))

    def net_path(self, variant: str = "signalized") -> Path:
        if variant not in VARIANTS:
            raise ScenarioError(f"unknown network variant {variant!r}; expected one of {VARIANTS}")
        return self.nets[variant]

    def lane_graph(self, variant: str = "signalized") -> LaneGraph:
        return self._graphs(variant)[0]

    def intersections(self, variant: str = "signalized") -> Intersections:
        return self._graphs(variant)[1]

    def routes(self, variant: str = "signalized") -> CompiledRoutes:
        return self._graphs(variant)[2]

    def _graphs(self, variant: str):
        cache = self.__dict__.setdefault("_compiled", {})
        if variant not in cache:
            net = self.net_path(variant)
            graph = load_lane_graph(net)
            if graph.source != str(net):
                # the compile cache is keyed by content: a graph compiled from another folder's
                # identical file names that file; errors must name this scenario's own
                graph = replace(graph, source=str(net))
            ids = self.controlled
            mapping = self.metadata.get("unsignalized_junction_ids") if variant == "unsignalized" else None
            if mapping:
                ids = tuple(mapping.get(c, c) for c in ids)
            known = graph.junction_index()
            missing = [c for c in ids if c not in known]
            if missing:
                raise ScenarioError(f"{self._where()}: controlled intersections not in {net}: {missing}")
            kept = ()
            if variant == "unsignalized":  # a partly signalized scenario: these keep their lights
                kept = tuple(mapping.get(c, c) if mapping else c for c in self.kept_signals)
            try:
                inter = build_intersections(graph, ids, kept)
            except NetworkError as exc:
                raise ScenarioError(f"{self._where()}: {exc}") from None
            routes = compile_routes(graph, inter, self.demand.routes, self.demand.route_ids)
            cache[variant] = (graph, inter, routes)
        return cache[variant]

    def _where(self):
        """What an error names: the scenario.json, or the name of a scenario without one."""
        return self.folder / "scenario.json" if (self.folder / "scenario.json").is_file() else self.name

    @classmethod
    def from_net(cls, net: str | Path, demand: DemandTable, controlled=(), unsignalized_net: str | Path | None = None,
                 name: str = "custom") -> "Scenario":
        """A scenario from a net file (and optionally its unsignalized twin), for tests and scripts."""
        net = Path(net)
        nets = {"signalized": net, "unsignalized": Path(unsignalized_net) if unsignalized_net else net}
        return cls(name=name, folder=net.parent, description="", nets=nets, demand=demand, controlled=tuple(controlled))

    def validate(self) -> None:
        """Compile both variants: every route connected, every controlled id present."""
        for v in VARIANTS:
            self._graphs(v)


def builtin_dir() -> Path:
    from . import scenarios as _pkg  # the scenarios/ folder, installed as narl_highway.scenarios

    return Path(_pkg.__file__).parent


def known_scenarios() -> list[str]:
    from .scenarios.suite import GENERATED, committed_names

    names = sorted(p.parent.name for p in builtin_dir().glob("*/scenario.json"))
    return names + committed_names() + list(GENERATED) + ["grid-RxC (e.g. grid-3x3)"]


def grid_size(name: str) -> tuple[int, int] | None:
    """``(rows, cols)`` of a ``grid-RxC`` name; None for any other name."""
    m = _GRID.match(str(name))
    return (int(m.group(1)), int(m.group(2))) if m else None


def _generated(name: str) -> bool:
    from .scenarios.suite import GENERATED

    return name in GENERATED


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a scenario by built-in name (``colorado_springs``, ``grid-3x3``, a suite name such as
    ``cologne8`` or ``spider-4x3``: see :mod:`narl_highway.scenarios.suite`) or folder path."""
    text = str(name_or_path)
    grid = grid_size(text)
    if grid:
        from .scenarios import ensure_grid

        folder = ensure_grid(*grid)
    elif (builtin_dir() / text / "scenario.json").exists():
        folder = builtin_dir() / text
    elif (builtin_dir() / "suite" / text / "scenario.json").exists():  # scenarios/suite/<name>
        folder = builtin_dir() / "suite" / text
    elif _generated(text):
        from .scenarios.suite import ensure_generated

        folder = ensure_generated(text)
    elif Path(text).is_dir() or Path(text).name == "scenario.json":
        folder = Path(text) if Path(text).is_dir() else Path(text).parent
    else:
        raise ScenarioError(f"unknown scenario {text!r}; known: {', '.join(known_scenarios())}, or a folder path")
    return read_scenario_folder(folder)


def shared_scenario(name_or_path: str | Path, variant: str | None = None) -> Scenario:
    """:func:`load_scenario`, loaded (and with ``variant``, compiled) once per process: every
    call returns its own deep copy of that one, so callers share no state (an env that
    changes its scenario's arrays changes only its own). A copy costs milliseconds;
    compiling Colorado's variant a third of a second."""
    key = str(name_or_path)
    if key not in _LOADED:
        _LOADED[key] = load_scenario(key)
    if variant is not None:
        _LOADED[key]._graphs(variant)
    return copy.deepcopy(_LOADED[key])


def read_scenario_folder(folder: Path) -> Scenario:
    meta_path = folder / "scenario.json"
    if not meta_path.exists():
        raise ScenarioError(f"{folder}: no scenario.json")
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ScenarioError(f"{meta_path}: invalid JSON ({exc})") from None
    _check_schema(meta, meta_path)
    nets = {"signalized": folder / meta["signalized_net"], "unsignalized": folder / meta["unsignalized_net"]}
    return Scenario(
        name=meta.get("name", folder.name), folder=folder, description=meta.get("description", ""),
        nets=nets, demand=DemandTable.read_csv(folder / meta["demand"]), controlled=tuple(meta["controlled"]),
        metadata=meta, defaults=meta.get("defaults", {}),
    )


#: The keys of ``scenario.json`` that the code reads: key -> (required, what it must be,
#: test). Other keys (provenance, licence, checks) are documentation and are not checked.
_SCHEMA = {
    "signalized_net": (True, "a file name (string)", lambda v: isinstance(v, str) and v != ""),
    "unsignalized_net": (True, "a file name (string)", lambda v: isinstance(v, str) and v != ""),
    "demand": (True, "a file name (string)", lambda v: isinstance(v, str) and v != ""),
    # a bare string would be split into letters by tuple(): a list is required
    "controlled": (True, "a list of junction ids (strings)",
                   lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)),
    "name": (False, "a string", lambda v: isinstance(v, str)),
    "description": (False, "a string", lambda v: isinstance(v, str)),
    "defaults": (False, "an object", lambda v: isinstance(v, dict)),
    "kept_signals": (False, "a list of controlled junction ids (strings)",
                     lambda v: isinstance(v, list) and all(isinstance(x, str) for x in v)),
    "unsignalized_junction_ids": (False, "an object mapping junction ids to junction ids (strings)",
                                  lambda v: isinstance(v, dict) and all(isinstance(x, str) for x in v.values())),
}


def _check_schema(meta, meta_path: Path) -> None:
    """A :class:`ScenarioError` naming the file and the key for a missing or mistyped key."""
    if not isinstance(meta, dict):
        raise ScenarioError(f"{meta_path}: expected a JSON object with keys {', '.join(k for k, v in _SCHEMA.items() if v[0])}, "
                            f"got {type(meta).__name__}")
    for key, (required, what, ok) in _SCHEMA.items():
        if key not in meta:
            if required:
                raise ScenarioError(f"{meta_path}: missing key {key!r} ({what})")
        elif not ok(meta[key]):
            raise ScenarioError(f"{meta_path}: key {key!r} must be {what}, got {json.dumps(meta[key])[:80]}")
