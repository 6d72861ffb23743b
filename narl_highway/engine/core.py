"""The vectorized mixed-traffic engine.

State lives in preallocated arrays indexed by *slot* = departure index (so a vehicle's
id is stable from departure to arrival). A step is a fixed sequence of whole-array
operations and compiled kernels (:mod:`.kernels`): insertion, a sort by (lane, position)
that yields every leader, a bounded look-ahead across lane ends for the lane-front
vehicles, junction decisions for those same vehicles, IDM, movement with lane
transitions, and metric accumulation. There is no Python loop over vehicles and no
all-pairs comparison.

Simplifications against SUMO (docs/semantics.md): no lane changing on an edge (but for
the option ``lane_change="pass_standing"``, :mod:`.lanechange`): a vehicle picks, when
it enters an edge, the lane with the most free space among those that connect to its
next edge and lead on farthest along its route (up to
``strategic_lookahead`` m, :func:`.kernels.choose_lane`);
vehicles decide at junction lines and, on links with an internal junction, at its wait
point; right of way sees, for each lane-front vehicle, the first few junction links on
its way within ``approach_horizon``.
"""
from __future__ import annotations

import numpy as np

from ..demand import Departures
from ..network.intersections import Intersections
from ..network.lanegraph import SIG_GREEN_MINOR, SIG_OFF, LaneGraph
from ..network.routes import CompiledRoutes
from ..semantics import GO, STOP
from .config import EngineConfig
from .following import integrate, lane_leaders, order_by_lane
from .idm import idm_acceleration
from .lanechange import incoming_vehicles, pass_standing
from .kernels import (Approaches, JunctionDecisions, JunctionRules, JunctionTables, VehicleState, covered_crossing_rows,
                      entry_conflicts,
                      insert_vehicles, junction_blocked, lane_rear_space, link_leaders, link_members, lookahead,
                      merge_leaders, reach_table, tl_phases, transitions)
from .invariants import StepSnapshot, check_step
from .metrics import MetricsRecorder

PENDING, ACTIVE, ARRIVED = 0, 1, 2
NO_COMMAND = -1
_INF = np.inf


class EngineError(RuntimeError):
    """Misuse of the engine: bad commands, stepping a finished run."""


