"""The libsumo backend: :class:`SumoEngine`, a drop-in for :class:`narl_highway.engine.core.Engine`.

SUMO moves the vehicles; everything we measure is computed by the lightweight engine's
own code from SUMO's positions and speeds, so both backends share one definition of
every figure (docs/semantics.md):

- :class:`SumoEngine` subclasses :class:`~narl_highway.engine.core.Engine`. Its
  constructor builds the same per-vehicle arrays (slot = departure index), the same
  :class:`~narl_highway.engine.metrics.MetricsRecorder` and the same static lookups.
  ``Engine.step`` and ``Engine.run`` are used unchanged: the movement of a step is one
  hook, ``Engine._move``, which this class replaces with SUMO's step (send the RV
  commands, one ``simulationStep``, mirror SUMO's vehicles into the arrays and publish
  the junction entries of that step in ``last_entries``). Decision requests
  (``Engine._compute_requests``), waiting per passage and queue waiting
  (``MetricsRecorder.record_step``), conflicts, passages and RV release
  (``Engine._on_junction_entry``, fed with the junction entries seen in SUMO), line
  distances, route coordinates, link occupancy and hard collisions are the engine's
  methods on the mirrored arrays. SUMO's own ``waitingTime`` is never read.
- Mirror, per step: ``vehicle.getIDList`` plus the batched getters ``getLaneID``,
  ``getLanePosition``, ``getSpeed`` (measured on Colorado: faster than variable
  subscriptions, which slow down SUMO's own step too); ``getRouteIndex`` only for the
  few vehicles whose edge is not the one expected. SUMO lane ids map to our lane
  indices through ``graph.lane_ids`` (internal lanes included); ``k`` is the route index
  of the current (or, inside a junction, the last normal) edge, as in the engine.
- Junction entries: a vehicle has entered junction ``j`` (between its route edges ``j``
  and ``j + 1``) once it is on an internal lane after edge ``j`` or on a later edge.
  Comparing that count before and after a step gives the entries of the step, also when
  a fast vehicle crossed a short junction (or a short edge and a junction) within one
  step without being seen inside; the link is then the one from its last lane to its
  new lane.
- RV commands (``junction_mode="rv"``): Stop = ``vehicle.setStop`` at the end of the
  incoming lane of the controlled junction (``stop_line_margin`` before the line; the
  stop is placed on the route edge of that crossing, so an RV upstream of a short
  incoming lane gets the stop on the right edge, on a lane that connects to its next
  edge); a Stop that SUMO refuses as too close to brake is a forced commit
  (``committed``, ``metrics.forced_commits``), as in the engine. An RV holds at most
  one stop (a Stop sent again replaces the scheduled one). Release: ``resume`` if
  stopped, then ``replaceStop(v, i, "")`` for every stop still scheduled. Go and forced
  commits: speed mode 39 (right of way ignored, safe speed kept) until the RV is on the
  edge after the junction, then 31 again.
- Vehicle types: the shared IDM types of :mod:`narl_highway.semantics`, plus IDM's
  ``stepping`` (:class:`SumoVehicleType`), by default the step length: SUMO's default
  integrates IDM in 0.25 s sub-steps while the engine makes one Euler step per step
  (at a 1 s step that alone moves a follower by up to 1.7 m and 0.5 m/s).
- Signals: :meth:`signal_states` is the engine's (the static program's state now, the
  one the next step runs under); :meth:`sumo_signal_states` is what SUMO reports between
  steps, the state of the step just made (SUMO switches at the start of a step).
- Not modelled by the engine, so they differ: SUMO changes lanes (LC2013), lets left
  turns enter and wait inside the junction, and moves a vehicle for the first time in
  the step after its insertion (the engine moves it in its insertion step). Measured
  effects are in ``tests/test_sumo_backend.py``.

libsumo holds one simulation per process: a second :class:`SumoEngine` in a process
raises :class:`SumoBackendError` while the first is open; after ``close()`` (or the end
of a ``with`` block) a new one can start. Run parallel SUMO engines in separate
processes (:mod:`.isolation`). With ``use_traci=True`` SUMO runs as a subprocess over
TraCI (slower, for debugging); then several may run at once.
"""
from __future__ import annotations

import contextlib
import hashlib
import itertools
import math
import os
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from narl_highway.demand import Departures
from narl_highway.engine.config import EngineConfig
from narl_highway.engine.core import ACTIVE, ARRIVED, NO_COMMAND, Engine, EngineError
from narl_highway.engine.idm import csr_expand
from narl_highway.engine.metrics import MetricsRecorder
from narl_highway.network.intersections import Intersections
from narl_highway.network.lanegraph import _SIGNAL_CHARS, SIG_OFF, LaneGraph
from narl_highway.network.routes import CompiledRoutes
from narl_highway.semantics import GO, STOP, VehicleType

from .sumo_runtime import SumoSimulationError, SumoUnavailableError, check_sumo, sumo_command

