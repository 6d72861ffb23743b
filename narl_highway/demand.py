"""Demand tables (routes with rates) and seeded departure lists.

A scenario's demand is a table of routes (edge lists) with rates in vehicles per second.
:func:`generate_departures` turns it, for a duration, an RV rate, a demand scale and a
seed, into one realized list of departures that feeds both backends (SUMO gets it as a
route file through :meth:`Departures.write_sumo_routes`).
"""
from __future__ import annotations

import csv
import math
import os
import xml.etree.ElementTree as ET
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from .fileio import atomic_write_text
from .semantics import HUMAN, ROBOT, VehicleType


#: Most departures one run may draw (refused up front above it, see :func:`check_departure_count`).
#: About 1,000 times a 1,500 s Colorado Springs run (5,171); at :data:`BYTES_PER_DEPARTURE`
#: that is about 1.3 GB, and on the light engine hours of simulation: above it, a value is a typo.
MAX_DEPARTURES = 5_000_000
#: Bytes of memory one departure takes in a run (the departure list and its sort temporaries,
#: the light engine's ~35 per-vehicle arrays): 190 measured with tracemalloc on Colorado
#: Springs (200,000 departures), rounded up. For the error message.
BYTES_PER_DEPARTURE = 250


@dataclass(frozen=True)
class DemandTable:
    """Routes with Poisson rates. ``routes[i]`` is a tuple of edge ids, ``rates[i]`` veh/s."""

    route_ids: tuple[str, ...]
    routes: tuple[tuple[str, ...], ...]
    rates: np.ndarray

    def __post_init__(self) -> None:
        rates = np.asarray(self.rates, dtype=np.float64)
        object.__setattr__(self, "rates", rates)
        if not (len(self.route_ids) == len(self.routes) == len(rates)):
            raise ValueError("demand table: route_ids, routes and rates differ in length")
        if len(set(self.route_ids)) != len(self.route_ids):
            raise ValueError("demand table: duplicate route ids")
        for rid, edges, rate in zip(self.route_ids, self.routes, rates):
            if len(edges) == 0:
                raise ValueError(f"demand table: route {rid!r} has no edges")
            if not math.isfinite(rate) or rate < 0:
                raise ValueError(f"demand table: route {rid!r} has invalid rate {rate!r} (must be finite and >= 0)")

    @property
    def total_rate(self) -> float:
        """Vehicles per second over all routes."""
        return float(self.rates.sum())

    # -- CSV: route_id,rate_veh_per_s,edges (space separated) -----------------------------
    @classmethod
    def read_csv(cls, path: str | os.PathLike) -> "DemandTable":
        path = Path(path)
        ids, routes, rates = [], [], []
        try:
            with open(path, newline="") as fh:
                reader = csv.DictReader(fh)
                missing = {"route_id", "rate_veh_per_s", "edges"} - set(reader.fieldnames or ())
                if missing:
                    raise ValueError(f"{path}: demand CSV lacks columns {sorted(missing)}")
                for lineno, row in enumerate(reader, start=2):
                    try:
                        rate = float(row["rate_veh_per_s"])
                    except (TypeError, ValueError):
                        raise ValueError(f"{path}:{lineno}: rate {row['rate_veh_per_s']!r} is not a number") from None
                    if not math.isfinite(rate) or rate < 0:
                        raise ValueError(f"{path}:{lineno}: route {row['route_id']!r} has negative or invalid rate {rate!r}")
                    ids.append(row["route_id"])
                    routes.append(tuple((row["edges"] or "").split()))
                    rates.append(rate)
        except FileNotFoundError:
            raise FileNotFoundError(f"demand file not found: {path}") from None
        if not ids:  # a run on it would make no vehicle at all, without a word
            raise ValueError(f"{path}: demand CSV has no routes (a header only)")
        if not any(rates):
            raise ValueError(f"{path}: every route of the demand CSV has rate 0 (no vehicle would depart)")
        try:
            return cls(tuple(ids), tuple(routes), np.array(rates))
        except ValueError as exc:
            raise ValueError(f"{path}: {exc}") from None

    def write_csv(self, path: str | os.PathLike) -> None:
        rows = [("route_id", "rate_veh_per_s", "edges")]
        rows += [(rid, repr(float(r)), " ".join(e)) for rid, e, r in zip(self.route_ids, self.routes, self.rates)]
        atomic_write_text(path, "".join(",".join(_csv_field(f) for f in row) + "\n" for row in rows))


