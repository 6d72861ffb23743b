"""Import any SUMO network with its route files as a scenario folder.

    narl scenario import NET.net.xml[.gz] [ROUTES ...] --out DIR

writes, as the Colorado Springs builder does (that builder is a user of this module):

- ``signalized.net.xml.gz``: the net with every signal program made pre-timed
  (:func:`make_static`: ``type="actuated"`` -> ``"static"``, ``minDur``/``maxDur``
  dropped, durations kept), round-tripped through ``netconvert``;
- ``unsignalized.net.xml.gz``: ``netconvert --tls.discard-loaded true`` of the unmodified
  net (right of way from the priority rules);
- ``demand.csv``: the distinct routes of the route files (:func:`narl_highway.demand.read_sumo_demand`:
  routed vehicles, route definitions, flows, trips routed on the net), rate = expected
  vehicles / period (the files' departure span, or ``period``);
- ``scenario.json``: the controlled intersections (by default the signalized junctions
  whose vehicle streams cross; the others are listed with the reason), the checks made,
  and provenance (source files with sha256, the command, tool versions, the licence).

The same checks as the Colorado builder: both variants keep the source's junction ids,
edge ids and lane-to-lane connections, the signalized one has the source's programs (all
static), the unsignalized one has no traffic light, and every route is connected in
both. Reproducible (SUMO's time stamp removed, gzip without a time) and atomic (built in
a temporary folder renamed into place). Lives beside the other builders because it uses
their SUMO helpers (:mod:`._tools`) and is what they are built on.
"""
from __future__ import annotations

import gzip
import json
import re
import shutil
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import numpy as np

from narl_highway.demand import DemandTable, RouteFileDemand, read_sumo_demand

from ._tools import (
    count_warnings, read_net, read_net_tables, staged_folder, route_problems, run_tool, sha256_file,
    sumo_version, write_normalized_gz,
)

IMPORTER_VERSION = 1
DEFAULTS = {"duration": 1500, "warmup": 500, "rv_rate": 0.6, "step_length": 1.0}
#: ``--controlled`` keywords (any other value is a comma-separated list of junction ids)
CONTROLLED_KEYWORDS = ("crossing", "all-signals", "all-priority")


class ScenarioImportError(ValueError):
    """Input that cannot be imported (names the file, the element or the junction)."""


# --------------------------------------------------------------------------------------
# The two variants
# --------------------------------------------------------------------------------------

_TLLOGIC_TAG = re.compile(r"<tlLogic\b[^>]*>")
_PHASE_TAG = re.compile(r"<phase\b[^>]*>")
_MINMAX = re.compile(r'\s+(?:minDur|maxDur)="[^"]*"')


def make_static(net_text: str) -> tuple[str, int, int]:
    """Return (text, programs changed to static, phases that lost minDur/maxDur).

    Textual edit of the tlLogic start tags and phase tags only: every other byte of the
    net stays as it was (so the netconvert round trip sees the source unchanged).
    """
    changed = 0

    def tl_sub(m: re.Match) -> str:
        nonlocal changed
        tag = m.group(0)
        new = re.sub(r'\btype="actuated"', 'type="static"', tag)
        changed += new != tag
        return new

    dropped = 0

    def ph_sub(m: re.Match) -> str:
        nonlocal dropped
        tag = m.group(0)
        new = _MINMAX.sub("", tag)
        dropped += new != tag
        return new

    text = _TLLOGIC_TAG.sub(tl_sub, net_text)
    text = _PHASE_TAG.sub(ph_sub, text)
    return text, changed, dropped


def tls_junctions(net) -> list[str]:
    """Junction ids of type traffic_light, in the net's order."""
    return [n.getID() for n in net.getNodes() if n.getType() == "traffic_light"]


def conn_set(net) -> set[tuple]:
    """Lane-to-lane connections of a sumolib net as (from edge, lane, to edge, lane, dir)."""
    out = set()
    for e in net.getEdges():
        for lane in e.getLanes():
            for c in lane.getOutgoing():
                out.add((e.getID(), lane.getIndex(), c.getTo().getID(), c.getToLane().getIndex(), c.getDirection()))
    return out