__all__ = ["SumoEngine", "SumoBackendError", "SumoMetricsRecorder", "SumoVehicleType", "sumo_engine", "make_sumo_engine",
           "run_sumo_summary", "run_sumo_summary_isolated",
           "SPEED_MODE_DEFAULT", "SPEED_MODE_GO"]

#: SUMO speed modes: all checks on (SUMO's default) / right of way ignored, safe speed,
#: acceleration and deceleration limits kept (an RV told Go inside its junction).
SPEED_MODE_DEFAULT = 31
SPEED_MODE_GO = 39
#: Duration (s) of the stop that holds an RV; it is always ended by Go (resume) first.
STOP_HOLD_S = 1.0e6


@dataclass(frozen=True)
class SumoVehicleType(VehicleType):
    """A shared :class:`VehicleType` plus IDM's ``stepping`` (s), SUMO's internal integration
    step of the IDM speed update (SUMO's default 0.25 s: four sub-steps per 1 s step).
    The engine integrates IDM once per step, so the backend writes ``stepping`` = step
    length unless told otherwise."""

    stepping: float = 0.25

    def sumo_attributes(self) -> dict[str, str]:
        attrs = super().sumo_attributes()
        attrs["stepping"] = f"{self.stepping:g}"
        return attrs


@contextlib.contextmanager
def _capture_stderr(path: Path):
    """Send file descriptor 2 (where SUMO writes) to ``path`` inside the block; what was
    captured is written back to the real stderr afterwards, so nothing is hidden."""
    import sys

    try:
        sys.stderr.flush()
    except (AttributeError, ValueError):
        pass
    saved = os.dup(2)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    except OSError:
        os.close(saved)
        yield
        return
    try:
        os.dup2(fd, 2)
        os.close(fd)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        try:
            text = Path(path).read_text(errors="replace")
            if text.strip():
                sys.stderr.write(text)
        except (OSError, ValueError):
            pass


class _LaneIndex(dict):
    """SUMO lane id -> lane index; -1 for an id the lane graph does not have (or \"\" in a teleport)."""

    def __missing__(self, key):
        return -1


class SumoBackendError(RuntimeError):
    """Misuse of the SUMO backend: a second simulation in one process, a net that is not
    the lane graph's, a closed engine, or something SUMO did that the mirror cannot map."""


class SumoMetricsRecorder(MetricsRecorder):
    """The engine's :class:`MetricsRecorder`, unchanged, with the SUMO provenance added to
    :meth:`summary` (``backend``, ``sumo_version``, ``teleports``, ``sumo_collisions``)."""

    def summary(self) -> dict:
        s = super().summary()
        e = self.e
        s.update(backend=e.backend, sumo_version=e.sumo_version, teleports=int(e.teleports),
                 sumo_collisions=int(e.sumo_collisions), stop_refusals=int(e.stop_refusals))
        return s