@dataclass(frozen=True)
class Departures:
    """One realized demand: departure times (s, sorted), route indices, and the RV flag."""

    time: np.ndarray  # float64 [n], non-decreasing
    route: np.ndarray  # int32 [n], index into ``routes``
    is_rv: np.ndarray  # bool [n]
    routes: tuple[tuple[str, ...], ...]
    route_ids: tuple[str, ...]
    duration: float  # s

    def __len__(self) -> int:
        return int(self.time.shape[0])

    @property
    def rv_count(self) -> int:
        return int(self.is_rv.sum())

    def vehicle_ids(self) -> list[str]:
        """Stable ids shared by both backends: ``hv_12`` / ``rv_13`` (index = departure order)."""
        return [("rv_" if rv else "hv_") + str(i) for i, rv in enumerate(self.is_rv.tolist())]

    def write_sumo_routes(
        self, path: str | os.PathLike, hv_type: VehicleType = HUMAN, rv_type: VehicleType = ROBOT,
        depart_speed: str = "0", depart_lane: str = "best",
    ) -> Path:
        """Write a SUMO route file (vTypes, routes, vehicles sorted by depart), atomically."""
        lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<routes>"]
        for vt in (hv_type, rv_type):
            attrs = " ".join(f"{k}={quoteattr(v)}" for k, v in vt.sumo_attributes().items())
            lines.append(f"    <vType {attrs}/>")
        used = np.unique(self.route)
        for r in used.tolist():
            lines.append(f'    <route id={quoteattr("r_" + self.route_ids[r])} edges={quoteattr(" ".join(self.routes[r]))}/>')
        for vid, t, r, rv in zip(self.vehicle_ids(), self.time.tolist(), self.route.tolist(), self.is_rv.tolist()):
            vt = rv_type.id if rv else hv_type.id
            lines.append(
                f'    <vehicle id="{vid}" type="{vt}" route={quoteattr("r_" + self.route_ids[r])} depart="{t:.2f}" '
                f'departLane="{depart_lane}" departSpeed="{depart_speed}"/>'
            )
        lines.append("</routes>\n")
        atomic_write_text(path, "\n".join(lines))
        return Path(path)