def check_sumo_net(path: Path) -> None:
    """A :class:`ScenarioImportError` unless ``path`` is a SUMO net (root element ``<net>``)."""
    path = Path(path)
    if not path.is_file():
        raise ScenarioImportError(f"{path}: no such network file")
    try:
        with (gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")) as fh:
            _, root = next(ET.iterparse(fh, events=("start",)))
    except (ET.ParseError, OSError, EOFError, StopIteration) as exc:
        raise ScenarioImportError(f"{path}: not a SUMO network (not readable as XML: {exc})") from None
    if root.tag != "net":
        raise ScenarioImportError(f"{path}: not a SUMO network (root element <{root.tag}>, expected <net>)")


def source_names(net_name: str) -> tuple[str, str]:
    """(name of the source copy, name of its static-program copy) inside the work folder.

    SUMO writes its input file names into the output's header comment, so these names
    are part of the output bytes: ``city.net.xml[.gz]`` -> ``city.net.xml``, ``city.static.net.xml``.
    """
    name = net_name[:-3] if net_name.endswith(".gz") else net_name
    stem = name[: -len(".net.xml")] if name.endswith(".net.xml") else Path(name).stem
    return name, f"{stem}.static.net.xml"


def build_variants(src_net: Path, work: Path, out: Path, log=lambda *a: None, tag: str = "import") -> dict:
    """Write ``signalized.net.xml.gz`` and ``unsignalized.net.xml.gz`` into ``out`` from
    ``src_net``, working in ``work``; return what was done (commands, counts, warnings)."""
    src_net = Path(src_net)
    name, static_name = source_names(src_net.name)
    if src_net.suffix == ".gz":
        with gzip.open(src_net, "rb") as fh:
            (work / name).write_bytes(fh.read())
    else:
        shutil.copyfile(src_net, work / name)
    static_text, n_static, n_minmax = make_static((work / name).read_text(encoding="utf-8"))
    (work / static_name).write_text(static_text, encoding="utf-8")
    cmd_sig = ["netconvert", "-s", static_name, "-o", "signalized.net.xml"]
    cmd_uns = ["netconvert", "-s", name, "--tls.discard-loaded", "true", "-o", "unsignalized.net.xml"]
    log(f"[{tag}]", " ".join(cmd_sig))
    out_sig = run_tool(cmd_sig, work)
    log(f"[{tag}]", " ".join(cmd_uns))
    out_uns = run_tool(cmd_uns, work)
    fallback = []
    if _has_tllogic(work / "unsignalized.net.xml"):
        fallback = _unsignalize_plain(name, work, log, tag)
        out_uns = run_tool(fallback[-1], work)
    write_normalized_gz(work / "signalized.net.xml", out / "signalized.net.xml.gz")
    write_normalized_gz(work / "unsignalized.net.xml", out / "unsignalized.net.xml.gz")
    return {
        "source_name": name, "static_name": static_name, "commands": [cmd_sig, cmd_uns],
        "unsignalized_fallback": fallback,
        "programs_made_static": n_static, "phases_minDur_maxDur_dropped": n_minmax,
        "netconvert_warnings": {"signalized": count_warnings(out_sig), "unsignalized": count_warnings(out_uns)},
    }


def _has_tllogic(net_xml: Path) -> bool:
    with open(net_xml, "rb") as fh:
        return any(el.tag == "tlLogic" for _, el in ET.iterparse(fh, events=("start",)))


def _unsignalize_plain(name: str, work: Path, log, tag: str) -> list[list[str]]:
    """Where ``--tls.discard-loaded`` leaves traffic lights (netconvert rebuilds a default
    program for a signalized junction with pedestrian crossings): write the net as plain
    XML, make every traffic_light node a priority node, and build it again from the plain
    files (the connections file keeps every lane-to-lane connection). Returns the commands;
    the last one is run by the caller."""
    cmd_plain = ["netconvert", "-s", name, "--tls.discard-loaded", "true", "--plain-output-prefix", "plain"]
    log(f"[{tag}]", "traffic lights left in the unsignalized variant; rebuilding it from plain XML:", " ".join(cmd_plain))
    run_tool(cmd_plain, work)
    nod = ET.parse(work / "plain.nod.xml")
    for node in nod.getroot().iter("node"):
        if node.get("type", "").startswith("traffic_light"):
            node.set("type", "priority")
            node.attrib.pop("tl", None)
    nod.write(work / "plain.nod.xml", encoding="UTF-8", xml_declaration=True)
    cmd_build = ["netconvert", "--node-files", "plain.nod.xml", "--edge-files", "plain.edg.xml",
                 "--connection-files", "plain.con.xml", "-o", "unsignalized.net.xml"]
    log(f"[{tag}]", " ".join(cmd_build))
    return [cmd_plain, ["edit: plain.nod.xml, every traffic_light node -> type=\"priority\" (tl attribute removed)"],
            cmd_build]


def verify(src_net: Path, sig_path: Path, uns_path: Path, demand: DemandTable, label: str = "scenario",
           extra_problems=None) -> dict:
    """Check both variants against the source net; raise RuntimeError listing the problems.

    ``extra_problems(ref) -> list[str]`` adds a builder's own checks on the source net."""
    problems: list[str] = []
    ref = read_net(src_net)
    sig = read_net(sig_path, withPrograms=True)
    uns = read_net(uns_path, withPrograms=True)
    signals = tls_junctions(ref)
    if extra_problems is not None:
        problems += extra_problems(ref)
    ref_ids = {n.getID() for n in ref.getNodes()}
    isolated = sorted(n.getID() for n in ref.getNodes() if not n.getIncoming() and not n.getOutgoing())
    ref_conns = conn_set(ref)
    for name, net in (("signalized", sig), ("unsignalized", uns)):
        ids = {n.getID() for n in net.getNodes()}
        if ids != ref_ids - set(isolated):
            problems.append(f"{name}: junction ids differ from the reference (beyond isolated nodes): "
                            f"missing {sorted(ref_ids - set(isolated) - ids)[:5]}, new {sorted(ids - ref_ids)[:5]}")
        if {e.getID() for e in net.getEdges()} != {e.getID() for e in ref.getEdges()}:
            problems.append(f"{name}: edge ids differ from the reference")
        if conn_set(net) != ref_conns:
            problems.append(f"{name}: lane-to-lane connections differ from the reference")
        problems += [f"{name}: {p}" for p in route_problems(net, demand.routes, demand.route_ids)]
    for j in signals:
        if not sig.hasNode(j) or sig.getNode(j).getType() != "traffic_light":
            problems.append(f"signalized: {j} is not a traffic_light junction")
        if not uns.hasNode(j):
            problems.append(f"unsignalized: junction {j} missing")
        elif uns.getNode(j).getType() == "traffic_light":
            problems.append(f"unsignalized: {j} is still a traffic light")
    if uns.getTrafficLights():
        problems.append(f"unsignalized: {len(uns.getTrafficLights())} traffic lights left")
    ref_t, sig_t = read_net_tables(src_net), read_net_tables(sig_path)
    if set(ref_t.programs) != set(sig_t.programs):
        problems.append("signalized: tls ids differ from the reference")
    for tl, phases in ref_t.programs.items():
        if sig_t.program_types.get(tl) != "static":
            problems.append(f"signalized: tl {tl} has type {sig_t.program_types.get(tl)}")
        if sig_t.programs.get(tl) != phases:
            problems.append(f"signalized: tl {tl} phases differ from the reference")
    tl_of = {}
    for tl, lk in sig_t.links.items():
        for links in lk.values():
            for link in links:
                tl_of.setdefault(link.junction, tl)
    if problems:
        raise RuntimeError(f"{label} checks failed:\n  " + "\n  ".join(problems[:40]))
    return {
        "controlled": signals,
        "traffic_light_ids": {j: tl_of.get(j) for j in signals},
        "tls_programs": len(ref_t.programs),
        "routes_connected_in_both_variants": True,
        "junction_ids_identical_in_both_variants": True,
        "unsignalized_junction_types": {j: uns.getNode(j).getType() for j in signals},
        "isolated_nodes_dropped_by_netconvert": isolated,
        "edges": len(ref.getEdges()),
        "junctions_non_internal": len(ref_ids),
    }


# --------------------------------------------------------------------------------------
# Controlled intersections
# --------------------------------------------------------------------------------------


_NOT_CROSSING = "no two approaches' vehicle streams cross (a signal over a straight road, e.g. a mid-block crossing)"


def crossing_streams(graph, junction: str) -> bool:
    """Whether two vehicle streams from different approaches conflict at ``junction``
    (a foe pair in the junction's foes matrix between passenger links of two different
    incoming edges, U-turns left aside). A signal over a straight road (a mid-block
    crossing) has none: each direction's stream meets only itself."""
    from narl_highway.network.lanegraph import DIR_CODES

    j = graph.junction_index()[junction]
    links = range(int(graph.junction_link_ptr[j]), int(graph.junction_link_ptr[j + 1]))

    def vehicle_edge(k: int) -> int:
        lane = int(graph.link_from_lane[k])
        if lane < 0 or not graph.lane_passenger[lane] or graph.link_dir[k] == DIR_CODES["t"]:
            return -1
        return int(graph.lane_edge[lane])

    for i in links:
        ei = vehicle_edge(i)
        if ei < 0:
            continue
        for f in range(int(graph.foe_ptr[i]), int(graph.foe_ptr[i + 1])):
            ek = vehicle_edge(int(graph.foe_link[f]))
            if ek >= 0 and ek != ei:
                return True
    return False


def choose_controlled(graph, signals: Sequence[str], spec: str | Sequence[str] | None, where: str) -> tuple[list[str], dict, str]:
    """(controlled ids, left out {id: reason}, rule) for ``--controlled``.

    ``None``/``"crossing"``: the signalized junctions whose streams cross;
    ``"all-signals"``: every signalized junction; ``"all-priority"``: every junction whose
    streams cross, signalized or not (in the unsignalized twin all of them are decided by
    priority rules); else a list (or comma-separated string) of junction ids, each checked.
    """
    ids = list(graph.junction_ids)
    known = set(ids)
    if spec is None or spec == "crossing":
        out, left = [], {}
        for j in signals:
            if crossing_streams(graph, j):
                out.append(j)
            else:
                left[j] = _NOT_CROSSING
        return out, left, "crossing: signalized junctions whose vehicle streams from different approaches conflict"
    if spec == "all-signals":
        return list(signals), {}, "all-signals: every traffic_light junction"
    if spec == "all-priority":
        out = [j for j in ids if not j.startswith(":") and crossing_streams(graph, j)]
        left = {j: _NOT_CROSSING for j in signals if j not in set(out)}
        return out, left, "all-priority: every junction whose vehicle streams from different approaches conflict"
    wanted = [x.strip() for x in spec.split(",")] if isinstance(spec, str) else [str(x).strip() for x in spec]
    wanted = [x for x in wanted if x]
    if not wanted:
        raise ScenarioImportError(f"--controlled: no junction id given (ids, or one of {', '.join(CONTROLLED_KEYWORDS)})")
    missing = [x for x in wanted if x not in known]
    if missing:
        raise ScenarioImportError(f"{where}: junction id{'s' if len(missing) > 1 else ''} "
                                  f"{', '.join(repr(m) for m in missing[:5])} not in the net (--controlled)")
    dup = sorted({x for x in wanted if wanted.count(x) > 1})
    if dup:
        raise ScenarioImportError(f"--controlled: junction ids given twice: {', '.join(dup)}")
    left = {j: "not in --controlled" for j in signals if j not in set(wanted)}
    return wanted, left, "given: --controlled"


# --------------------------------------------------------------------------------------
# Demand
# --------------------------------------------------------------------------------------


def sumolib_router(net):
    """``router(from, to, via)`` for :func:`read_sumo_demand`: the fastest path at the
    speed limits (duarouter's default cost) for a passenger car, through ``via`` in order."""
    def route(frm: str, to: str, via: tuple[str, ...]):
        stops = [frm, *via, to]
        path: list[str] = [frm]
        for a, b in zip(stops, stops[1:]):
            if a == b:
                continue
            found, _ = net.getFastestPath(net.getEdge(a), net.getEdge(b), vClass="passenger")
            if not found:
                return None
            path += [e.getID() for e in found[1:]]
        return tuple(path)

    return route


def read_demand(routes: Sequence[Path], net, period: float | None) -> tuple[DemandTable, RouteFileDemand, float]:
    """(table, what was read, the period used) from route files on a sumolib net."""
    edges = {e.getID() for e in net.getEdges()}
    got = read_sumo_demand(routes, edges=edges, router=sumolib_router(net), default_end=period)
    if period is None:
        period = got.period
        if not period > 0:
            raise ScenarioImportError(f"{', '.join(map(str, routes))}: every departure is at {got.begin:g} s, so the "
                                      "demand period is unknown: give --period SECONDS")
    return got.table(period), got, float(period)


# --------------------------------------------------------------------------------------
# The whole import
# --------------------------------------------------------------------------------------


def import_scenario(net: str | Path, routes: Sequence[str | Path], out: str | Path, *, period: float | None = None,
                    controlled: str | Sequence[str] | None = None, licence: str | None = None, force: bool = False,
                    name: str | None = None, command: str | None = None, verbose: bool = False) -> dict:
    """Build a scenario folder at ``out`` from a SUMO net and its route files; return its
    ``scenario.json`` content. See the module docstring."""
    net, out = Path(net), Path(out)
    routes = [Path(r) for r in routes]
    check_sumo_net(net)
    if not routes:
        raise ScenarioImportError("no route file given: the scenario needs demand (ROUTES ...)")
    for r in routes:
        if not r.is_file():
            raise ScenarioImportError(f"{r}: no such route file")
    if period is not None and not (np.isfinite(period) and period > 0):
        raise ScenarioImportError(f"--period must be a number of seconds > 0, got {period!r}")
    if out.exists() and not force:
        raise ScenarioImportError(f"{out} exists: give --force to replace it")
    if out.exists() and not out.is_dir():
        raise ScenarioImportError(f"{out} exists and is not a folder")
    log = (lambda *a: print(*a, file=sys.stderr)) if verbose else (lambda *a: None)
    t0 = time.perf_counter()
    out = out.resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    with staged_folder(out, "narl-import-") as (tmp, work):
        done = build_variants(net, work, tmp, log)
        src = work / done["source_name"]
        ref = read_net(src)
        demand, got, period = read_demand(routes, ref, period)
        demand.write_csv(tmp / "demand.csv")
        checks = verify(src, tmp / "signalized.net.xml.gz", tmp / "unsignalized.net.xml.gz", demand,
                        label=f"{net}: import")
        from narl_highway.network.lanegraph import load_lane_graph

        graph = load_lane_graph(tmp / "signalized.net.xml.gz", use_cache=False)
        signals = checks["controlled"]
        chosen, left_out, rule = choose_controlled(graph, signals, controlled, str(net))
        if not chosen:
            raise ScenarioImportError(
                f"{net}: no intersection to control ({len(signals)} signalized junction(s), none with crossing "
                "streams): name junctions with --controlled ID,... or use --controlled all-priority")
        import importlib.metadata as md

        origins, dests = sorted({r[0] for r in demand.routes}), sorted({r[-1] for r in demand.routes})
        scen_name = name or out.name
        sources = {net.name: {"sha256": sha256_file(net), "bytes": net.stat().st_size, "role": "network"}}
        for r in routes:
            sources[r.name] = {"sha256": sha256_file(r), "bytes": r.stat().st_size, "role": "routes"}
        meta = {
            "name": scen_name,
            "description": (f"Imported from {net.name}: {len(demand.routes)} routes, {demand.total_rate * 3600:.0f} veh/h; "
                            f"{len(chosen)} controlled intersections of {len(signals)} signalized junctions."),
            "signalized_net": "signalized.net.xml.gz",
            "unsignalized_net": "unsignalized.net.xml.gz",
            "demand": "demand.csv",
            "controlled": chosen,
            "traffic_light_ids": {j: checks["traffic_light_ids"].get(j) for j in chosen},
            "controlled_selection": {"rule": rule, "signalized_junctions": len(signals), "left_out": left_out},
            "provenance": {
                "summary": ("Imported by narl scenario import: signalized = tlLogic type actuated->static "
                            "(minDur/maxDur dropped, durations kept) then netconvert round trip; unsignalized = "
                            "netconvert --tls.discard-loaded true of the unmodified net; demand = distinct routes "
                            "of the route files (trips routed with sumolib's fastest path), rate = expected "
                            "vehicles / period."),
                "command": command,
                "sources": sources,
                "commands": [" ".join(c) for c in done["commands"] + done["unsignalized_fallback"]],
                "tools": {"sumo": sumo_version("netconvert"), "sumolib": md.version("sumolib"),
                          "narl_highway": _own_version()},
                "importer_version": IMPORTER_VERSION,
                "outputs_sha256": {n: sha256_file(tmp / n) for n in
                                   ("signalized.net.xml.gz", "unsignalized.net.xml.gz", "demand.csv")},
            },
            "defaults": dict(DEFAULTS),
            "demand_summary": {
                "routes": len(demand.routes), "vehicles_expected": round(got.vehicles, 3),
                "elements": got.elements, "routed_with_sumolib": got.routed, "ignored": got.ignored,
                "departure_span_s": [got.begin, got.end], "period_s": period,
                "period_from": "the departure span" if period == got.period else "--period",
                "total_rate_veh_per_s": demand.total_rate, "origins": origins, "destinations": dests,
            },
            "checks": {k: v for k, v in checks.items() if k not in ("controlled", "traffic_light_ids")}
            | {k: done[k] for k in ("programs_made_static", "phases_minDur_maxDur_dropped", "netconvert_warnings")},
        }
        if licence is not None:
            meta["license"] = licence
        (tmp / "scenario.json").write_text(json.dumps(meta, indent=1) + "\n", encoding="utf-8")
    log(f"[import] wrote {out} in {time.perf_counter() - t0:.1f} s")
    return meta


def _own_version() -> str:
    import importlib.metadata as md

    try:
        return md.version("narl_highway")
    except md.PackageNotFoundError:  # pragma: no cover - a source tree without install
        return "unknown"