class SumoEngine(Engine):
    """An :class:`Engine` whose vehicles are moved by SUMO (libsumo, or TraCI).

    Same constructor as :class:`Engine` plus ``net_path`` (the SUMO net the lane graph was
    compiled from: checked by its sha256), ``seed`` (SUMO's ``--seed``), ``use_traci``;
    keyword-only: ``time_to_teleport`` (default -1: never), ``time_to_impatience``,
    ``sumo_extra`` (more SUMO options, appended last), ``work_dir`` (route file and
    SUMO's error log; default a temporary directory removed by :meth:`close`),
    ``depart_lane`` (SUMO ``departLane``, default ``"best"``).
    """

    moves_vehicles = False  # SUMO moves them: the light engine's physics invariants do not apply
    _live_libsumo: "SumoEngine | None" = None  # the one libsumo simulation of this process
    _labels = itertools.count()

    def __init__(self, graph: LaneGraph, inter: Intersections, routes: CompiledRoutes, departures: Departures,
                 config: EngineConfig | None = None, duration: float | None = None, net_path: str | os.PathLike | None = None,
                 seed: int = 0, use_traci: bool = False, *, time_to_teleport: float = -1.0,
                 time_to_impatience: float = 300.0, sumo_extra: Sequence[str] = (),
                 work_dir: str | os.PathLike | None = None, depart_lane: str = "best",
                 idm_stepping: float | None = None) -> None:
        self._sim = None
        self._closed = True
        self._tmp = None
        super().__init__(graph, inter, routes, departures, config, duration)
        if net_path is None:
            raise ValueError("SumoEngine needs net_path: the SUMO net the lane graph was compiled from")
        net = Path(net_path)
        if not net.is_file():
            raise FileNotFoundError(f"SUMO net file not found: {net}")
        if graph.net_sha256:
            digest = hashlib.sha256(net.read_bytes()).hexdigest()
            if digest != graph.net_sha256:
                raise SumoBackendError(
                    f"{net} is not the net the lane graph was compiled from ({graph.source}); "
                    "pass scenario.net_path(config.net_variant) for scenario.lane_graph(config.net_variant)")
        self.net_path = net
        self.seed = int(seed)
        self.use_traci = bool(use_traci)
        self.backend = "traci" if use_traci else "libsumo"
        self.sumo_version = check_sumo(use_traci=use_traci)
        self.metrics = SumoMetricsRecorder(self)
        # -- counters reported beside the metrics -------------------------------------------
        self.teleports = 0  # teleport starts (SUMO's per-step counter, summed)
        self.teleported: set[str] = set()
        self.sumo_collisions = 0  # distinct colliding pairs reported by SUMO
        self.sumo_collision_events = 0
        self._collision_pairs: set[tuple[str, str]] = set()
        self.stop_refusals = 0  # setStop refusals (each one a forced commit)
        self.stop_refusal_log: list[str] = []
        self.step_wall_s = 0.0  # seconds inside simulationStep
        self.mirror_wall_s = 0.0  # seconds reading SUMO's state and mirroring it
        # -- lookups for the mirror ------------------------------------------------------------
        g, r = graph, routes
        self.vehicle_ids = departures.vehicle_ids()
        self._slot_of = {vid: i for i, vid in enumerate(self.vehicle_ids)}
        self._lane_of = _LaneIndex((lid, i) for i, lid in enumerate(g.lane_ids.tolist()))
        self._edge_names = g.edge_ids.tolist()
        n = len(departures)
        self._sent_cmd = np.full(n, NO_COMMAND, np.int8)  # last command translated into SUMO
        self._go_until_k = np.full(n, -1, np.int32)  # speed mode 39 until k exceeds this (-1: mode 31)
        self._in_teleport = np.zeros(n, bool)
        # links by (from lane, to lane), and a canonical link per route junction (flat index)
        key = g.link_from_lane.astype(np.int64) * g.n_lanes + g.link_to_lane
        ok = (g.link_from_lane >= 0) & (g.link_to_lane >= 0)
        order = np.argsort(key[ok], kind="stable")
        self._pair_key = key[ok][order]
        self._pair_link = np.flatnonzero(ok)[order].astype(np.int32)
        self._route_link = _route_links(g, r)
        if self._signal_mode and len(g.tl_ids):
            self._tl_names = g.tl_ids.tolist()
        else:
            self._tl_names = []
        # -- SUMO -------------------------------------------------------------------------------
        if idm_stepping is None:
            idm_stepping = self.dt
        if not (isinstance(idm_stepping, (int, float)) and math.isfinite(idm_stepping) and idm_stepping > 0):
            raise ValueError(f"idm_stepping must be a positive number of seconds, got {idm_stepping!r}")
        self.idm_stepping = float(idm_stepping)
        self._start(time_to_teleport, time_to_impatience, sumo_extra, work_dir, depart_lane)

    # ================================================================================ lifecycle
    def _start(self, time_to_teleport, time_to_impatience, sumo_extra, work_dir, depart_lane) -> None:
        if not self.use_traci:
            live = SumoEngine._live_libsumo
            if live is not None and not live._closed:
                raise SumoBackendError(
                    "a SumoEngine (libsumo) is already running in this process; libsumo holds one simulation "
                    "per process: close() it first, or run the second one in another process "
                    "(narl_highway.validation.isolation.run_isolated)")
            import libsumo

            if libsumo.isLoaded():
                raise SumoBackendError("libsumo already holds a simulation in this process (started outside "
                                       "SumoEngine); close it first or use another process")
        if work_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="narl-sumo-")
            out = Path(self._tmp.name)
        else:
            out = Path(work_dir)
            out.mkdir(parents=True, exist_ok=True)
        self.work_dir = out
        c = self.config
        hv = SumoVehicleType(**asdict(c.hv), stepping=self.idm_stepping)
        rv = SumoVehicleType(**asdict(c.rv), stepping=self.idm_stepping)
        self.route_path = self.departures.write_sumo_routes(
            out / "departures.rou.xml", hv_type=hv, rv_type=rv, depart_speed=f"{c.depart_speed:g}",
            depart_lane=depart_lane)
        self.error_log = out / "sumo-errors.log"
        self.command = sumo_command(self.net_path, self.route_path, step_length=self.dt, seed=self.seed,
                                    extra=sumo_extra, time_to_teleport=time_to_teleport,
                                    time_to_impatience=time_to_impatience, error_log=self.error_log)
        self.time_to_teleport = float(time_to_teleport)
        t0 = time.perf_counter()
        try:
            if self.use_traci:
                import traci

                label = f"narl-sumo-{os.getpid()}-{next(SumoEngine._labels)}"
                traci.start(self.command, label=label)
                self._sim = traci.getConnection(label)
                # importing libsumo rebinds traci.exceptions.TraCIException to libsumo's class,
                # while traci's connection keeps raising the one it imported: catch both
                import traci.connection

                self._exc_types = tuple({traci.connection.TraCIException, traci.exceptions.TraCIException})
            else:
                import libsumo

                # SUMO writes start-up errors to file descriptor 2 and keeps its --error-log
                # unflushed while the process lives: capture fd 2 around the start
                with _capture_stderr(out / "sumo-start.log"):
                    libsumo.start(self.command)
                self._sim = libsumo
                self._exc_types = (libsumo.TraCIException,)
        except SumoUnavailableError:
            raise
        except Exception as exc:  # noqa: BLE001 -- libsumo/traci raise their own types
            log = self._error_text()
            self._close_sim()
            self._cleanup_dir()
            raise SumoSimulationError(f"SUMO could not start on net {self.net_path}: {type(exc).__name__}: {exc}",
                                      log) from exc
        self.startup_s = time.perf_counter() - t0
        self._closed = False
        V = self._sim.vehicle
        self._getters = (V.getLaneID, V.getLanePosition, V.getSpeed)
        if not self.use_traci:
            SumoEngine._live_libsumo = self
            # the SWIG functions behind libsumo's thin Python wrappers: same calls, a third
            # less overhead per vehicle (the mirror reads three values of every vehicle per step)
            raw = getattr(self._sim, "_libsumo", None)
            fns = tuple(getattr(raw, name, None) for name in
                        ("vehicle_getLaneID", "vehicle_getLanePosition", "vehicle_getSpeed"))
            if all(callable(f) for f in fns):
                self._getters = fns
        delta = float(self._sim.simulation.getDeltaT())
        if abs(delta - self.dt) > 1e-9:
            self.close()
            raise SumoBackendError(f"SUMO runs a step of {delta:g} s, the config asks for {self.dt:g} s")

    def close(self) -> None:
        """End the SUMO simulation (idempotent). The arrays and metrics stay readable."""
        if self._closed and self._sim is None:
            return
        self._closed = True
        self._close_sim()
        if SumoEngine._live_libsumo is self:
            SumoEngine._live_libsumo = None
        self._cleanup_dir()

    def _close_sim(self) -> None:
        sim, self._sim = self._sim, None
        if sim is None and not self.use_traci:
            try:  # a failed libsumo.start may leave a half-loaded simulation behind
                import libsumo

                if libsumo.isLoaded():
                    libsumo.close()
            except Exception:  # noqa: BLE001
                pass
            return
        if sim is not None:
            try:
                sim.close()
            except Exception:  # noqa: BLE001 -- closing a failed simulation may raise again
                pass

    def _cleanup_dir(self) -> None:
        if self._tmp is not None:
            self._tmp.cleanup()
            self._tmp = None

    def __enter__(self) -> "SumoEngine":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _error_text(self) -> str:
        text = []
        for path in (getattr(self, "error_log", None), self.work_dir / "sumo-start.log" if hasattr(self, "work_dir") else None):
            try:
                text.append(Path(path).read_text(errors="replace"))
            except (OSError, TypeError):
                pass
        return "".join(t for t in text if t.strip())

    def _fail(self, what: str, exc: BaseException) -> None:
        log = self._error_text()
        self.close()
        raise SumoSimulationError(f"SUMO failed {what} (t = {self.time:g} s): {type(exc).__name__}: {exc}", log) from exc

    # ================================================================================ stepping
    def step(self, vehicles=None, actions=None) -> None:
        if self._closed and not self.done:
            raise EngineError("the SUMO simulation is closed; start a new SumoEngine to run again")
        super().step(vehicles, actions)

    def _move(self) -> None:
        """One SUMO step: send the RV commands, ``simulationStep``, mirror the result."""
        if self._rv_mode:
            self._send_commands()
        t0 = time.perf_counter()
        try:
            self._sim.simulationStep()
        except Exception as exc:  # noqa: BLE001
            self._fail(f"at step {self.step_index + 1}", exc)
        t1 = time.perf_counter()
        self.step_wall_s += t1 - t0
        try:
            self._mirror()
        except self._exc_types as exc:
            self._fail(f"reading the state after step {self.step_index + 1}", exc)
        self.mirror_wall_s += time.perf_counter() - t1

    def _mirror(self) -> None:
        sim, g, r = self._sim, self.graph, self.routes
        S, V = sim.simulation, sim.vehicle
        now = self.time + self.dt
        got = float(S.getTime())
        if abs(got - now) > 1e-6:
            raise SumoBackendError(f"SUMO is at t = {got:g} s, the engine expected {now:g} s")
        slot_of = self._slot_of
        # -- insertions, arrivals, teleports, SUMO's collisions ------------------------------
        arrived = np.fromiter(map(slot_of.__getitem__, S.getArrivedIDList()), np.int64)
        departed = np.fromiter(map(slot_of.__getitem__, S.getDepartedIDList()), np.int64)
        if len(departed):
            self.state[departed] = ACTIVE
            self.insert_time[departed] = self.time
            self.k[departed] = 0
            self.lane[departed] = -1
        tp = S.getStartingTeleportNumber()
        if tp:
            self.teleports += tp
            self.teleported.update(S.getStartingTeleportIDList())
        if S.getCollidingVehiclesNumber():
            for c in S.getCollisions():
                self.sumo_collision_events += 1
                self._collision_pairs.add(tuple(sorted((c.collider, c.victim))))
            self.sumo_collisions = len(self._collision_pairs)
        # -- positions of every vehicle on the road ------------------------------------------
        ids = V.getIDList()
        n = len(ids)
        slots = np.fromiter(map(slot_of.__getitem__, ids), np.int64, n)
        get_lane, get_pos, get_speed = self._getters
        lanes = np.fromiter(map(self._lane_of.__getitem__, map(get_lane, ids)), np.int32, n)
        pos = np.fromiter(map(get_pos, ids), np.float64, n)
        speed = np.fromiter(map(get_speed, ids), np.float64, n)
        off = lanes < 0  # teleporting (or on a lane the graph does not know)
        if off.any():
            bad = [ids[i] for i in np.flatnonzero(off) if V.getLaneID(ids[i]) not in ("",)]
            if bad:
                raise SumoBackendError(f"vehicles on lanes missing from the lane graph: "
                                       f"{[(b, V.getLaneID(b)) for b in bad[:5]]}")
            self._in_teleport[slots[off]] = True
            slots, lanes, pos, speed = slots[~off], lanes[~off], pos[~off], speed[~off]
        if self.teleports:  # vehicles in a teleport may also be missing from the id list
            present = np.zeros(len(self.state), bool)
            present[slots] = True
            present[arrived] = True
            self._in_teleport[(self.state == ACTIVE) & ~present] = True
        # -- route index k ----------------------------------------------------------------------
        k_old = self.k[slots]
        lane_old = self.lane[slots]
        base = self.route_base[slots]
        rlen = self.route_len[slots]
        internal = g.lane_internal[lanes]
        link_now = np.where(internal, g.lane_link[lanes], -1)
        ref_edge = np.where(internal, g.lane_edge[g.link_from_lane[np.maximum(link_now, 0)]], g.lane_edge[lanes])
        k_new = k_old.copy()
        here = r.edges[base + k_old] == ref_edge
        nxt = ~here & (k_old + 1 < rlen)
        nxt[nxt] = r.edges[base[nxt] + k_old[nxt] + 1] == ref_edge[nxt]
        k_new[nxt] = k_old[nxt] + 1
        odd = np.flatnonzero(~here & ~nxt)
        for i in odd.tolist():  # skipped an edge within the step (rare): ask SUMO
            k_new[i] = self._route_index(slots[i])
        # -- junction entries: junctions entered so far = k - 1 (+1 inside the next junction) ----
        was_in = lane_old >= 0
        back = self._in_teleport[slots]
        if back.any():  # back from a teleport: resynchronize, no entries invented
            self._resync_after_teleport(slots[back], k_new[back])
            was_in &= ~back
        entered_old = k_old - 1 + (was_in & g.lane_internal[np.maximum(lane_old, 0)])
        entered_new = k_new - 1 + internal
        count = np.where(was_in, np.maximum(entered_new - entered_old, 0), 0)
        # arrived this step: every remaining junction of the route was entered
        if len(arrived):
            a_old_lane = self.lane[arrived]
            a_was_in = (a_old_lane >= 0) & (self.state[arrived] == ACTIVE) & ~self._in_teleport[arrived]
            a_entered_old = self.k[arrived] - 1 + (a_was_in & g.lane_internal[np.maximum(a_old_lane, 0)])
            a_count = np.where(a_was_in, (self.route_len[arrived] - 2) - a_entered_old, 0)
        # -- write the new state ----------------------------------------------------------------
        self.lane[slots] = lanes
        self.pos[slots] = pos
        self.speed[slots] = speed
        self.k[slots] = k_new
        if len(arrived):
            self.state[arrived] = ARRIVED
            self.arrive_time[arrived] = now
            self.lane[arrived] = -1
            self.speed[arrived] = 0.0
            self._go_until_k[arrived] = -1
            self._sent_cmd[arrived] = NO_COMMAND
        # -- entries: link of each, in rounds (a vehicle that crossed two junctions in one step
        #    enters the first one in round 0, the second one in round 1) -------------------------
        ent_v, ent_j, ent_link = [], [], []
        sel = np.flatnonzero(count > 0)
        if len(sel):
            v, c = slots[sel], count[sel]
            eo, en = entered_old[sel], entered_new[sel]
            ln_old, ln_new, kn, inn = lane_old[sel], lanes[sel], k_new[sel], internal[sel]
            ko = k_old[sel]
            for rnd in range(int(c.max())):
                m = c > rnd
                j = eo[m] + 1 + rnd
                link = self._entry_links(v[m], j, ko[m], ln_old[m], kn[m], ln_new[m], inn[m], en[m])
                ent_v.append(v[m])
                ent_j.append(np.full(int(m.sum()), rnd))
                ent_link.append(link)
        if len(arrived):
            sel = np.flatnonzero(a_count > 0)
            for rnd in range(int(a_count[sel].max(initial=0))):
                m = sel[a_count[sel] > rnd]
                v = arrived[m]
                j = a_entered_old[m] + 1 + rnd
                lo = self._route_link[self.route_base[v] + j]
                first = (j == self.k[v]) & (a_old_lane[m] >= 0) & ~g.lane_internal[np.maximum(a_old_lane[m], 0)]
                if first.any():
                    cn = g.connection(a_old_lane[m][first], r.edges[self.route_base[v[first]] + j[first] + 1])
                    lo[first] = np.where(cn >= 0, g.conn_link[np.maximum(cn, 0)], lo[first])
                ent_v.append(v)
                ent_j.append(np.full(len(v), rnd))
                ent_link.append(lo)
        if ent_v:
            ev, ej, el = np.concatenate(ent_v), np.concatenate(ent_j), np.concatenate(ent_link)
            parts = []
            for rnd in range(int(ej.max()) + 1):
                m = ej == rnd
                self._on_junction_entry(ev[m], el[m])
                parts.append(self.last_entries)
            self.last_entries = parts[0] if len(parts) == 1 else {
                key: np.concatenate([p[key] for p in parts]) for key in parts[0]}
            # a command holds until the RV enters the junction it was given for (the engine
            # resets it there): only then is it no longer in SUMO either; a zone can span a
            # small uncontrolled junction, where an RV's Stop (and its hold) stays in force
            self._sent_cmd[ev[self.rv_cmd[ev] == NO_COMMAND]] = NO_COMMAND
        # -- RVs released with speed mode 39: back to 31 on the edge after the junction ----------
        if self._rv_mode:
            fast = np.flatnonzero(self._go_until_k >= 0)
            if len(fast):
                done = fast[(self.state[fast] == ACTIVE) & (self.k[fast] > self._go_until_k[fast])
                            & (self.lane[fast] >= 0)]
                done = done[~g.lane_internal[self.lane[done]]]
                for v in done.tolist():
                    V.setSpeedMode(self.vehicle_ids[v], SPEED_MODE_DEFAULT)
                self._go_until_k[done] = -1
                self._go_until_k[fast[self.state[fast] != ACTIVE]] = -1

    def _route_index(self, slot: int) -> int:
        return int(self._sim.vehicle.getRouteIndex(self.vehicle_ids[int(slot)]))

    def _entry_links(self, v, j, k_old, lane_old, k_new, lane_new, internal_new, entered_new) -> np.ndarray:
        """Link taken into route junction ``j`` (between route edges j and j+1) by vehicles v."""
        g, r = self.graph, self.routes
        link = self._route_link[self.route_base[v] + j].copy()  # canonical: first lane that connects
        inside = internal_new & (j == entered_new)
        link[inside] = g.lane_link[lane_new[inside]]
        rest = ~inside
        frm = rest & (j == k_old) & (lane_old >= 0)
        frm[frm] = ~g.lane_internal[lane_old[frm]]
        if frm.any():
            to_edge = r.edges[self.route_base[v[frm]] + j[frm] + 1]
            cn = g.connection(lane_old[frm], to_edge)
            guess = np.where(cn >= 0, g.conn_link[np.maximum(cn, 0)], link[frm])
            # exact: the link from the old lane to the lane it is on now
            both = (j[frm] + 1 == k_new[frm]) & ~internal_new[frm]
            if both.any():
                key = lane_old[frm][both].astype(np.int64) * g.n_lanes + lane_new[frm][both]
                p = np.minimum(np.searchsorted(self._pair_key, key), max(len(self._pair_key) - 1, 0))
                hit = self._pair_key[p] == key if len(self._pair_key) else np.zeros(len(key), bool)
                sub = guess[both]
                sub[hit] = self._pair_link[p[hit]]
                guess[both] = sub
            link[frm] = guess
        return link

    def _resync_after_teleport(self, slots: np.ndarray, k_new: np.ndarray) -> None:
        """A vehicle back from a teleport: its next crossing is the first one not behind it."""
        r = self.routes
        for v, k in zip(slots.tolist(), k_new.tolist()):
            x, end = int(self.xing[v]), int(self.xing_end[v])
            while x < end and r.xing_step[x] < k:
                x += 1
            self.xing[v] = x
            self.zone_wait[v] = 0.0
            self.hold[v] = 0.0
        self._in_teleport[slots] = False

    # ================================================================================ RV commands
    def _send_commands(self) -> None:
        """Translate new Stop/Go commands of RVs awaiting a decision into SUMO calls."""
        req = self._requests
        if len(req) == 0:
            return
        changed = req[self.rv_cmd[req] != self._sent_cmd[req]]
        for v in changed.tolist():
            cmd, old = int(self.rv_cmd[v]), int(self._sent_cmd[v])
            vid = self.vehicle_ids[v]
            try:
                if cmd == STOP:
                    if self._go_until_k[v] >= 0:
                        self._sim.vehicle.setSpeedMode(vid, SPEED_MODE_DEFAULT)
                        self._go_until_k[v] = -1
                    if not self._set_stop(v, vid):
                        self._commit(v, vid)
                elif cmd == GO:
                    if old == STOP:
                        self._release(vid)
                    self._go(v, vid)
            except SumoSimulationError:
                raise
            except self._exc_types as exc:
                self._fail(f"applying command {cmd} to {vid}", exc)
            self._sent_cmd[v] = cmd

    def _stop_target(self, v: int) -> tuple[str, int, float]:
        """(edge id, lane index, end position) of the stop line of RV ``v``'s next crossing."""
        g, r = self.graph, self.routes
        x = int(self.xing[v])
        kx = int(r.xing_step[x])
        flat = int(self.route_base[v]) + kx
        edge = int(r.edges[flat])
        nxt = int(r.edges[flat + 1])
        lanes = g.lanes_of_edge(edge)
        connects = g.connection(lanes, np.full(len(lanes), nxt)) >= 0
        good = np.flatnonzero(connects & g.lane_passenger[lanes])
        if len(good) == 0:
            good = np.flatnonzero(connects)
        cur = int(self.lane[v])
        cur_index = int(np.flatnonzero(lanes == cur)[0]) if cur in lanes else None
        if cur_index is not None and cur_index in good:
            idx = cur_index
        else:  # upstream, or on a lane that does not go on: the connecting lane nearest its lane index
            ref = cur_index if cur_index is not None else self._lane_index_in_edge(cur)
            idx = int(good[np.argmin(np.abs(good - ref))])
        lane = int(lanes[idx])
        length = float(g.lane_length[lane])
        end = max(length - self.config.stop_line_margin, 0.1)
        if lane == cur and self.pos[v] > end - 0.1:
            # already within the margin of its line (e.g. standing there, yielding): hold it where it
            # is, as the engine does (its stop distance is then <= 0)
            end = min(float(self.pos[v]) + 0.1, length)
        return self._edge_names[edge], idx, end

    def _lane_index_in_edge(self, lane: int) -> int:
        if lane < 0:
            return 0
        g = self.graph
        lanes = g.lanes_of_edge(int(g.lane_edge[lane]))
        return int(np.flatnonzero(lanes == lane)[0])

    def _set_stop(self, v: int, vid: str) -> bool:
        """Schedule the hold; False if SUMO refuses it as impossible to brake for. An RV
        holds at most one stop: one already held is kept, one scheduled is replaced (a
        second stop left behind would outlive the Go that releases the first)."""
        V = self._sim.vehicle
        if V.isStopped(vid):
            return True
        self._drop_scheduled_stops(vid)
        edge, lane_index, end = self._stop_target(v)
        try:
            self._sim.vehicle.setStop(vid, edge, end, lane_index, STOP_HOLD_S)
        except self._exc_types as exc:
            msg = str(exc)
            self.stop_refusals += 1
            if len(self.stop_refusal_log) < 100:
                self.stop_refusal_log.append(f"t={self.time:g} {vid}: {msg}")
            if "brake" in msg or "too close" in msg or "downstream" in msg:
                return False
            raise SumoBackendError(f"SUMO refused the stop of {vid} on {edge}_{lane_index} at {end:.2f} m: {msg}") from exc
        return True

    def _release(self, vid: str) -> None:
        V = self._sim.vehicle
        if V.isStopped(vid):
            V.resume(vid)
        self._drop_scheduled_stops(vid)

    def _drop_scheduled_stops(self, vid: str) -> None:
        """Remove every stop still scheduled for ``vid`` (RVs have no stops but the holds)."""
        V = self._sim.vehicle
        for _ in range(8):  # bounded: a hold is set at most once per command
            stops = V.getStops(vid, 1)
            if not stops or (V.isStopped(vid) and getattr(stops[0], "arrival", -1) >= 0):
                return
            V.replaceStop(vid, 0, "")

    def _go(self, v: int, vid: str) -> None:
        self._sim.vehicle.setSpeedMode(vid, SPEED_MODE_GO)
        self._go_until_k[v] = int(self.routes.xing_step[int(self.xing[v])])

    def _commit(self, v: int, vid: str) -> None:
        """A Stop it can no longer make: it goes through, as in the engine (a forced commit)."""
        self.committed[v] = True
        self.metrics.forced_commits += 1
        self._go(v, vid)

    # ================================================================================ queries
    # signal_states() is the engine's: the state of each link's static program at the current
    # time, i.e. the signals the next step runs under. SUMO runs the same static programs;
    # it switches at the start of a step, so what it reports between steps is the state the
    # step just made ran under (the engine's state one step earlier): sumo_signal_states().
    def sumo_signal_states(self) -> np.ndarray:
        """Signal code of every link as SUMO reports it now: the state the last step ran under."""
        g = self.graph
        out = np.full(g.n_links, SIG_OFF, np.int8)
        if not self._signal_mode or not self._tl_names:
            return out
        tls = self._sim.trafficlight
        width = g.phase_signal.shape[1]
        codes = np.full((len(self._tl_names), width), SIG_OFF, np.int8)
        for t, name in enumerate(self._tl_names):
            state = tls.getRedYellowGreenState(name)
            codes[t, : min(len(state), width)] = [_SIGNAL_CHARS.get(ch, SIG_OFF) for ch in state[:width]]
        has = (g.link_tl >= 0) & (g.link_tl_index < width)
        out[has] = codes[g.link_tl[has], g.link_tl_index[has]]
        return out

    def sumo_pending(self) -> int:
        """SUMO's own insertion queue (``simulation.getPendingVehicles``): departures tried and not inserted."""
        return len(self._sim.simulation.getPendingVehicles())

    def stepping_stats(self) -> dict[str, Any]:
        """Vehicle-updates and seconds spent in SUMO's step and in the mirror so far."""
        upd = int(self.metrics.vehicle_updates)
        wall = self.step_wall_s + self.mirror_wall_s
        return {"vehicle_updates": upd, "step_wall_s": self.step_wall_s, "mirror_wall_s": self.mirror_wall_s,
                "updates_per_s": upd / wall if wall > 0 else float("nan"), "startup_s": self.startup_s}


