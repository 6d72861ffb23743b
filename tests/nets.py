"""Small SUMO nets built with netgenerate/netconvert for tests."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np

from narl_highway.demand import DemandTable
from narl_highway.scenario import Scenario


def _tool(name: str) -> str:
    exe = shutil.which(name)
    if exe is None:
        import sumo  # the eclipse-sumo wheel

        exe = str(Path(sumo.SUMO_HOME) / "bin" / name)
    return exe


def straight_road(tmp: Path, segments: int = 3, length: float = 400.0, speed: float = 15.0, lanes: int = 1) -> Path:
    """A one-way chain of ``segments`` edges A0->B0->C0..., priority junctions between."""
    out = tmp / f"road{segments}.net.xml"
    subprocess.run([_tool("netgenerate"), "--grid", "--grid.x-number", str(segments + 1), "--grid.y-number", "1",
                    "--grid.length", str(length), "--default.lanenumber", str(lanes), "--default.speed", str(speed),
                    "--no-turnarounds", "true", "-o", str(out)], check=True, capture_output=True)
    return out


def cross(tmp: Path, tls: bool, arm: float = 200.0, speed: float = 13.89, red_for: str | None = None,
          lanes: int = 1) -> Path:
    """A single 4-way intersection (node B1) with 200 m arms of ``lanes`` lanes; with or without a signal."""
    out = tmp / f"cross_{'tls' if tls else 'prio'}{'' if lanes == 1 else f'_{lanes}l'}.net.xml"
    args = [_tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", str(arm), "--default.speed", str(speed),
            "--no-turnarounds", "true", "--default.lanenumber", str(lanes), "-o", str(out)]
    if tls:
        args += ["--tls.set", "B1", "--tls.default-type", "static"]
    subprocess.run(args, check=True, capture_output=True)
    return out


def single_route_demand(routes: list[list[str]], rate: float = 0.1) -> DemandTable:
    return DemandTable(tuple(f"r{i}" for i in range(len(routes))), tuple(tuple(r) for r in routes),
                       np.full(len(routes), rate))


def cross_scenario(tmp: Path, rate: float = 0.08) -> Scenario:
    sig = cross(tmp, tls=True)
    prio = cross(tmp, tls=False)
    routes = [["A1B1", "B1C1"], ["C1B1", "B1A1"], ["B0B1", "B1B2"], ["B2B1", "B1B0"],
              ["A1B1", "B1B2"], ["B0B1", "B1A1"], ["C1B1", "B1B0"], ["B2B1", "B1C1"]]
    return Scenario.from_net(sig, single_route_demand(routes, rate), controlled=["B1"], unsignalized_net=prio, name="cross")


def set_program(net: Path, states: list[tuple[float, str]]) -> None:
    """Replace the phases of the (single) tlLogic in ``net``."""
    text = net.read_text()
    phases = "".join(f'        <phase duration="{d}" state="{s}"/>\n' for d, s in states)
    text = re.sub(r"(<tlLogic[^>]*>\n)(.*?)(\s*</tlLogic>)", lambda m: m.group(1) + phases.rstrip("\n") + m.group(3),
                  text, flags=re.S)
    net.write_text(text)


def all_green_cross(tmp: Path, pairs: int = 5, headway: float = 8.0, lag: float = 0.0, speed: float = 13.89):
    """The signalized cross with a plan that gives every link a major green (``G``) at
    once, so the foe streams west->east and south->north both have ``G``: ``pairs``
    vehicles on each, every ``headway`` s, the south->north one ``lag`` s after its
    west->east one (same arm lengths: with ``lag`` 0 each pair meets at the crossing;
    with 1 s at a ``speed`` of 5 m/s the south->north vehicle reaches its line while its
    foe is inside, short of the crossing). Returns (scenario, departures); vehicle ``2 k`` goes west->east,
    ``2 k + 1`` south->north."""
    from narl_highway.demand import Departures

    net = cross(tmp, tls=True, speed=speed)
    set_program(net, [(600, "G" * 12)])
    demand = single_route_demand([["A1B1", "B1C1"], ["B0B1", "B1B2"]])
    sc = Scenario.from_net(net, demand, controlled=["B1"], name="all-green cross")
    times = np.repeat(np.arange(pairs) * headway, 2) + np.tile([0.0, lag], pairs)
    dep = Departures(times, np.tile(np.array([0, 1], np.int32), pairs), np.zeros(2 * pairs, bool),
                     demand.routes, demand.route_ids, 120.0)
    return sc, dep


def junction_entry_times(eng) -> np.ndarray:
    """Run ``eng`` to the end; the time each vehicle was first seen on an internal lane
    (NaN if never)."""
    entered = np.full(len(eng.depart_time), np.nan)
    while not eng.done:
        eng.step()
        act = eng.active
        inside = act[eng.graph.lane_internal[eng.lane[act]]]
        new = inside[np.isnan(entered[inside])]
        entered[new] = eng.time
    return entered


def merge_net(tmp: Path, kind: str, speed: float = 13.89) -> Path:
    """Two streams onto one lane. ``"parallel"``: a 2-lane road ``ab`` (500 m), 2-lane
    ``bc`` (350 m), then the 1-lane ``cd`` that only one lane of ``bc`` connects to (netconvert
    keeps the left one): vehicles use both lanes of ``ab`` (both lead on for the whole
    strategic look-ahead) and all take that lane at junction b (the other does not lead
    on), over parallel links that are not foes, so only the engine's merge leaders order them. ``"y"``: the 1-lane
    ``ab`` and ``db`` joining into the 1-lane ``bc`` at a priority junction."""
    if kind == "parallel":
        nodes = {"a": (0, 0), "b": (500, 0), "c": (850, 0), "d": (1200, 0)}
        edges = [("ab", "a", "b", 2), ("bc", "b", "c", 2), ("cd", "c", "d", 1)]
    elif kind == "y":
        nodes = {"a": (0, 0), "b": (400, 0), "c": (800, 0), "d": (0, 60)}
        edges = [("ab", "a", "b", 1), ("db", "d", "b", 1), ("bc", "b", "c", 1)]
    else:
        raise ValueError(f"merge_net: unknown kind {kind!r}")
    return _netconvert(tmp, kind, nodes, [(e, f, t, n, 1) for e, f, t, n in edges], speed)


def _netconvert(tmp: Path, name: str, nodes: dict, edges: list, speed: float) -> Path:
    """``tmp/name.net.xml`` from priority ``nodes`` {id: (x, y)} and ``edges`` [(id, from, to,
    lanes, priority)], all at ``speed``, with netconvert (no turnarounds)."""
    nod = tmp / f"{name}.nod.xml"
    edg = tmp / f"{name}.edg.xml"
    nod.write_text("<nodes>" + "".join(f'<node id="{n}" x="{x}" y="{y}" type="priority"/>'
                                       for n, (x, y) in nodes.items()) + "</nodes>")
    edg.write_text("<edges>" + "".join(f'<edge id="{e}" from="{f}" to="{t}" numLanes="{n}" speed="{speed}" '
                                       f'priority="{p}"/>' for e, f, t, n, p in edges) + "</edges>")
    out = tmp / f"{name}.net.xml"
    subprocess.run([_tool("netconvert"), "--node-files", str(nod), "--edge-files", str(edg), "--no-turnarounds", "true",
                    "-o", str(out)], check=True, capture_output=True)
    return out


def priority_cross(tmp: Path, minor_arm: float = 400.0, major_arm: float = 300.0) -> Path:
    """A 4-arm priority junction C: a two-way major road W-C-E (priority 3) and a one-way
    minor road S-C-N (priority 1; CS leads back south for the major left turns); 1 lane each."""
    nodes = {"W": (-major_arm, 0), "C": (0, 0), "E": (major_arm, 0), "S": (0, -minor_arm), "N": (0, 200)}
    edges = [("WC", "W", "C", 1, 3), ("CE", "C", "E", 1, 3), ("EC", "E", "C", 1, 3), ("CW", "C", "W", 1, 3),
             ("SC", "S", "C", 1, 1), ("CN", "C", "N", 1, 1), ("CS", "C", "S", 1, 1)]
    return _netconvert(tmp, "pcross", nodes, edges, 13.89)
