"""B copies of one scenario stepped as ONE engine state by the same kernels.

The copies are one disjoint network (:func:`tile_network`: lanes, edges, links,
junctions, signal programs, intersections and routes concatenated, every index offset
per copy) and one vehicle array: copy ``b``'s departures (its own seed, demand scale and
RV share) occupy the slots ``vehicle_ptr[b]:vehicle_ptr[b + 1]``, in their own departure
order (copy-major, so a copy's vehicles keep their relative order everywhere the engine
sorts or breaks ties by slot, and copy ``b``'s slot ``s`` is vehicle ``s`` of its single
run). The engine draws nothing while stepping (all randomness is in the departures), no
vehicle sees another copy's lanes, and the kernels' orders (lexsorts by lane, position
and slot; right-of-way arbitration by rank and slot; merges by target lane) never mix
copies, so each copy's results are identical, to the digit, to a single run with the
same departures (``tests/test_batch_engine.py``).

What differs from :class:`Engine`: insertion (the departures are sorted by time within a
copy only: due vehicles come from a global time order, inserted in slot order as the
single engine does) and measurement (:class:`BatchMetrics` keeps every figure per copy;
``metrics.summary(b)`` is copy ``b``'s single-run summary, computed from the records
without touching the simulation state). :meth:`BatchEngine.copy_state` and
:meth:`BatchEngine.local` give per-copy views of vehicles, lanes and decision requests.
"""
from __future__ import annotations

import dataclasses
from fractions import Fraction
from types import SimpleNamespace

import numpy as np

from ..demand import Departures
from ..network.intersections import Intersections
from ..network.lanegraph import LaneGraph
from ..network.routes import CompiledRoutes
from ..semantics import GO, STOP
from .config import EngineConfig
from .core import ACTIVE, PENDING, Engine
from .kernels import covered_crossing_rows, insert_vehicles
from .metrics import MetricsRecorder

# How each array field of the network tables is tiled over copies. "tile": copied as is;
# "ptr:X": a CSR pointer into X's rows (concatenated, shifted by X's count per copy);
# "idx:X": an index of X (shifted; -1, "none", stays -1); "str": ids, prefixed per copy.
# Every field must be listed: a field added to a table fails loudly here, not silently wrong.
_GRAPH_FIELDS = {
    "edge_ids": "str", "edge_internal": "tile", "edge_from": "idx:junction", "edge_to": "idx:junction",
    "edge_lane_ptr": "ptr:edge_lanes", "edge_lanes": "idx:lane",
    "lane_ids": "str", "lane_edge": "idx:edge", "lane_length": "tile", "lane_speed": "tile", "lane_internal": "tile",
    "lane_passenger": "tile", "lane_shape_ptr": "ptr:shape", "shape_xy": "tile", "lane_next": "idx:lane",
    "lane_link": "idx:link", "lane_link_offset": "tile",
    "conn_key": "tile", "conn_from_lane": "idx:lane", "conn_to_edge": "idx:edge", "conn_to_lane": "idx:lane",
    "conn_link": "idx:link",
    "link_junction": "idx:junction", "link_local": "tile", "link_from_lane": "idx:lane", "link_to_lane": "idx:lane",
    "link_first_lane": "idx:lane", "link_length": "tile", "link_dir": "tile", "link_tl": "idx:tl",
    "link_tl_index": "tile",
    "link_priority": "tile",
    "foe_ptr": "ptr:foe", "foe_link": "idx:link", "foe_yield": "tile", "foe_cross_self": "tile",
    "foe_cross_other": "tile", "foe_reverse": "idx:foe",
    "junction_ids": "str", "junction_type": "tile", "junction_xy": "tile", "junction_link_ptr": "ptr:link",
    "tl_ids": "str", "tl_offset": "tile", "tl_phase_ptr": "ptr:phase", "phase_duration": "tile",
    "phase_signal": "tile",
}
_INTER_FIELDS = {
    "junction": "idx:junction", "dir_ptr": "ptr:dir", "dir_edge": "idx:edge", "dir_angle": "tile",
    "dir_movements": "tile", "edge_dir": "idx:dir", "junction_ctrl": "idx:inter", "out_ptr": "ptr:out",
    "out_edge": "idx:edge", "out_downstream": "idx:inter", "out_distance": "tile", "kept_signal": "tile",
}
_ROUTE_FIELDS = {
    "edge_ptr": "ptr:route_edge", "edges": "idx:edge", "edge_start": "tile", "edge_len": "tile",
    "xing_ptr": "ptr:xing", "xing_ctrl": "idx:inter", "xing_step": "tile", "xing_dir": "idx:dir",
    "xing_line": "tile", "xing_movement": "tile", "xing_link": "idx:link",
}