def _route_links(g: LaneGraph, r: CompiledRoutes) -> np.ndarray:
    """Per flat route edge: a link from it to the route's next edge (its first connecting lane's), -1 at route ends."""
    out = np.full(len(r.edges), -1, np.int32)
    flat = np.arange(len(r.edges))
    last = np.zeros(len(r.edges), bool)
    last[r.edge_ptr[1:] - 1] = True
    f = flat[~last]
    if len(f) == 0:
        return out
    owner, rows = csr_expand(g.edge_lane_ptr, r.edges[f])
    cn = g.connection(g.edge_lanes[rows], r.edges[f + 1][owner])
    ok = cn >= 0
    first = np.full(len(f), -1, np.int64)
    # rows are in lane order within each owner: keep the first connecting one
    hit_owner, hit_cn = owner[ok][::-1], cn[ok][::-1]
    first[hit_owner] = hit_cn  # later writes win: reversed, so the first row wins
    has = first >= 0
    out[f[has]] = g.conn_link[first[has]]
    return out


def sumo_engine(scenario, variant: str, departures: Departures, config: EngineConfig, duration: float, seed: int = 0,
                **options) -> SumoEngine:
    """The ``sumo`` backend (:mod:`narl_highway.backends`): a :class:`SumoEngine` on the
    scenario's net ``variant``; ``seed`` is SUMO's ``--seed``, ``options`` its keyword arguments."""
    return SumoEngine(scenario.lane_graph(variant), scenario.intersections(variant), scenario.routes(variant), departures,
                      config, duration=duration, net_path=scenario.net_path(variant), seed=seed, **options)