def read_sumo_route_counts(path: str | os.PathLike) -> tuple["OrderedDict[tuple[str, ...], int]", int, float]:
    """Distinct routes (edge tuples) of a routed SUMO file in first-appearance order with
    their vehicle counts; also the number of vehicles and the last departure time.

    Vehicles with an inline ``<route edges=...>`` and vehicles naming a top-level
    ``<route id=...>`` are understood; unrouted ``<trip>``/``<flow>`` elements are an error.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"SUMO route file not found: {path}")
    counts: "OrderedDict[tuple[str, ...], int]" = OrderedDict()
    named: dict[str, tuple[str, ...]] = {}
    n, last = 0, 0.0
    for _, el in ET.iterparse(path, events=("end",)):
        tag = el.tag.rsplit("}", 1)[-1]
        if tag == "route" and el.get("id") and el.get("edges"):
            named[el.get("id")] = tuple(el.get("edges").split())
        elif tag == "vehicle":
            inner = el.find("route")
            if inner is not None and inner.get("edges"):
                edges = tuple(inner.get("edges").split())
            elif el.get("route") in named:
                edges = named[el.get("route")]
            else:
                raise ValueError(f"{path}: vehicle {el.get('id')!r} has no route with edges")
            counts[edges] = counts.get(edges, 0) + 1
            n += 1
            last = max(last, float(el.get("depart", "0")))
            el.clear()
        elif tag in ("trip", "flow", "person"):
            raise ValueError(f"{path}: <{tag}> elements are not supported (expected routed vehicles)")
    return counts, n, last

class RouteFileError(ValueError):
    """A SUMO route file that cannot be read as demand (names the file and the element)."""


@dataclass
class RouteFileDemand:
    """Demand read from SUMO route files: distinct edge lists (first-appearance order) with
    the expected number of vehicles on each, and the departure span ``[begin, end)``."""

    counts: "OrderedDict[tuple[str, ...], float]"
    begin: float
    end: float
    elements: dict  # tag -> how many were read (vehicle, trip, flow)
    routed: int  # trips/flows given only from/to, routed with ``router``
    ignored: dict  # tag -> how many were skipped (person, container)
    last_depart: float | None = None  # latest <vehicle>/<trip> departure (None without any)

    @property
    def period(self) -> float:
        return self.end - self.begin

    @property
    def vehicles(self) -> float:
        return float(sum(self.counts.values()))

    def table(self, period: float | None = None) -> "DemandTable":
        """Rates = expected vehicles / ``period`` (default: the departure span); ids ``r000``.."""
        period = self.period if period is None else float(period)
        if not (math.isfinite(period) and period > 0):
            raise RouteFileError(f"demand period must be > 0 s, got {period!r}")
        width = max(3, len(str(len(self.counts) - 1)))
        return DemandTable(tuple(f"r{i:0{width}d}" for i in range(len(self.counts))), tuple(self.counts),
                           np.array([c / period for c in self.counts.values()]))


#: ``<flow>`` rate attributes, in the order SUMO reads them
_FLOW_RATES = ("vehsPerHour", "perHour", "period", "probability")


def read_sumo_demand(paths, edges=None, router=None, default_end: float | None = None) -> RouteFileDemand:
    """Read SUMO route files (plain or ``.gz``) as users have them.

    Understood: ``<vehicle>`` with an inline ``<route>`` (or ``<routeDistribution>``) or a
    ``route`` id; top-level ``<route>`` and ``<routeDistribution>`` definitions (a vehicle on
    a distribution counts as its probabilities); ``<flow>`` with ``vehsPerHour``/``perHour``,
    ``period`` (also ``exp(RATE)``), ``probability`` (per second) or ``number`` over
    ``begin``/``end``; ``<trip>`` and ``<flow>`` with only ``from``/``to`` (and ``via``),
    routed with ``router(from, to, via) -> edge tuple or None``. ``<person>``/``<container>``
    are skipped (counted in ``ignored``); ``<vType>`` and other elements are ignored.

    With ``edges`` (a set of edge ids), a route over a missing edge is an error naming the
    file and the element. ``default_end`` is the end of a flow that gives neither ``end``
    nor ``number`` (SUMO would run it for 24 h; without it that flow is an error).

    The departure span: from the earliest departure or flow begin to the latest flow end
    or last vehicle departure plus one mean headway of the vehicles (n vehicles departing
    evenly over ``T`` s are ``T / n`` apart, so the last one's slot ends at ``T``).
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    reader = _RouteReader(edges, router, default_end)
    for path in paths:
        if not path.is_file():
            raise FileNotFoundError(f"SUMO route file not found: {path}")
        reader.path = path
        try:
            with _open_maybe_gz(path) as fh:
                reader.parse(fh)
        except ET.ParseError as exc:
            raise RouteFileError(f"{path}: not valid XML ({exc})") from None
    r = reader
    if not r.counts or not any(r.counts.values()):
        raise RouteFileError(f"{', '.join(str(p) for p in paths)}: empty demand (no vehicle, trip or flow with a route)")
    lo, hi = [b for b, _ in r.spans], [e for _, e in r.spans]
    if r.departs:
        first, last, n = min(r.departs), max(r.departs), len(r.departs)
        lo.append(first)
        # rounded to a microsecond: the headway's division must not leave a period of 1000.1999999999999 s
        hi.append(round(last + ((last - first) / (n - 1) if n > 1 else 0.0), 6))
    return RouteFileDemand(r.counts, min(lo), max(hi), {k: v for k, v in r.elements.items() if v}, r.routed, r.ignored,
                           max(r.departs) if r.departs else None)


class _RouteReader:
    """State of :func:`read_sumo_demand` over its files (route ids defined in one file
    can be used in the next, as SUMO allows)."""

    def __init__(self, edges, router, default_end):
        self.edges, self.router, self.default_end = edges, router, default_end
        self.path: Path | None = None
        self.counts: "OrderedDict[tuple[str, ...], float]" = OrderedDict()
        self.named: dict[str, list[tuple[tuple[str, ...], float]]] = {}
        self.elements = {"vehicle": 0, "trip": 0, "flow": 0}
        self.ignored: dict[str, int] = {}
        self.departs: list[float] = []
        self.spans: list[tuple[float, float]] = []
        self.routed = 0
        self.route_cache: dict[tuple, tuple[str, ...]] = {}

    def fail(self, el, msg: str):
        raise RouteFileError(f"{self.path}: <{_tag(el)} id={el.get('id')!r}>: {msg}")

    def parse(self, fh) -> None:
        stack = []
        for event, el in ET.iterparse(fh, events=("start", "end")):
            if event == "start":
                if not stack and _tag(el) not in ("routes", "additional"):
                    raise RouteFileError(f"{self.path}: not a SUMO route file (root element <{_tag(el)}>, "
                                         "expected <routes>)")
                stack.append(el)
                continue
            stack.pop()
            if len(stack) != 1:  # the root's children only, each once complete
                continue
            self.element(el)
            stack[0].remove(el)  # keep memory flat on big files

    def element(self, el) -> None:
        tag = _tag(el)
        fail = lambda m: self.fail(el, m)  # noqa: E731
        if tag == "route":
            if el.get("id") is None:
                fail("a top-level route needs an id")
            self.named[el.get("id")] = [(self.check_edges(el, el.get("edges")), 1.0)]
        elif tag == "routeDistribution":
            self.named[el.get("id")] = self.distribution(el)
        elif tag in ("vehicle", "trip"):
            depart = _number(el.get("depart"), fail, "depart")
            self.add(self.route_of(el), 1.0)
            self.departs.append(depart)
            self.elements[tag] += 1
        elif tag == "flow":
            n, span = _flow_count(el, self.default_end, fail)
            self.add(self.route_of(el), n)
            self.spans.append(span)
            self.elements[tag] += 1
        elif tag in ("person", "personFlow", "container", "containerFlow"):
            self.ignored[tag] = self.ignored.get(tag, 0) + 1

    def add(self, route, n: float) -> None:
        for e, w in route:
            self.counts[e] = self.counts.get(e, 0.0) + n * w

    def check_edges(self, el, route) -> tuple[str, ...]:
        route = tuple(route.split()) if isinstance(route, str) else tuple(route or ())
        if not route:
            self.fail(el, "route with no edges")
        if self.edges is not None:
            bad = [e for e in route if e not in self.edges]
            if bad:
                self.fail(el, f"route over edge{'s' if len(bad) > 1 else ''} not in the net: "
                              f"{', '.join(repr(e) for e in bad[:5])}")
        return route

    def distribution(self, el) -> list[tuple[tuple[str, ...], float]]:
        """A <routeDistribution>'s (edges, probability) pairs, probabilities summing to 1."""
        out = []
        for r in el:
            if _tag(r) != "route":
                continue
            if r.get("refId"):
                if r.get("refId") not in self.named:
                    self.fail(el, f"route refId {r.get('refId')!r} is not defined before it")
                base = self.named[r.get("refId")]
            else:
                base = [(self.check_edges(el, r.get("edges")), 1.0)]
            p = _number(r.get("probability", "1"), lambda m: self.fail(el, m), "probability")
            out += [(e, w * p) for e, w in base]
        total = sum(w for _, w in out)
        if not out or total <= 0:
            self.fail(el, "routeDistribution without routes of positive probability")
        return [(e, w / total) for e, w in out]

    def route_of(self, el) -> list[tuple[tuple[str, ...], float]]:
        inner = el.find("route")
        if inner is not None:
            return [(self.check_edges(el, inner.get("edges")), 1.0)]
        inner = el.find("routeDistribution")
        if inner is not None:
            return self.distribution(inner)
        rid = el.get("route")
        if rid is not None:
            if rid not in self.named:
                self.fail(el, f"route {rid!r} is not defined (no <route> or <routeDistribution> with that id before it)")
            return self.named[rid]
        frm, to = el.get("from"), el.get("to")
        if frm is None or to is None:
            other = [a for a in ("fromTaz", "toTaz", "fromJunction", "toJunction", "fromXY", "toXY") if el.get(a)]
            self.fail(el, ("attributes " + ", ".join(other) + " are not supported; " if other else "")
                      + "expected a route (inline or a route id) or from/to edges")
        via = tuple((el.get("via") or "").split())
        self.check_edges(el, (frm, *via, to))
        key = (frm, via, to)
        if key not in self.route_cache:
            if self.router is None:
                self.fail(el, "from/to without a route, and no net to route it on")
            found = self.router(frm, to, via)
            if not found:
                self.fail(el, f"no path from edge {frm!r} to edge {to!r}" + (f" via {' '.join(via)}" if via else ""))
            self.route_cache[key] = tuple(found)
        self.routed += 1
        return [(self.route_cache[key], 1.0)]


def _flow_count(el, default_end, fail) -> tuple[float, tuple[float, float]]:
    """Expected vehicles of a <flow> and its span (begin, end)."""
    begin = _number(el.get("begin", "0"), fail, "begin")
    rate = None  # veh/s
    for attr in _FLOW_RATES:
        v = el.get(attr)
        if v is None:
            continue
        if attr == "period" and v.startswith("exp(") and v.endswith(")"):
            rate = _number(v[4:-1], fail, "period exp() rate")
        elif attr == "period":
            rate = 1.0 / _number(v, fail, "period", positive=True)
        elif attr == "probability":
            rate = _number(v, fail, "probability")  # per second (one draw per 1 s step)
        else:
            rate = _number(v, fail, attr) / 3600.0
        break
    number = el.get("number")
    number = _number(number, fail, "number") if number is not None else None
    if rate is None and number is None:
        fail("flow with no rate (vehsPerHour, perHour, period, probability or number)")
    end = el.get("end")
    if end is not None:
        end = _number(end, fail, "end")
    elif number is not None and rate:
        end = begin + number / rate
    elif default_end is not None:
        end = max(begin, float(default_end))
    else:
        fail("flow with neither end nor number: its departure span is unknown (give end, or --period)")
    if end < begin:
        fail(f"end {end:g} before begin {begin:g}")
    n = rate * (end - begin) if rate is not None else number
    if number is not None:
        n = min(n, number)
    return float(n), (begin, float(end))


def _number(text, fail, what: str, positive: bool = False) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        fail(f"{what} {text!r} is not a number")
    if not math.isfinite(v) or v < 0 or (positive and v == 0):
        fail(f"{what} {text!r} must be a finite number {'>' if positive else '>='} 0")
    return v


def _tag(el) -> str:
    return el.tag.rsplit("}", 1)[-1]


def _open_maybe_gz(path: Path):
    import gzip

    return gzip.open(path, "rb") if path.suffix == ".gz" else open(path, "rb")


def generate_departures(
    demand: DemandTable, duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0,
    demand_scale: float = 1.0, time_resolution: float = 0.01,
) -> Departures:
    """Poisson departures per route over ``[0, duration)``; each vehicle is an RV with
    probability ``rv_rate``. Deterministic for a given seed (one ``numpy`` Generator).

    Times are rounded to ``time_resolution`` seconds so the SUMO route file (2 decimals)
    carries exactly the same list.
    """
    _check_number("duration", duration, low=0.0, low_open=True)
    _check_number("rv_rate", rv_rate, low=0.0, high=1.0)
    _check_number("demand_scale", demand_scale, low=0.0)
    check_departure_count(demand, duration, demand_scale)
    rng = np.random.default_rng(seed)
    rates = demand.rates * demand_scale
    counts = rng.poisson(rates * duration)
    route = np.repeat(np.arange(len(rates), dtype=np.int32), counts)
    time = rng.uniform(0.0, duration, size=route.shape[0])
    time = np.minimum(np.round(time / time_resolution) * time_resolution, duration - time_resolution)
    order = np.lexsort((route, time))  # sorted by time, ties by route: stable and seed-determined
    is_rv = rng.random(route.shape[0]) < rv_rate
    return Departures(time[order], route[order], is_rv, demand.routes, demand.route_ids, float(duration))


def expected_departures(demand: DemandTable, duration: float, demand_scale: float = 1.0) -> float:
    """The mean number of departures :func:`generate_departures` draws (Poisson: the sum of rate x duration)."""
    return demand.total_rate * float(demand_scale) * float(duration)


def check_departure_count(demand: DemandTable, duration: float, demand_scale: float = 1.0) -> None:
    """Refuse, before any allocation, a run of more than :data:`MAX_DEPARTURES` departures
    (a ``--duration 1e12`` or ``--demand-scale 1e6`` typo), naming the count and the memory."""
    n = expected_departures(demand, duration, demand_scale)
    if n > MAX_DEPARTURES:
        gb = n * BYTES_PER_DEPARTURE / 1e9
        raise ValueError(
            f"{duration:g} s at {demand.total_rate * 3600 * demand_scale:,.0f} veh/h (demand scale {demand_scale:g}) "
            f"would draw about {n:,.3g} departures (~{gb:,.3g} GB of vehicle state); the limit is "
            f"{MAX_DEPARTURES:,} (narl_highway.demand.MAX_DEPARTURES): shorten the duration or lower the demand scale")


def _check_number(name: str, value: float, low: float | None = None, high: float | None = None, low_open: bool = False) -> None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if low is not None and (v < low or (low_open and v == low)):
        raise ValueError(f"{name} must be {'>' if low_open else '>='} {low:g}, got {value!r}")
    if high is not None and v > high:
        raise ValueError(f"{name} must be <= {high:g}, got {value!r}")


def _csv_field(value: str) -> str:
    return '"' + value.replace('"', '""') + '"' if any(c in value for c in ',"\n') else value
