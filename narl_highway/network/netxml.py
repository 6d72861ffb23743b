"""Reading SUMO ``.net.xml`` (optionally gzipped) into plain records.

We parse the XML ourselves rather than through ``sumolib.net.readNet`` because we need
raw pieces sumolib does not expose uniformly (each junction's ``<request>`` bitstrings,
the ``intLanes`` order that defines link indices, ``tlLogic`` phases) and because the
result is compiled straight into arrays; the tests check this reading against sumolib's.
"""
from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path


class NetworkError(ValueError):
    """A network file that is missing, corrupt, or not a usable SUMO net."""


@dataclass
class RawLane:
    id: str
    index: int
    speed: float
    length: float
    shape: list[tuple[float, float]]
    allows_passenger: bool


@dataclass
class RawEdge:
    id: str
    from_node: str | None
    to_node: str | None
    internal: bool
    priority: int
    lanes: list[RawLane] = field(default_factory=list)


@dataclass
class RawConnection:
    from_edge: str
    to_edge: str
    from_lane: int
    to_lane: int
    via: str | None
    dir: str
    tl: str | None
    link_index: int | None
    state: str = ""  # SUMO's link state without signals ('M' major, 'm' minor, '=' equal, 's' stop, ...)


@dataclass
class RawJunction:
    id: str
    type: str
    x: float
    y: float
    inc_lanes: list[str]
    int_lanes: list[str]
    shape: list[tuple[float, float]]
    # per request index: (response bits, foes bits) each as a string of '0'/'1',
    # written by SUMO with the highest link index first.
    requests: list[tuple[str, str]]


@dataclass
class RawPhase:
    duration: float
    state: str


@dataclass
class RawTLLogic:
    id: str
    program_id: str
    type: str
    offset: float
    phases: list[RawPhase]


@dataclass
class RawNet:
    path: Path
    edges: dict[str, RawEdge]
    junctions: dict[str, RawJunction]
    connections: list[RawConnection]
    tl_logics: dict[str, RawTLLogic]
    location: dict[str, str]


_PASSENGER_CLASSES = {"passenger", "private", "all"}


def _allows_passenger(allow: str | None, disallow: str | None) -> bool:
    if allow is not None:
        classes = set(allow.split())
        return bool(classes & _PASSENGER_CLASSES)
    if disallow is not None:
        classes = set(disallow.split())
        return not (classes & {"passenger", "all"})
    return True


def _shape(text: str | None, where: str) -> list[tuple[float, float]]:
    if not text:
        return []
    try:
        pts = []
        for p in text.split():
            xy = p.split(",")
            pts.append((float(xy[0]), float(xy[1])))
        return pts
    except (ValueError, IndexError):
        raise NetworkError(f"{where}: malformed shape {text[:60]!r}") from None


def _float(el: ET.Element, attr: str, where: str, default: float | None = None) -> float:
    v = el.get(attr)
    if v is None:
        if default is not None:
            return default
        raise NetworkError(f"{where}: missing attribute {attr!r}")
    try:
        return float(v)
    except ValueError:
        raise NetworkError(f"{where}: attribute {attr}={v!r} is not a number") from None


def read_net(path: str | Path) -> RawNet:
    """Parse a SUMO network file; raise :class:`NetworkError` naming the file on any problem."""
    path = Path(path)
    if not path.exists():
        raise NetworkError(f"network file not found: {path}")
    try:
        opener = gzip.open if path.suffix == ".gz" else open
        with opener(path, "rb") as fh:
            root = ET.parse(fh).getroot()
    except ET.ParseError as exc:
        raise NetworkError(f"{path}: corrupt network XML ({exc})") from None
    except (OSError, EOFError) as exc:
        raise NetworkError(f"{path}: cannot read network file ({exc})") from None
    if root.tag != "net":
        raise NetworkError(f"{path}: not a SUMO network (root element <{root.tag}>, expected <net>)")

    edges: dict[str, RawEdge] = {}
    for el in root.iter("edge"):
        eid = el.get("id")
        func = el.get("function", "")
        if eid is None:
            raise NetworkError(f"{path}: <edge> without id")
        if func in ("walkingarea", "crossing"):
            continue
        edge = RawEdge(eid, el.get("from"), el.get("to"), func == "internal", int(el.get("priority", "-1")))
        for ln in el.findall("lane"):
            where = f"{path}: lane {ln.get('id')!r}"
            edge.lanes.append(
                RawLane(
                    id=ln.get("id") or "",
                    index=int(ln.get("index", len(edge.lanes))),
                    speed=_float(ln, "speed", where),
                    length=_float(ln, "length", where),
                    shape=_shape(ln.get("shape"), where),
                    allows_passenger=_allows_passenger(ln.get("allow"), ln.get("disallow")),
                )
            )
        if not edge.lanes:
            raise NetworkError(f"{path}: edge {eid!r} has no lanes")
        edges[eid] = edge

    junctions: dict[str, RawJunction] = {}
    for el in root.iter("junction"):
        jid = el.get("id") or ""
        where = f"{path}: junction {jid!r}"
        reqs = []
        for r in el.findall("request"):
            reqs.append((int(r.get("index", len(reqs))), r.get("response", ""), r.get("foes", "")))
        reqs.sort()
        junctions[jid] = RawJunction(
            id=jid,
            type=el.get("type", ""),
            x=_float(el, "x", where),
            y=_float(el, "y", where),
            inc_lanes=(el.get("incLanes") or "").split(),
            int_lanes=(el.get("intLanes") or "").split(),
            shape=_shape(el.get("shape"), where),
            requests=[(resp, foes) for _, resp, foes in reqs],
        )

    connections = []
    for el in root.iter("connection"):
        try:
            connections.append(
                RawConnection(
                    from_edge=el.get("from") or "",
                    to_edge=el.get("to") or "",
                    from_lane=int(el.get("fromLane", "")),
                    to_lane=int(el.get("toLane", "")),
                    via=el.get("via"),
                    dir=el.get("dir", "s"),
                    tl=el.get("tl"),
                    link_index=int(el.get("linkIndex")) if el.get("linkIndex") is not None else None,
                    state=el.get("state", ""),
                )
            )
        except ValueError:
            raise NetworkError(f"{path}: malformed <connection> {dict(el.attrib)}") from None

    tls: dict[str, RawTLLogic] = {}
    for el in root.iter("tlLogic"):
        tid = el.get("id") or ""
        phases = [
            RawPhase(_float(p, "duration", f"{path}: tlLogic {tid!r}"), p.get("state", ""))
            for p in el.findall("phase")
        ]
        if not phases:
            raise NetworkError(f"{path}: tlLogic {tid!r} has no phases")
        tls[tid] = RawTLLogic(tid, el.get("programID", "0"), el.get("type", "static"), _float(el, "offset", tid, 0.0), phases)

    if not any(not e.internal for e in edges.values()):
        raise NetworkError(f"{path}: network has no edges")
    loc = root.find("location")
    return RawNet(path, edges, junctions, connections, tls, dict(loc.attrib) if loc is not None else {})