class Engine:
    #: the engine moves its vehicles itself (a backend that mirrors another simulator's
    #: movement sets this False: its physics are not this engine's to check)
    moves_vehicles = True

    def __init__(self, graph: LaneGraph, inter: Intersections, routes: CompiledRoutes, departures: Departures,
                 config: EngineConfig | None = None, duration: float | None = None):
        self.config = config or EngineConfig()
        self.config.validate()
        self.graph, self.inter, self.routes = graph, inter, routes
        if self.config.junction_mode == "rv" and inter.n == 0:
            raise ValueError("junction_mode 'rv' needs a scenario with controlled intersections")
        n = len(departures)
        if n and (departures.route.min() < 0 or departures.route.max() >= routes.n_routes):
            raise ValueError(f"departures refer to route {int(departures.route.max())}, but the scenario has {routes.n_routes}")
        self.departures = departures
        self.duration = float(duration if duration is not None else departures.duration)
        if not np.isfinite(self.duration) or self.duration <= 0:
            raise ValueError(f"duration must be > 0, got {duration!r}")
        self.dt = self.config.step_length
        self.n_steps = int(round(self.duration / self.dt))
        self.time = 0.0
        self.step_index = 0
        c = self.config
        # -- per-vehicle state (slot = departure index) --------------------------------
        self.state = np.zeros(n, np.int8)
        self.depart_time = departures.time.astype(np.float64)
        self.is_rv = departures.is_rv.astype(bool)
        self.route = departures.route.astype(np.int32)
        self.route_base = routes.edge_ptr[self.route].astype(np.int32)
        self.route_len = (routes.edge_ptr[self.route + 1] - routes.edge_ptr[self.route]).astype(np.int32)
        self.k = np.zeros(n, np.int32)  # index of the current (or last normal) edge in the route
        self.lane = np.full(n, -1, np.int32)
        self.pos = np.zeros(n)  # m, front bumper along the lane
        self.speed = np.zeros(n)
        self.insert_time = np.full(n, np.nan)
        self.arrive_time = np.full(n, np.nan)
        self.xing = routes.xing_ptr[self.route].astype(np.int32)  # next controlled crossing
        self.xing_end = routes.xing_ptr[self.route + 1].astype(np.int32)
        self.zone_wait = np.zeros(n)  # s waited in the current control zone
        self.stand_time = np.zeros(n)  # s stood still without a break (SUMO's getWaitingTime), for impatience
        self.rv_cmd = np.full(n, NO_COMMAND, np.int8)
        self.committed = np.zeros(n, bool)  # RV past the point where it can still stop
        self.hold = np.zeros(n)  # s held stopped under a Stop command in the current zone
        self.rv_conflict = np.zeros(n, bool)  # set on entering a junction with a conflict
        self.entered_go = np.zeros(n, bool)  # RV inside a controlled junction it entered on Go
        self.link_entry = np.full(n, _INF)  # s: when the vehicle entered its last junction link (junction leaders)
        # lane a vehicle inside a junction will leave it onto (chosen as it enters); on a
        # normal lane, the choice its look-ahead made for the next junction (-1: none)
        self.exit_target = np.full(n, -1, np.int32)
        # per lane, how far short of its start the vehicles about to enter it from a junction
        # can stop (m; inf: none coming): a vehicle is not inserted in front of one that
        # could not stop for it, as SUMO checks an insertion's followers
        self._incoming_spare = np.full(graph.n_lanes, _INF)
        types = [c.rv if rv else c.hv for rv in self.is_rv.tolist()] if n else []
        self.length = np.array([t.length for t in types], dtype=np.float64)
        self.min_gap = np.array([t.min_gap for t in types], dtype=np.float64)
        self.accel = np.array([t.accel for t in types], dtype=np.float64)
        self.decel = np.array([t.decel for t in types], dtype=np.float64)
        self.emergency = np.array([t.emergency_decel for t in types], dtype=np.float64)
        self.tau = np.array([t.tau for t in types], dtype=np.float64)
        self.delta = np.array([t.delta for t in types], dtype=np.float64)
        self.speed_factor = np.array([t.speed_factor for t in types], dtype=np.float64)
        # -- static lookups ---------------------------------------------------------------
        g = graph
        self._reach = reach_table(routes.edge_ptr, routes.edges, g, c.strategic_lookahead)  # for choose_lane
        # each lane's index within its edge (lane_change='pass_standing' looks at the neighbours)
        self._lane_slot = np.zeros(g.n_lanes, np.int64)
        self._lane_slot[g.edge_lanes] = np.arange(len(g.edge_lanes)) - np.repeat(g.edge_lane_ptr[:-1],
                                                                               np.diff(g.edge_lane_ptr))
        self.lane_changes = 0  # lane changes along an edge so far (lane_change='pass_standing')
        self._link_ctrl = inter.junction_ctrl[g.link_junction] if g.n_links else np.zeros(0, np.int32)
        self._rv_mode = c.junction_mode == "rv"
        self._signal_mode = c.junction_mode == "signal"
        # links whose signals run: all of a signalized net's in signal mode; in the other
        # modes those of the intersections a partly signalized scenario keeps (inter.kept_signal)
        kept_link = (self._link_ctrl >= 0) & np.r_[inter.kept_signal, False][self._link_ctrl]  # -1: not controlled
        self._link_signalled = (g.link_tl >= 0) & (True if self._signal_mode else kept_link)
        self._any_signal = bool(self._link_signalled.any())
        self._any_kept = bool(inter.kept_signal.any())
        self._xing_line_padded = np.r_[routes.xing_line, _INF]  # index -1: no crossing left
        # links with an internal junction (SUMO's cont="1", internal lane split in two):
        # the first internal lane ends at the wait point where a turn waits inside
        first = g.link_first_lane
        nxt = np.where(first >= 0, g.lane_next[np.maximum(first, 0)], -1)
        cont = (first >= 0) & (nxt >= 0) & g.lane_internal[np.maximum(nxt, 0)]
        self._wait_lane = np.where(cont, first, -1).astype(np.int32)
        self._link_wait = np.where(cont, g.lane_length[np.maximum(first, 0)], _INF)
        self._lane_is_wait = np.zeros(g.n_lanes, bool)
        self._lane_is_wait[first[cont]] = True
        # internal lanes of controlled junctions: an RV there has entered and is no longer
        # controlled (inside a small uncontrolled junction of its zone it still is: a Stop
        # can halt it there, just short of the line, and left out of the requests it would
        # never hear Go)
        self._lane_in_controlled = g.lane_internal & (
            self._link_ctrl[np.maximum(g.lane_link, 0)] >= 0 if g.n_links else np.zeros(g.n_lanes, bool))
        # links that yield at their line to some foe (SUMO's minor links, foe_visibility)
        owner = np.repeat(np.arange(g.n_links), np.diff(g.foe_ptr))
        self._link_minor = np.zeros(g.n_links, bool)
        self._link_minor[owner[g.foe_yield & (g.foe_cross_self < self._link_wait[owner])]] = True
        # links that yield at their wait point (inside the junction): minor_links='wait_point'
        self._link_minor_at_wait = np.zeros(g.n_links, bool)
        self._link_minor_at_wait[owner[g.foe_yield & (g.foe_cross_self >= self._link_wait[owner])]] = True
        if c.minor_links == "state":
            # SUMO's MSLink::havePriority (a lower-case link state): a left turn that yields
            # only at its wait point inside is a minor link at its line too
            known = g.link_priority >= 0
            self._link_minor = np.where(known, g.link_priority == 0, self._link_minor)
        # right of way's static tables and rule parameters (kernels.junction_blocked)
        # per foe pair (i, j): does j yield to i too (the reverse pair's response bit)
        foe_yield_back = np.where(g.foe_reverse >= 0, g.foe_yield[np.maximum(g.foe_reverse, 0)], False)
        # links of right-before-left junctions (SUMO's equal links)
        link_equal = np.isin(g.junction_type, ("right_before_left", "left_before_right"))[g.link_junction] \
            if g.n_links else np.zeros(0, bool)
        self._junction_tables = JunctionTables(
            self._link_ctrl, self._wait_lane, self._link_wait, g.link_length, g.lane_link, g.lane_link_offset,
            g.foe_ptr, g.foe_link, g.foe_yield, foe_yield_back, g.foe_cross_self, g.foe_cross_other, g.lane_speed,
            link_equal, g.link_first_lane, g.link_to_lane)
        self._junction_rules = JunctionRules(
            float(self.dt), float(c.gap_acceptance), float(c.approach_horizon), bool(c.keep_clear), self._rv_mode,
            float(c.waiting_speed), c.yield_clearance == "link", float(c.time_to_impatience),
            c.leave_speed == "follow", c.foe_arrival == "accelerating", c.inside_foes == "follow",
            c.standing_foes == "request", c.inside_foes == "hold_link", c.inside_timing == "timed",
            c.approach_speed == "limit", c.merge_speeds == "sumo", c.impatient_arrival == "sumo")
        self._signals_at = None  # (time, link signal codes): _link_signals' value for that time
        self.metrics = MetricsRecorder(self)
        self.forced_now = np.zeros(0, np.int64)  # vehicles that made a forced commit in the last step
        self._requests = np.zeros(0, np.int64)
        self.last_entries = _empty_entries()

    # ================================================================================
    @property
    def done(self) -> bool:
        return self.step_index >= self.n_steps

    @property
    def active(self) -> np.ndarray:
        return np.flatnonzero(self.state == ACTIVE)

    def decision_requests(self) -> dict[str, np.ndarray]:
        """RVs in a control zone that have not entered the junction (only in ``rv`` mode).

        Keys: ``vehicle`` (slot ids), ``intersection``, ``direction`` (global direction
        index), ``movement`` (DIR_CODES), ``distance`` (m to the stop line), ``speed``,
        ``command`` (current command, -1 none).
        """
        v = self._requests
        x = self.xing[v]
        return {
            "vehicle": v.copy(),
            "intersection": self.routes.xing_ctrl[x] if len(v) else np.zeros(0, np.int32),
            "direction": self.routes.xing_dir[x] if len(v) else np.zeros(0, np.int32),
            "movement": self.routes.xing_movement[x] if len(v) else np.zeros(0, np.int8),
            "distance": self._line_distance(v),
            "speed": self.speed[v].copy(),
            "command": self.rv_cmd[v].copy(),
        }

    # ================================================================================
    def step(self, vehicles=None, actions=None) -> None:
        """Advance one step. ``vehicles``/``actions``: Stop(0)/Go(1) for awaiting RVs."""
        if self.done:
            raise EngineError(f"the run is finished (t = {self.time:g} s of {self.duration:g} s); reset to run again")
        if vehicles is not None:
            self._apply_commands(vehicles, actions)
        checking = self.config.check_invariants and self.moves_vehicles
        before = StepSnapshot.take(self) if checking else None
        self.forced_now = np.zeros(0, np.int64)
        self.last_entries = _empty_entries()
        self._move()
        self.time = (self.step_index + 1) * self.dt
        self.step_index += 1
        act = self.active
        zone = self.zone_members(act)
        self._accumulate_zone_time(zone)
        self.metrics.record_step(act, zone)
        self._requests = self._compute_requests(act) if self._rv_mode else np.zeros(0, np.int64)
        if checking:
            check_step(self, before)

    def run(self, controller=None, progress=None) -> None:
        """Step to the end; ``controller(engine) -> (vehicles, actions)`` in rv mode."""
        while not self.done:
            if controller is not None and len(self._requests):
                self.step(*controller(self))
            else:
                self.step()
            if progress is not None:
                progress(self)

    # ================================================================================
    def _move(self) -> None:
        """The movement of one step: insertions, then driving (IDM, lane transitions and
        junction entries). Runs before the clock advances; another backend (SUMO) replaces
        this whole step with its own and publishes the entries in ``last_entries``."""
        self._insert()
        act = self.active
        if len(act) == 0:
            return
        order = order_by_lane(self.lane[act], self.pos[act])
        if self.config.lane_change == "pass_standing" and self._pass_standing(act[order]):
            order = order_by_lane(self.lane[act], self.pos[act])  # lanes changed: sort again
        self._advance(act, order)

    def _pass_standing(self, s_act: np.ndarray) -> int:
        """lane_change='pass_standing' (the default): vehicles behind a standing leader move
        to a free neighbouring lane (engine/lanechange.py). ``s_act``: the active vehicles by
        (lane, position). Returns how many changed lane."""
        g = self.graph
        incoming = incoming_vehicles(s_act, self.lane, self.pos, self.exit_target, self.route_base, self.route_len,
                                     self.k, self.routes.edges, g.lane_internal, g.lane_length, g.lane_link,
                                     g.lane_link_offset, g.link_length, g.conn_key, g.conn_to_lane, g.n_edges)
        v, new = pass_standing(s_act, self.lane, self.pos, self.speed, self.length, self.min_gap, self.decel,
                               self.route_base, self.route_len, self.k, g.lane_internal, g.lane_edge, g.lane_length,
                               g.lane_passenger, self._lane_slot, g.edge_lane_ptr, g.edge_lanes, *self._reach,
                               *incoming, float(self.config.waiting_speed), float(self.dt))
        self.lane[v] = new
        self.lane_changes += len(v)
        return len(v)

    def _apply_commands(self, vehicles, actions) -> None:
        vehicles = np.asarray(vehicles, dtype=np.int64).reshape(-1)
        actions = np.asarray(actions).reshape(-1)
        if vehicles.shape != actions.shape:
            raise EngineError(f"{len(vehicles)} vehicles but {len(actions)} actions")
        if len(vehicles) == 0:
            return
        if not np.isin(actions, (STOP, GO)).all():
            raise EngineError(f"actions must be 0 (Stop) or 1 (Go), got {np.unique(actions).tolist()}")
        bad = ~np.isin(vehicles, self._requests)
        if bad.any():
            raise EngineError(f"vehicles {vehicles[bad][:10].tolist()} are not awaiting a decision")
        if len(np.unique(vehicles)) != len(vehicles):
            raise EngineError("a vehicle was given more than one command")
        self.rv_cmd[vehicles] = actions.astype(np.int8)

    def _insert(self) -> None:
        g, r = self.graph, self.routes
        end = int(np.searchsorted(self.depart_time, self.time + 1e-9, side="right"))
        cand = np.flatnonzero(self.state[:end] == PENDING)
        if len(cand) == 0:
            return
        insert_vehicles(cand, self.time, self.config.depart_speed, self.state, self.lane, self.pos, self.speed, self.k,
                        self.insert_time, self.length, self.min_gap, self.speed_factor, self.route_base,
                        self.route_len, r.edges, g.edge_lane_ptr, g.edge_lanes, g.lane_passenger, g.lane_speed,
                        self._lane_rear_space(), *self._reach, self._incoming_spare)

    def _lane_rear_space(self) -> np.ndarray:
        """Per lane: free length from its start to the rearmost vehicle's rear (lane length if empty)."""
        return lane_rear_space(self.active, self.lane, self.pos, self.length, self.graph.lane_length)

    def _coord(self, v: np.ndarray) -> np.ndarray:
        """Route coordinate of the front bumper."""
        g, r = self.graph, self.routes
        flat = self.route_base[v] + self.k[v]
        lane = self.lane[v]
        internal = g.lane_internal[lane]
        base = r.edge_start[flat] + np.where(internal, r.edge_len[flat] + g.lane_link_offset[lane], 0.0)
        return base + self.pos[v]

    def in_control_zone(self, v: np.ndarray) -> np.ndarray:
        """Is each vehicle ``v`` within ``control_zone_length`` m (along its route) before its
        next controlled stop line? The one zone test (metrics, requests, observations)."""
        d = self._line_distance(v)
        return (d <= self.config.control_zone_length) & (d >= -1e-6)

    def zone_members(self, act: np.ndarray | None = None) -> np.ndarray:
        """The active vehicles (of ``act``) in a control zone on a normal lane: those whose
        waiting counts (docs/semantics.md)."""
        act = self.active if act is None else act
        if len(act) == 0:
            return act
        return act[self.in_control_zone(act) & ~self.graph.lane_internal[self.lane[act]]]

    def _accumulate_zone_time(self, zone: np.ndarray) -> None:
        """The per-vehicle zone clocks, after a step: s waited in the zone, and s held by a Stop."""
        waiting = zone[self.speed[zone] < self.config.waiting_speed]
        self.zone_wait[waiting] += self.dt
        held = waiting[self.is_rv[waiting] & (self.rv_cmd[waiting] == STOP)]
        self.hold[held] += self.dt

    def _line_distance(self, v: np.ndarray) -> np.ndarray:
        """Distance (m) to the next controlled stop line; inf when none is left on the route."""
        has = self.xing[v] < self.xing_end[v]
        line = self._xing_line_padded[np.where(has, self.xing[v], -1)]
        return line - self._coord(v)

    # ================================================================================
    def _advance(self, act: np.ndarray, order: np.ndarray) -> None:
        """``order``: ``act`` sorted by (lane, position)."""
        g, c, dt = self.graph, self.config, self.dt
        lane, pos, v = self.lane[act], self.pos[act], self.speed[act]
        # --- leaders on the same lane --------------------------------------------------
        gap, lead_v, front, lane_rear, lane_rear_speed = lane_leaders(order, act, self.lane, self.pos, self.speed,
                                                                      self.length, g.n_lanes)
        # --- look ahead across lane ends for the front vehicles --------------------------
        # inside junctions: where each vehicle will leave (chosen on entering), and how far
        ii = np.flatnonzero(g.lane_internal[lane])
        iv = act[ii]
        i_link = g.lane_link[lane[ii]]
        i_front = g.lane_link_offset[lane[ii]] + pos[ii]
        i_vpos = i_front - g.link_length[i_link]  # the front, from the exit lane's start (<= 0)
        i_target = self.exit_target[iv]
        # lane choices at a junction's exit count the vehicles inside heading to each lane
        rear_space = np.minimum(lane_rear, g.lane_length)
        np.minimum.at(rear_space, i_target, i_vpos - self.length[iv])
        fi = np.flatnonzero(front)
        fv = act[fi]
        horizon = np.maximum(c.approach_horizon, v[fi] ** 2 / (2 * self.decel[fv]) + v[fi] * 3)
        r = self.routes
        limit_ahead = c.approach_speed == "limit"
        gap_f, lead_f, first_link, exit_lane, exits, exit_dists, app_link, app_dist, v_cap_f = lookahead(
            fv, lane[fi], pos[fi], self.k[fv], horizon, self.route_base, self.route_len, r.edges, g.lane_internal,
            g.lane_next, g.lane_length, g.lane_passenger, g.edge_lane_ptr, g.edge_lanes, g.conn_key, g.conn_to_lane,
            g.conn_link, g.n_edges, g.link_first_lane, g.link_to_lane, g.link_length, lane_rear, lane_rear_speed,
            rear_space, c.max_lookahead_lanes, c.strategic_lookahead, self.exit_target, *self._reach, g.lane_speed,
            self.speed_factor, self.decel, dt, limit_ahead)
        gap[fi] = gap_f
        lead_v[fi] = lead_f
        # the exit lane a front vehicle saw is the one it takes if it enters in this step
        outside = ~g.lane_internal[lane[fi]]
        self.exit_target[fv[outside]] = exit_lane[outside]
        # --- junction decisions ----------------------------------------------------------
        # At the line of each of the next links on a front vehicle's way (not only the
        # first: over a short lane, or from inside a small junction, the next line is within
        # braking distance and must be decided now, or the vehicle would be carried through
        # it unchecked), and at the wait point of a link with an internal junction.
        stop_dist = np.full(len(act), _INF)  # distance to a point the vehicle must halt at
        rows, slot_j = np.nonzero(app_link >= 0)
        link = app_link[rows, slot_j]
        first = (slot_j == 0) & (exit_lane[rows] >= 0)
        exit_to = np.where(first, exit_lane[rows], g.link_to_lane[link])
        d_line = app_dist[rows, slot_j]
        # wait points: of the link a vehicle is in (on its first internal lane), and of
        # the links ahead (so that it brakes in time to halt there)
        inside = np.flatnonzero(self._lane_is_wait[lane[fi]])
        ahead = np.flatnonzero(np.isfinite(self._link_wait[link]))
        w_row = np.concatenate((inside, rows[ahead]))
        w_link = np.concatenate((g.lane_link[lane[fi[inside]]], link[ahead]))
        w_d_link = np.concatenate((-pos[fi[inside]], d_line[ahead]))  # distance to the link's start
        n_line = len(rows)
        e_row = np.concatenate((rows, w_row))
        if len(e_row):
            e_link = np.concatenate((link, w_link)).astype(np.int64)
            wait_at = self._link_wait[e_link]
            at_wait = np.concatenate((np.zeros(n_line, bool), np.ones(len(w_row), bool)))
            d_link = np.concatenate((d_line, w_d_link))
            d_stop = np.where(at_wait, d_link + wait_at, d_link)
            cross_lo = np.where(at_wait, wait_at, 0.0)
            cross_hi = np.where(at_wait, _INF, wait_at)
            exit_all = np.concatenate((exit_to, g.link_to_lane[w_link])).astype(np.int64)
            blocked, forced = self._junction_blocked(act, fv[e_row], e_link, d_stop, d_link, cross_lo, cross_hi,
                                                     at_wait, exit_all, fv, self._foe_approaches(fv, app_link, app_dist),
                                                     app_dist, lane_rear, lane_rear_speed)
            np.minimum.at(stop_dist, fi[e_row[blocked]], d_stop[blocked])
            if c.foe_visibility > 0:
                # SUMO (MSVehicle::processLinkApproaches): on a link that yields, a vehicle
                # farther than the foe visibility distance from its line approaches as if to
                # halt there, even when its way is free; it commits only within that distance
                lv = fv[rows]
                sig = self._link_signals()[link]
                vv = self.speed[lv]
                far = (np.where(sig < 0, self._link_minor[link], sig == SIG_GREEN_MINOR) & ~blocked[:n_line]
                       & (d_line > c.foe_visibility) & (vv * vv / (2.0 * self.decel[lv]) <= d_line + 0.5))
                if self._rv_mode:  # an RV's Go (or a forced commit) overrides it, as every yield duty
                    far &= ~(self.is_rv[lv] & ((self.rv_cmd[lv] == GO) | self.committed[lv]) & (self._link_ctrl[link] >= 0))
                np.minimum.at(stop_dist, fi[rows[far]], d_line[far])
                if c.minor_links == "wait_point" and len(w_row):
                    # and at the wait point of a link that yields there (SUMO's internal
                    # junction link is a minor link of its own): a left turn slows inside,
                    # towards its wait point, not before its line
                    wl = e_link[n_line:]
                    wv = fv[w_row]
                    wsig = self._link_signals()[wl]
                    wd = d_stop[n_line:]
                    vw = self.speed[wv]
                    far_w = (self._link_minor_at_wait[wl] & ((wsig < 0) | (wsig == SIG_GREEN_MINOR)) & ~blocked[n_line:]
                             & (wd > c.foe_visibility) & (vw * vw / (2.0 * self.decel[wv]) <= wd + 0.5))
                    if self._rv_mode:
                        far_w &= ~(self.is_rv[wv] & (self.entered_go[wv] | (self.rv_cmd[wv] == GO) | self.committed[wv]))
                    np.minimum.at(stop_dist, fi[w_row[far_w]], wd[far_w])
            entries_forced = np.unique(fv[e_row[forced]])
            self.forced_now = entries_forced
            self.committed[entries_forced] = True
            self.metrics.forced_commits += int(len(entries_forced))
        # RVs told to Stop halt at the controlled line even from upstream lanes
        if self._rv_mode:
            stopping = self.is_rv[act] & (self.rv_cmd[act] == STOP) & ~self.committed[act]
            if stopping.any():
                sv = act[stopping]
                dl = self._line_distance(sv)
                stop_dist[stopping] = np.minimum(stop_dist[stopping], dl)
        # --- merges: who enters each lane from a junction first -------------------------
        # every vehicle inside a junction, for the lane it will leave onto, and every front
        # vehicle for each lane its look-ahead will enter from a junction ahead (after the
        # junction decisions: one that must halt short of a lane does not enter it first)
        v0 = g.lane_speed[lane] * self.speed_factor[act]
        a_merge = np.full(len(act), _INF)  # the hardest IDM response to a merge leader
        hard_gap = gap.copy()  # what a vehicle may not move past in this step
        x_row, x_col = np.nonzero(exits >= 0)
        q_row = np.concatenate((ii, fi[x_row]))
        if len(q_row):
            q_veh = act[q_row]
            q_target = np.concatenate((i_target, exits[x_row, x_col]))
            q_vpos = np.concatenate((i_vpos, -exit_dists[x_row, x_col]))
            i_wait = self._link_wait[i_link]
            halted_inside = np.isfinite(i_wait) & (i_front <= i_wait + 0.1) & (v[ii] < c.waiting_speed) & ~self.entered_go[iv]
            # nor does any vehicle queued behind one halted there on the same link (it cannot
            # reach the exit first: taken as a merge leader, it held a priority vehicle that
            # the halted one waits for, a ring seen on a real network)
            held_front = np.full(g.n_links, -_INF)
            np.maximum.at(held_front, i_link[halted_inside], i_front[halted_inside])
            halted_inside |= i_front < held_front[i_link]
            excluded = (stop_dist[q_row] < -q_vpos) | np.concatenate((halted_inside, np.zeros(len(x_row), bool)))
            m_gap, m_lead, m_hard = merge_leaders(np.lexsort((q_veh, q_vpos, q_target)), q_target, q_vpos, excluded,
                                                  q_veh, self.length, self.speed, lane_rear, lane_rear_speed,
                                                  c.stop_line_margin)
            # each entry is an obstacle of its own (a vehicle may see several merges ahead)
            led = np.isfinite(m_gap)
            r, mv = q_row[led], q_veh[led]
            a_entry = idm_acceleration(v[r], v0[r], m_gap[led], v[r] - m_lead[led], self.accel[mv], self.decel[mv],
                                       self.tau[mv], self.delta[mv], self.min_gap[mv])
            np.minimum.at(a_merge, r, a_entry)
            # a merge leader is braked for within the emergency deceleration: where even that
            # is not enough, the vehicle leaving the junction does not fit (a merge-overlap
            # event, counted by _transitions)
            reach = np.maximum(v - self.emergency[act] * dt, 0.0) * dt
            np.minimum.at(hard_gap, r, np.maximum(m_hard[led], reach[r]))
        # --- junction leaders (inside_foes="follow") ------------------------------------
        if c.inside_foes == "follow" and (len(ii) or len(e_row)):
            # subjects: every vehicle inside a junction, and each front vehicle free to enter
            # its next link within its braking reach (SUMO looks that far ahead)
            r0 = np.flatnonzero((slot_j == 0) & ~blocked[:n_line]) if len(e_row) else np.zeros(0, np.int64)
            v0r = v[fi[rows[r0]]]
            r0 = r0[d_line[r0] < v0r * dt + v0r * v0r / (2.0 * self.decel[fv[rows[r0]]]) + 2.0]
            s_row = np.concatenate((ii, fi[rows[r0]]))
            s_veh = act[s_row]
            s_link = np.concatenate((i_link, link[r0])).astype(np.int64)
            s_front = np.concatenate((i_front, -d_line[r0]))
            if self._rv_mode:
                # an RV on Go disregards right of way inside its junction too (the SUMO
                # backend's speed mode 39): it brakes for no junction leader there
                go = self.entered_go[s_veh] | (self.is_rv[s_veh] & ((self.rv_cmd[s_veh] == GO) | self.committed[s_veh])
                                               & (self._link_ctrl[s_link] >= 0))
                s_row, s_veh, s_link, s_front = s_row[~go], s_veh[~go], s_link[~go], s_front[~go]
            mem_ptr, members = link_members(act, self.lane, g.lane_internal, g.lane_link, g.n_links)
            p_sub, p_gap, p_lead, p_halt = link_leaders(
                s_veh, s_link, s_front, self.lane, self.pos,
                self.speed, self.length, g.lane_link_offset, g.lane_link, self._link_wait, self.entered_go,
                c.waiting_speed, self.link_entry, mem_ptr, members, g.foe_ptr, g.foe_link, g.foe_cross_self,
                g.foe_cross_other)
            if len(p_sub):
                r, mv = s_row[p_sub], s_veh[p_sub]
                idm = (self.accel[mv], self.decel[mv], self.tau[mv], self.delta[mv], self.min_gap[mv])
                a_follow = idm_acceleration(v[r], v0[r], p_gap, v[r] - p_lead, *idm)
                a_halt = idm_acceleration(v[r], v0[r], p_halt + self.min_gap[mv], v[r], *idm)
                np.minimum.at(a_merge, r, np.maximum(a_follow, a_halt))
                reach = np.maximum(v[r] - self.emergency[mv] * dt, 0.0) * dt
                np.minimum.at(hard_gap, r, np.maximum(np.maximum(p_gap, p_halt), reach))
        # --- IDM ----------------------------------------------------------------------
        a_cap = np.full(len(act), _INF)
        if limit_ahead:
            # approach_speed='limit': slow down in time for a slower lane ahead (a turn), at
            # most at the comfortable deceleration (as SUMO's speed-limit adaptation)
            a_cap[fi] = np.maximum((v_cap_f - v[fi]) / dt, -self.decel[fv])
        v_new = integrate(act, v0, gap, lead_v, stop_dist, a_merge, hard_gap, a_cap, self.speed, self.pos,
                          self.stand_time, self.accel, self.decel, self.tau, self.delta, self.min_gap, self.emergency,
                          float(c.stop_line_margin), float(c.waiting_speed), float(dt))
        self._incoming_spare = np.full(g.n_lanes, _INF)
        if len(q_row):
            vq = v_new[q_row]
            spare = -q_vpos - vq * dt - vq * vq / (2.0 * self.decel[q_veh])
            np.minimum.at(self._incoming_spare, q_target, spare)
        self._transitions(act, rear_space)

    def _foe_approaches(self, fv: np.ndarray, app_link: np.ndarray, app_dist: np.ndarray) -> np.ndarray:
        """The links each front vehicle ``fv`` approaches as a foe of others (``app_link``,
        -1 where it does not). With held_rv_approach='none' (an option) an RV told Stop
        approaches no link at or beyond its controlled line: SUMO's vehicle with a stop
        ahead looks no further (``MSVehicle::planMoveInternal``), so it registers no
        approach there, and no foe yields to it until its Go."""
        if self.config.held_rv_approach != "none" or not self._rv_mode:
            return app_link
        held = self.is_rv[fv] & (self.rv_cmd[fv] == STOP) & ~self.committed[fv]
        if not held.any():
            return app_link
        out = app_link.copy()
        line = self._line_distance(fv[held])
        out[held] = np.where(app_dist[held] >= line[:, None] - 0.5, -1, app_link[held])
        return out

    def _junction_blocked(self, act, veh, link, d_stop, d_link, cross_lo, cross_hi, at_wait, exit_to, app_veh,
                          app_link, app_dist, lane_rear, lane_rear_speed):
        """For decisions of front vehicles ``veh`` on ``link``: (blocked, forced commit).

        The rules are documented on :func:`kernels.junction_blocked`.
        """
        g = self.graph
        link_sig = self._link_signals()
        mem_ptr, members = link_members(act, self.lane, g.lane_internal, g.lane_link, g.n_links)
        vehicles = VehicleState(self.lane, self.pos, self.speed, self.accel, self.decel, self.emergency, self.length,
                                self.min_gap, self.is_rv, self.rv_cmd, self.committed, self.entered_go, self.stand_time,
                                self.tau, self.delta, self.speed_factor)
        return junction_blocked(
            JunctionDecisions(veh, link, d_stop, d_link, cross_lo, cross_hi, at_wait, exit_to),
            Approaches(app_veh, app_link, app_dist), link_sig, lane_rear, lane_rear_speed, mem_ptr, members, vehicles,
            self._junction_tables, self._junction_rules)

    def _link_signals(self) -> np.ndarray:
        """Signal code of every link now; -1 for links without a running signal. Computed
        once per simulated time (read it, do not write it: signal_states copies)."""
        if self._signals_at is not None and self._signals_at[0] == self.time:
            return self._signals_at[1]
        g = self.graph
        out = np.full(g.n_links, -1, np.int8)
        if self._any_signal:
            has = self._link_signalled
            phase = tl_phases(self.time, g.tl_offset, g.tl_phase_ptr, g.phase_duration)
            out[has] = g.phase_signal[phase[g.link_tl[has]], g.link_tl_index[has]]
        self._signals_at = (self.time, out)
        return out

    def signal_states(self) -> np.ndarray:
        """Signal code of every link now (SIG_OFF for links without a signal)."""
        out = self._link_signals().copy()
        out[out < 0] = SIG_OFF
        return out

    # ================================================================================
    def _transitions(self, act: np.ndarray, exit_room: np.ndarray) -> None:
        """Carry vehicles past lane ends: into junctions, out of them, or off the network.
        ``exit_room``: the free space per lane that this step's exit-lane choices saw."""
        g, r = self.graph, self.routes
        veh, link, merged = transitions(
            act, self.time + self.dt, self.state, self.lane, self.pos, self.speed, self.k, self.arrive_time,
            self.length, self.route_base, self.route_len, r.edges, g.lane_internal, g.lane_next, g.lane_length,
            g.lane_passenger, g.lane_edge, g.edge_lane_ptr, g.edge_lanes, g.conn_key, g.conn_to_lane, g.conn_link,
            g.n_edges, g.link_first_lane, g.link_length, g.link_to_lane, self._lane_rear_space(), exit_room,
            self.config.strategic_lookahead, self.exit_target, self.dt, *self._reach)
        self.metrics.record_merge_overlaps(np.unique(merged))
        if len(veh):
            self._on_junction_entry(veh, link)

    def _on_junction_entry(self, veh: np.ndarray, link: np.ndarray) -> None:
        """Conflicts, passages and RV release for vehicles that entered a junction link."""
        g = self.graph
        junction = g.link_junction[link]
        ctrl = self._link_ctrl[link]
        rv_go = self.is_rv[veh] & (self.rv_cmd[veh] == GO) | self.committed[veh]
        mem_ptr, members = link_members(self.active, self.lane, g.lane_internal, g.lane_link, g.n_links)
        conflict = entry_conflicts(veh, link, rv_go & (ctrl >= 0), self.lane, self.pos, self.speed, self.length, g.lane_link_offset,
                                   g.lane_link, mem_ptr, members, g.foe_ptr, g.foe_link, g.foe_cross_self,
                                   g.foe_cross_other, self._link_wait, self.entered_go, self.config.waiting_speed,
                                   self.accel, self.config.conflict_timing == "timed")
        self.rv_conflict[veh] = conflict & self.is_rv[veh]
        self.entered_go[veh] = rv_go & (ctrl >= 0)
        self.link_entry[veh] = self.time
        self.metrics.record_conflicts(junction, conflict, rv_go & conflict)
        # passages through controlled intersections
        x = self.xing[veh]
        passing = (ctrl >= 0) & (x < self.xing_end[veh])
        pv = veh[passing]
        if len(pv):
            self.metrics.record_passages(pv, self.xing[pv], self.zone_wait[pv], self.hold[pv])
            self.xing[pv] += 1
            self.zone_wait[pv] = 0.0
            self.hold[pv] = 0.0
        self.last_entries = {
            "vehicle": veh, "link": link, "junction": junction, "intersection": ctrl,
            "conflict": conflict, "command": self.rv_cmd[veh].copy(), "forced": self.committed[veh].copy(),
        }
        # a command holds until the RV enters the junction it was given for (a zone can
        # span a small uncontrolled junction upstream of the controlled one)
        self.rv_cmd[pv] = NO_COMMAND
        self.committed[pv] = False

    def _compute_requests(self, act: np.ndarray) -> np.ndarray:
        rv = act[self.is_rv[act] & ~self.committed[act]]
        if len(rv) == 0:
            return np.zeros(0, np.int64)
        rv = rv[~self._lane_in_controlled[self.lane[rv]]]
        rv = rv[self.in_control_zone(rv)]
        if self._any_kept:
            # not asked at an intersection that keeps its signal: there RVs drive as HVs do
            # (an RV in a zone has a next crossing: in_control_zone is false without one)
            rv = rv[~self.inter.kept_signal[self.routes.xing_ctrl[self.xing[rv]]]]
        return rv.astype(np.int64)

    def link_occupancy(self) -> np.ndarray:
        """Vehicles inside each junction link now."""
        g = self.graph
        act = self.active
        inside = act[g.lane_internal[self.lane[act]]]
        return np.bincount(g.lane_link[self.lane[inside]], minlength=g.n_links)

    # ================================================================================
    def collisions_now(self) -> np.ndarray:
        """Foe-pair rows whose crossing point is covered by vehicles on both links."""
        g = self.graph
        act = self.active
        inside = act[g.lane_internal[self.lane[act]]]
        out = np.zeros(len(g.foe_link), bool)
        out[covered_crossing_rows(inside, self.lane, self.pos, self.length, g.lane_link, g.lane_link_offset,
                                  g.foe_ptr, g.foe_cross_self, g.foe_reverse)] = True
        return out


def _empty_entries() -> dict[str, np.ndarray]:
    z = np.zeros(0, np.int64)
    return {"vehicle": z, "link": z, "junction": z, "intersection": z, "conflict": np.zeros(0, bool),
            "command": np.zeros(0, np.int8), "forced": np.zeros(0, bool)}