@dataclasses.dataclass(frozen=True)
class TiledNetwork:
    """B copies of one compiled network variant as one disjoint network."""

    n_copies: int
    graph: LaneGraph
    inter: Intersections
    routes: CompiledRoutes
    counts: dict  # rows per copy of each kind ("lane", "edge", "link", "junction", "inter", "dir", ...)


def _counts(graph: LaneGraph, inter: Intersections, routes: CompiledRoutes) -> dict[str, int]:
    return {"lane": graph.n_lanes, "edge": graph.n_edges, "link": graph.n_links, "junction": len(graph.junction_ids),
            "tl": len(graph.tl_offset), "phase": len(graph.phase_duration), "foe": len(graph.foe_link),
            "edge_lanes": len(graph.edge_lanes), "shape": len(graph.shape_xy), "inter": inter.n,
            "dir": len(inter.dir_edge), "out": len(inter.out_edge), "route_edge": len(routes.edges),
            "xing": len(routes.xing_ctrl), "route": routes.n_routes}


def _tile_field(value: np.ndarray, kind: str, B: int, counts: dict, copy_tag) -> np.ndarray:
    if kind == "tile":
        return np.concatenate([value] * B, axis=0)
    if kind == "str":
        return np.concatenate([np.char.add(copy_tag(b), value.astype(str)) if len(value) else value for b in range(B)])
    what, _, target = kind.partition(":")
    n = counts[target]
    if what == "ptr":  # CSR: drop each copy's leading 0, shift by the rows before it
        return np.concatenate([value[:1]] + [value[1:] + b * n for b in range(B)]).astype(value.dtype)
    if what == "idx":
        return np.concatenate([np.where(value >= 0, value + b * n, value) for b in range(B)]).astype(value.dtype)
    raise ValueError(f"unknown tiling {kind!r}")


def _tile_table(obj, fields: dict, B: int, counts: dict, copy_tag, skip=()):
    out = {}
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        if f.name not in fields:
            raise TypeError(f"tile_network: field {type(obj).__name__}.{f.name} has no tiling rule (engine/batch.py)")
        out[f.name] = _tile_field(getattr(obj, f.name), fields[f.name], B, counts, copy_tag)
    return out


def _tag(b: int) -> str:
    return f"c{b}:"


def tile_network(graph: LaneGraph, inter: Intersections, routes: CompiledRoutes, n_copies: int) -> TiledNetwork:
    """``n_copies`` copies of a compiled variant as one disjoint network (see the module doc)."""
    B = int(n_copies)
    if B < 1:
        raise ValueError(f"n_copies must be >= 1, got {n_copies!r}")
    counts = _counts(graph, inter, routes)
    g = _tile_table(graph, _GRAPH_FIELDS, B, counts, _tag, skip=("source", "net_sha256"))
    # the connection key is lane * edges + next edge (kernels._find_connection): recomputed
    # for the combined counts; copies in order keep it sorted
    g["conn_key"] = g["conn_from_lane"].astype(np.int64) * (B * counts["edge"]) + g["conn_to_edge"].astype(np.int64)
    assert np.array_equal(graph.conn_key, graph.conn_from_lane.astype(np.int64) * counts["edge"] + graph.conn_to_edge)
    big_graph = LaneGraph(source=f"{graph.source} x{B}", net_sha256=graph.net_sha256, **g)
    i = _tile_table(inter, _INTER_FIELDS, B, counts, _tag, skip=("ids",))
    big_inter = Intersections(ids=tuple(_tag(b) + x for b in range(B) for x in inter.ids), **i)
    big_routes = CompiledRoutes(**_tile_table(routes, _ROUTE_FIELDS, B, counts, _tag))
    return TiledNetwork(B, big_graph, big_inter, big_routes, counts)