def make_sumo_engine(scenario, departures: Departures | None = None, config: EngineConfig | None = None,
                     duration: float = 1500.0, seed: int = 0, rv_rate: float = 0.0, demand_scale: float = 1.0, *,
                     sumo_seed: int | None = None, use_traci: bool = False, time_to_teleport: float = -1.0,
                     time_to_impatience: float = 300.0, sumo_extra: Sequence[str] = (),
                     work_dir: str | os.PathLike | None = None, idm_stepping: float | None = None,
                     **config_overrides) -> SumoEngine:
    """A :class:`SumoEngine` like :func:`narl_highway.simulation.make_engine` builds an engine:
    the net variant that matches the junction mode, the same departures for the same
    ``seed``. ``sumo_seed`` (default ``seed``) is SUMO's ``--seed``."""
    from narl_highway.simulation import prepare_run

    scenario, departures, config, v = prepare_run(scenario, departures, config, duration, seed, rv_rate, demand_scale,
                                                  **config_overrides)
    return sumo_engine(scenario, v, departures, config, departures.duration, seed if sumo_seed is None else sumo_seed,
                       use_traci=use_traci, time_to_teleport=time_to_teleport, time_to_impatience=time_to_impatience,
                       sumo_extra=sumo_extra, work_dir=work_dir, idm_stepping=idm_stepping)


