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