def concat_departures(departures: list[Departures], n_routes: int) -> tuple[Departures, np.ndarray]:
    """The copies' departures as one list (copy-major; routes shifted per copy) and the
    CSR pointer of each copy's slots."""
    ptr = np.r_[0, np.cumsum([len(d) for d in departures])].astype(np.int64)
    duration = departures[0].duration
    if any(d.duration != duration for d in departures):
        raise ValueError("all copies must have the same duration (they are stepped in lockstep)")
    merged = Departures(
        time=np.concatenate([d.time for d in departures]).astype(np.float64),
        route=np.concatenate([d.route.astype(np.int32) + b * n_routes for b, d in enumerate(departures)]).astype(np.int32),
        is_rv=np.concatenate([d.is_rv for d in departures]).astype(bool),
        routes=tuple(r for d in departures for r in d.routes),
        route_ids=tuple(_tag(b) + r for b, d in enumerate(departures) for r in d.route_ids),
        duration=duration)
    return merged, ptr


class BatchEngine(Engine):
    """B copies of one scenario as one :class:`Engine` (see the module doc).

    ``network``: :func:`tile_network` of the scenario's variant (build it once, reuse it
    across episodes); ``departures``: one :class:`Departures` per copy.
    """

    def __init__(self, network: TiledNetwork, departures: list[Departures], config: EngineConfig | None = None,
                 duration: float | None = None):
        if len(departures) != network.n_copies:
            raise ValueError(f"{len(departures)} departure lists for {network.n_copies} copies")
        self.network = network
        self.n_copies = network.n_copies
        self.counts = network.counts
        merged, self.vehicle_ptr = concat_departures(departures, self.counts["route"])
        super().__init__(network.graph, network.inter, network.routes, merged, config, duration)
        n = len(merged)
        self.vehicle_copy = np.repeat(np.arange(self.n_copies), np.diff(self.vehicle_ptr)).astype(np.int64)
        # insertion: every departure in time order (ties: slot order), due from a pointer on
        self._by_time = np.argsort(self.depart_time, kind="stable")
        self._times_sorted = self.depart_time[self._by_time]
        self._due_end = 0
        self._waiting = np.zeros(0, np.int64)  # due, not yet inserted (sorted by slot)
        self._active = _frozen(np.zeros(0, np.int64))
        self.metrics = BatchMetrics(self)
        assert n == self.vehicle_ptr[-1]

    # -- per-copy views ----------------------------------------------------------------
    def local(self, vehicles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(copy index, slot id within the copy) of combined slots ``vehicles``."""
        v = np.asarray(vehicles, np.int64)
        c = self.vehicle_copy[v]
        return c, v - self.vehicle_ptr[c]

    def copy_state(self, b: int) -> dict[str, np.ndarray]:
        """Copy ``b``'s vehicle arrays as its single run has them (lanes in its own ids)."""
        s = slice(int(self.vehicle_ptr[b]), int(self.vehicle_ptr[b + 1]))
        lane = self.lane[s]
        return {"state": self.state[s].copy(), "pos": self.pos[s].copy(), "speed": self.speed[s].copy(),
                "lane": np.where(lane >= 0, lane - b * self.counts["lane"], lane), "k": self.k[s].copy(),
                "zone_wait": self.zone_wait[s].copy(), "rv_cmd": self.rv_cmd[s].copy()}

    def copy_requests(self, b: int) -> dict[str, np.ndarray]:
        """Copy ``b``'s :meth:`Engine.decision_requests`, in its own ids (as its single run gives them)."""
        req = self.decision_requests()
        lo, hi = self.vehicle_ptr[b], self.vehicle_ptr[b + 1]
        keep = (req["vehicle"] >= lo) & (req["vehicle"] < hi)
        out = {k: v[keep] for k, v in req.items()}
        out["vehicle"] = out["vehicle"] - lo
        out["intersection"] = out["intersection"] - b * self.counts["inter"]
        out["direction"] = out["direction"] - b * self.counts["dir"]
        return out

    # -- per-step fixed costs ------------------------------------------------------------
    @property
    def active(self) -> np.ndarray:
        # kept up to date where the state changes (insertions, arrivals) instead of a scan of
        # every slot of every copy at each of the ~7 reads of a step; read-only, as shared
        return self._active

    def _transitions(self, act: np.ndarray, exit_room: np.ndarray) -> None:
        super()._transitions(act, exit_room)
        self._drop_arrived()

    def _on_junction_entry(self, veh: np.ndarray, link: np.ndarray) -> None:
        self._drop_arrived()  # called inside _transitions, after the kernel moved vehicles off
        super()._on_junction_entry(veh, link)

    def _drop_arrived(self) -> None:
        a = self._active
        self._active = _frozen(a[self.state[a] == ACTIVE])

    def _accumulate_zone_time(self, zone: np.ndarray) -> None:
        super()._accumulate_zone_time(zone)
        self._zone_now = (self.step_index, zone)  # this step's zone members (step() just computed them)

    def zone_members(self, act: np.ndarray | None = None) -> np.ndarray:
        # the observations ask for all of them again after the step: the same array, not recomputed
        if act is None and getattr(self, "_zone_now", (-1,))[0] == self.step_index and self.step_index > 0:
            return self._zone_now[1]
        return super().zone_members(act)

    def _apply_commands(self, vehicles, actions) -> None:
        # Engine's checks with a mark array instead of isin/unique (sorts): the same errors
        vehicles = np.asarray(vehicles, dtype=np.int64).reshape(-1)
        actions = np.asarray(actions).reshape(-1)
        if vehicles.shape != actions.shape or len(vehicles) == 0:
            return super()._apply_commands(vehicles, actions)
        n = len(self.state)
        count = np.bincount(vehicles[(vehicles >= 0) & (vehicles < n)], minlength=n)
        awaiting = np.zeros(n, bool)
        awaiting[self._requests] = True
        inside = (vehicles >= 0) & (vehicles < n)
        if not (inside.all() and awaiting[vehicles].all() and count.max() <= 1 and
                ((actions == STOP) | (actions == GO)).all()):
            return super()._apply_commands(vehicles, actions)  # raises the engine's error
        self.rv_cmd[vehicles] = actions.astype(np.int8)

    def collided_foe_rows(self) -> np.ndarray:
        """The rows of :meth:`Engine.collisions_now` that are True, sorted."""
        g = self.graph
        act = self.active
        inside = act[g.lane_internal[self.lane[act]]]
        return covered_crossing_rows(inside, self.lane, self.pos, self.length, g.lane_link, g.lane_link_offset,
                                     g.foe_ptr, g.foe_cross_self, g.foe_reverse)

    # -- insertion -------------------------------------------------------------------
    def _insert(self) -> None:
        # the single engine takes the pending vehicles up to its searchsorted end; the
        # copies' times are sorted per copy only, so the due ones come from a global order
        end = int(np.searchsorted(self._times_sorted, self.time + 1e-9, side="right"))
        if end > self._due_end:
            self._waiting = np.union1d(self._waiting, self._by_time[self._due_end:end]).astype(np.int64)
            self._due_end = end
        if len(self._waiting) == 0:
            return
        cand = self._waiting
        self._waiting = np.zeros(0, np.int64)  # refilled below with those still not inserted
        g, r = self.graph, self.routes
        insert_vehicles(cand, self.time, self.config.depart_speed, self.state, self.lane, self.pos, self.speed, self.k,
                        self.insert_time, self.length, self.min_gap, self.speed_factor, self.route_base,
                        self.route_len, r.edges, g.edge_lane_ptr, g.edge_lanes, g.lane_passenger, g.lane_speed,
                        self._lane_rear_space(), *self._reach, self._incoming_spare)
        self._waiting = cand[self.state[cand] == PENDING]
        new = cand[self.state[cand] == ACTIVE]
        if len(new):
            self._active = _frozen(np.union1d(self._active, new).astype(np.int64))


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def _dyadic(x: float, max_bits: int = 20) -> bool:
    """Is ``x`` a multiple of 2**-max_bits (1, 0.5, 0.25 but not 0.1), so that sums of its
    multiples (up to 2**(52 - max_bits)) are exact in any order?"""
    return Fraction(float(x)).denominator <= (1 << max_bits)


class BatchMetrics(MetricsRecorder):
    """:class:`MetricsRecorder` with every figure kept per copy.

    The per-intersection and per-junction records are per copy already (their columns
    are the copies' intersections and junctions); the run-wide ones (active vehicles,
    queue waiting, vehicle-updates, RV hold, counters) get a copy axis. ``summary(b)``
    runs the single recorder's summary on copy ``b``'s slices (a list of all copies' for
    ``b=None``): the same numbers in the same order, so the same result to the digit.
    """

    def __init__(self, engine: BatchEngine):
        super().__init__(engine)
        B, steps = engine.n_copies, engine.n_steps
        self.copy_active = np.zeros((steps, B), np.int32)
        self.copy_queue_wait = np.full((steps, B), np.nan)
        self.copy_updates = np.zeros(B, np.int64)
        self.copy_max_hold = np.zeros(B)
        self.copy_forced = np.zeros(B, np.int64)
        self.copy_rv_conflicts = np.zeros(B, np.int64)
        self.copy_merge_overlaps = np.zeros(B, np.int64)
        self.copy_collisions = np.zeros(B, np.int64)
        # zone waiting clocks are sums of dt: with a dyadic dt (1 s, 0.5 s, ...) every sum of
        # them is exact, so per-copy means by bincount equal the single run's np.mean
        self._exact_sums = _dyadic(engine.dt)
        self._collided_prev = np.zeros(0, np.int64)

    def record_step(self, act: np.ndarray, zone: np.ndarray) -> None:
        e = self.e
        s = e.step_index - 1
        B = e.n_copies
        n_i = e.inter.n
        cp = e.vehicle_copy
        self.vehicle_updates += int(len(act))
        self.active_count[s] = len(act)
        per = np.bincount(cp[act], minlength=B)
        self.copy_active[s] = per
        self.copy_updates += per
        if len(e.forced_now):
            self.copy_forced += np.bincount(cp[e.forced_now], minlength=B)
        if len(act) == 0:
            return
        zv = zone
        waiting = e.speed[zv] < e.config.waiting_speed
        wv = zv[waiting]
        held = wv[e.is_rv[wv] & (e.rv_cmd[wv] == STOP)]
        if len(held):
            np.maximum.at(self.copy_max_hold, cp[held], e.hold[held])
            self.max_hold = max(self.max_hold, float(e.hold[held].max()))
        ctrl = e.routes.xing_ctrl[e.xing[zv]] if len(zv) else np.zeros(0, np.int32)
        self.zone_count[s] = np.bincount(ctrl, minlength=n_i)
        self.zone_rv[s] = np.bincount(ctrl, weights=e.is_rv[zv], minlength=n_i)
        self.zone_waiting[s] = np.bincount(ctrl[waiting], minlength=n_i)
        if len(wv):
            self._queue_wait(s, cp[wv], e.zone_wait[wv])
        # Engine.collisions_now as sparse rows: its dense mask over every foe row of every
        # copy would cost B times a single run's per step
        both = e.collided_foe_rows()
        rows = np.setdiff1d(both, self._collided_prev, assume_unique=True)
        self._collided_prev = both
        if len(rows):
            g = e.graph
            src = np.searchsorted(g.foe_ptr, rows, side="right") - 1
            pair_first = src < g.foe_link[rows]
            j = g.link_junction[src[pair_first]]
            self.collisions += int(pair_first.sum())
            np.add.at(self.collisions_per_junction, j, 1)
            self.copy_collisions += np.bincount(j // e.counts["junction"], minlength=B)

    def _queue_wait(self, s: int, copies: np.ndarray, values: np.ndarray) -> None:
        B = self.e.n_copies
        if self._exact_sums:
            n = np.bincount(copies, minlength=B)
            tot = np.bincount(copies, weights=values, minlength=B)
            has = n > 0
            self.copy_queue_wait[s, has] = tot[has] / n[has]
        else:  # sums in another order could differ in the last digit: the single run's np.mean per copy
            bounds = np.searchsorted(copies, np.arange(B + 1))  # copies are sorted (slots are copy-major)
            for b in np.flatnonzero(np.diff(bounds)):
                self.copy_queue_wait[s, b] = float(values[bounds[b]:bounds[b + 1]].mean())

    def record_merge_overlaps(self, veh: np.ndarray) -> None:
        super().record_merge_overlaps(veh)
        if len(veh):
            self.copy_merge_overlaps += np.bincount(self.e.vehicle_copy[veh], minlength=self.e.n_copies)

    def record_conflicts(self, junction: np.ndarray, conflict: np.ndarray, rv_caused: np.ndarray) -> None:
        super().record_conflicts(junction, conflict, rv_caused)
        rv = np.asarray(rv_caused, bool)
        if rv.any():
            self.copy_rv_conflicts += np.bincount(junction[rv] // self.e.counts["junction"], minlength=self.e.n_copies)

    # -- results ---------------------------------------------------------------------
    def summary(self, copy: int | None = None):
        """Copy ``copy``'s summary, as its single run's ``metrics.summary()``; all copies' (a list) for None."""
        if copy is None:
            p = self.passages()
            return [_copy_recorder(self, b, p).summary() for b in range(self.e.n_copies)]
        return _copy_recorder(self, int(copy)).summary()


class _CopyView:
    """Copy ``b``'s slice of a batch engine, with the attributes the summary reads."""

    def __init__(self, e: BatchEngine, b: int, inter):
        s = slice(int(e.vehicle_ptr[b]), int(e.vehicle_ptr[b + 1]))
        self.config, self.dt, self.duration, self.time, self.step_index = e.config, e.dt, e.duration, e.time, e.step_index
        self.inter = inter
        for name in ("insert_time", "depart_time", "state", "arrive_time", "hold", "is_rv"):
            setattr(self, name, getattr(e, name)[s])


def _single_inter(e: BatchEngine) -> SimpleNamespace:
    """What a copy's summary reads of its intersections: their count and (copy 0's = the
    single network's) junctions."""
    n_i = e.counts["inter"]
    return SimpleNamespace(n=n_i, junction=e.inter.junction[:n_i])


def _copy_recorder(m: BatchMetrics, b: int, passages: dict | None = None) -> MetricsRecorder:
    e = m.e
    c = e.counts
    I, J = c["inter"], c["junction"]
    ci, cj = slice(b * I, (b + 1) * I), slice(b * J, (b + 1) * J)
    r = MetricsRecorder.__new__(MetricsRecorder)
    r.e = _CopyView(e, b, _single_inter(e))
    r.zone_count, r.zone_rv, r.zone_waiting = m.zone_count[:, ci], m.zone_rv[:, ci], m.zone_waiting[:, ci]
    r.queue_wait_mean = m.copy_queue_wait[:, b]
    r.active_count = m.copy_active[:, b]
    r.conflicts_per_junction = m.conflicts_per_junction[cj]
    r.collisions_per_junction = m.collisions_per_junction[cj]
    r.rv_conflicts = int(m.copy_rv_conflicts[b])
    r.forced_commits = int(m.copy_forced[b])
    r.merge_overlaps = int(m.copy_merge_overlaps[b])
    r.collisions = int(m.copy_collisions[b])
    r.vehicle_updates = int(m.copy_updates[b])
    r.max_hold = float(m.copy_max_hold[b])
    p = passages if passages is not None else m.passages()
    keep = p["intersection"] // I == b if I else np.zeros(len(p["vehicle"]), bool)
    lo = e.vehicle_ptr[b]
    # one chunk in the single run's order (time, then slot): passages() concatenates the same values
    r._passages = [(p["vehicle"][keep] - lo, p["intersection"][keep] - b * I, p["direction"][keep] - b * c["dir"],
                    p["waiting"][keep], p["time"][keep], p["is_rv"][keep], p["hold"][keep])] if keep.any() else []
    return r