def run_sumo_summary(scenario, controller=None, **make_kwargs) -> dict[str, Any]:
    """Build a :class:`SumoEngine` (:func:`make_sumo_engine` arguments), run it to the end with
    ``controller`` (a name from ``narl_highway.engine.controllers.CONTROLLERS``, a callable,
    or ``None``), close it and return ``metrics.summary()`` plus ``stepping`` (timings).

    Module-level and picklable, so :func:`run_sumo_summary_isolated` can run it in a
    spawned process."""
    if isinstance(controller, str):
        from narl_highway.engine.controllers import make_controller

        controller = make_controller(controller)
    with make_sumo_engine(scenario, **make_kwargs) as eng:
        t0 = time.perf_counter()
        eng.run(controller)
        wall = time.perf_counter() - t0
        out = eng.metrics.summary()
        out["stepping"] = dict(eng.stepping_stats(), run_wall_s=wall)
        out["command"] = list(eng.command)
    return out


def run_sumo_summary_isolated(scenario, controller=None, *, timeout: float | None = None, **make_kwargs) -> dict[str, Any]:
    """:func:`run_sumo_summary` in a fresh spawned process (libsumo: one simulation per
    process); a failure there raises :class:`.isolation.SumoRunError` here."""
    from .isolation import run_isolated

    name = getattr(scenario, "name", str(scenario))
    return run_isolated(run_sumo_summary, dict(scenario=scenario, controller=controller, **make_kwargs),
                        timeout=timeout, label=f"sumo {name}")
