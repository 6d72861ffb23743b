"""Replay one realized departure list in SUMO (libsumo, or TraCI for debugging).

:func:`replay_departures` writes the departures as a SUMO route file (the same list the
lightweight engine gets), starts SUMO on a net, steps it to ``duration`` and returns the
run's accounting: insertions, arrivals, vehicles still in the network and still queued
for insertion, teleports, collisions, stepping speed, and, if asked, the recorded
trajectories. :func:`replay_departures_isolated` does the same in a spawned process
(libsumo allows one simulation per process; see :mod:`.isolation`).

Counting. SUMO's ``simulation.getDepartedNumber``, ``getArrivedNumber``,
``getLoadedNumber``, ``getStartingTeleportNumber`` and ``getCollisions`` describe the
step just made, not the run so far: they are summed here over all steps. After the last
step (simulation time = ``duration``), with ``T_last = duration - step_length`` the time
of the last step executed:

- ``inserted == arrived + still_in_network (+ in_teleport)``; ``in_teleport`` is the
  number of vehicles that are between the start and the end of a teleport (0 when
  teleporting is off, the default).
- ``departures == inserted + still_queued_for_insertion + not_yet_due``, where
  ``still_queued_for_insertion`` is SUMO's own list of vehicles whose depart time has
  passed but which could not be inserted (``simulation.getPendingVehicles``), and
  ``not_yet_due`` the departures with a depart time after ``T_last`` (SUMO inserts a
  vehicle at the first step whose time is >= its depart time, so those were never
  tried). ``unaccounted`` is what is left of that identity and should be 0.
- Collisions: with ``--collision.action warn`` a pair of overlapping vehicles is
  reported again at every step they overlap; ``collisions`` counts distinct vehicle
  pairs, ``collision_events`` the per-step reports.
"""
from __future__ import annotations

import math
import os
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from narl_highway.demand import Departures
from narl_highway.semantics import HUMAN, ROBOT, VehicleType

from .isolation import SumoRunError, run_isolated
from .sumo_runtime import SumoSimulationError, check_sumo, sumo_command

__all__ = ["replay_departures", "replay_departures_isolated"]

#: How many collisions the result lists individually (``collision_log``).
COLLISION_LOG_LIMIT = 100


def _sumo_module(use_traci: bool):
    if use_traci:
        import traci

        return traci
    import libsumo

    return libsumo


def _read_text(path: Path) -> str:
    try:
        return path.read_text(errors="replace")
    except OSError:
        return ""


def _step_count(duration: float, step_length: float) -> int:
    n = duration / step_length
    steps = int(round(n))
    if abs(steps - n) > 1e-6:
        steps = int(math.ceil(n))
    return max(steps, 1)


def replay_departures(
    net_path: str | os.PathLike, departures: Departures, step_length: float = 1.0, duration: float | None = None,
    seed: int = 0, hv_type: VehicleType = HUMAN, rv_type: VehicleType = ROBOT, record_every: int = 0,
    use_traci: bool = False, *, time_to_teleport: float = -1.0, collision_mingap_factor: float = 0.0,
    time_to_impatience: float = 300.0, no_warnings: bool = True, extra: Sequence[str] = (),
    work_dir: str | os.PathLike | None = None,
) -> dict[str, Any]:
    """Replay ``departures`` on ``net_path`` in SUMO and return the run's statistics.

    Runs in the calling process (which must not already hold a libsumo simulation);
    use :func:`replay_departures_isolated` to run it in a fresh spawned process.

    ``duration`` defaults to ``departures.duration`` (s); if it is not a multiple of
    ``step_length`` the run ends at the next multiple (``end_time``). ``record_every=k``
    (> 0) records every k-th step (after the step) into ``result["trajectories"]``.
    ``work_dir`` is where the route file and SUMO's error log go (default: a temporary
    directory, removed afterwards). The SUMO options are those of
    :func:`.sumo_runtime.sumo_command`; ``extra`` is appended to them.

    Result keys: ``sumo_version``, ``backend``, ``command``, ``net_path``, ``step_length``,
    ``seed``, ``duration``, ``steps``, ``end_time``, ``startup_s`` (SUMO start: net and
    route loading), ``wall_s`` (stepping only, recording excluded), ``record_s``,
    ``close_s``, ``vehicle_updates`` (sum over steps of vehicles in the network),
    ``updates_per_s``, ``max_in_network``, ``departures``, ``rv_departures``, ``loaded`` (read from the route
    file so far; SUMO reads ahead, so this is not "due"),
    ``inserted``, ``arrived``, ``still_in_network``, ``still_queued_for_insertion``,
    ``not_yet_due``, ``unaccounted``, ``in_teleport``, ``teleports`` (teleport starts),
    ``teleported_vehicles`` (distinct), ``collisions`` (distinct vehicle pairs),
    ``collision_events``, ``collisions_by_type``, ``collisions_by_lane``,
    ``collision_log`` (first :data:`COLLISION_LOG_LIMIT`: time, collider, victim, type,
    lane, pos), ``time_to_teleport``, ``per_step`` (int32 arrays [steps], entry k for the
    step ending at ``(k + 1) * step_length``: ``in_network``, ``departed``, ``arrived``), and ``trajectories`` (``None`` unless recording):
    a dict of numpy arrays ``time`` [K], ``offsets`` [K+1] (rows of recorded step k are
    ``offsets[k]:offsets[k+1]``), and per row ``vehicle_id`` (str), ``vehicle_index``
    (departure index, int32), ``lane_id`` (str), ``lane_position`` (m), ``speed`` (m/s);
    rows of a step are ordered by departure index.
    """
    net = Path(net_path)
    if not net.is_file():
        raise FileNotFoundError(f"SUMO net file not found: {net}")
    if not isinstance(departures, Departures):
        raise TypeError(f"departures must be a narl_highway.demand.Departures, got {type(departures).__name__}")
    step_length = float(step_length)
    if not (math.isfinite(step_length) and step_length > 0):
        raise ValueError(f"step_length must be a finite positive number, got {step_length!r}")
    duration = float(departures.duration if duration is None else duration)
    if not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"duration must be a finite positive number of seconds, got {duration!r}")
    if isinstance(record_every, bool) or int(record_every) != record_every or record_every < 0:
        raise ValueError(f"record_every must be an integer >= 0, got {record_every!r}")
    record_every = int(record_every)
    hv_type.validate()
    rv_type.validate()
    if hv_type.id == rv_type.id:
        raise ValueError(f"hv_type and rv_type must have different ids, both are {hv_type.id!r}")

    version = check_sumo(use_traci=use_traci)
    sim = _sumo_module(use_traci)
    steps = _step_count(duration, step_length)

    tmp = None
    if work_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="narl-replay-")
        out_dir = Path(tmp.name)
    else:
        out_dir = Path(work_dir)
        out_dir.mkdir(parents=True, exist_ok=True)
    try:
        route_path = departures.write_sumo_routes(out_dir / "departures.rou.xml", hv_type=hv_type, rv_type=rv_type)
        error_log = out_dir / "sumo-errors.log"
        cmd = sumo_command(net, route_path, step_length=step_length, seed=seed, extra=extra,
                           time_to_teleport=time_to_teleport, collision_mingap_factor=collision_mingap_factor,
                           time_to_impatience=time_to_impatience, no_warnings=no_warnings, error_log=error_log)
        t0 = time.perf_counter()
        try:
            sim.start(cmd)
        except Exception as exc:  # noqa: BLE001 -- libsumo raises its own TraCIException types
            raise SumoSimulationError(f"SUMO could not start on net {net}: {type(exc).__name__}: {exc}",
                                      _read_text(error_log)) from exc
        startup_s = time.perf_counter() - t0
        try:
            loaded_at_start = sim.simulation.getLoadedNumber()  # read during start-up, before any step
            stats = _step_loop(sim, departures, steps, step_length, record_every, error_log, loaded_at_start)
        finally:
            t1 = time.perf_counter()
            try:
                sim.close()
            except Exception:  # noqa: BLE001 -- closing a failed simulation may raise again
                pass
            close_s = time.perf_counter() - t1
    finally:
        if tmp is not None:
            tmp.cleanup()

    n_dep = len(departures)
    last_step_time = (steps - 1) * step_length
    not_yet_due = int(np.count_nonzero(departures.time > last_step_time + 1e-6))
    inserted, arrived, in_net = stats["inserted"], stats["arrived"], stats["still_in_network"]
    queued = stats["still_queued_for_insertion"]
    wall_s = stats.pop("wall_s")
    result: dict[str, Any] = {
        "sumo_version": version,
        "backend": "traci" if use_traci else "libsumo",
        "command": cmd,
        "net_path": str(net),
        "step_length": step_length,
        "seed": int(seed),
        "duration": duration,
        "steps": steps,
        "startup_s": startup_s,
        "wall_s": wall_s,
        "close_s": close_s,
        "updates_per_s": stats["vehicle_updates"] / wall_s if wall_s > 0 else float("nan"),
        "departures": n_dep,
        "rv_departures": departures.rv_count,
        "not_yet_due": not_yet_due,
        "unaccounted": n_dep - inserted - queued - not_yet_due,
        "in_teleport": inserted - arrived - in_net,
        "time_to_teleport": float(time_to_teleport),
    }
    result.update(stats)
    return result


def _step_loop(sim, departures: Departures, steps: int, step_length: float, record_every: int,
               error_log: Path, loaded_at_start: int) -> dict[str, Any]:
    simulation, vehicle = sim.simulation, sim.vehicle
    index_of = {vid: i for i, vid in enumerate(departures.vehicle_ids())}
    updates = inserted = arrived = teleports = 0
    loaded = loaded_at_start
    max_in_net = 0
    teleported: set[str] = set()
    collision_events = 0
    pairs: dict[tuple[str, str], tuple] = {}
    collision_log: list[dict] = []
    rec_time: list[float] = []
    rec_offsets = [0]
    rec_vid: list[str] = []
    rec_lane: list[str] = []
    rec_pos: list[float] = []
    rec_speed: list[float] = []
    record_s = 0.0
    series_in_net = np.zeros(steps, dtype=np.int32)
    series_departed = np.zeros(steps, dtype=np.int32)
    series_arrived = np.zeros(steps, dtype=np.int32)
    t_start = time.perf_counter()
    k = 0
    try:
        for k in range(1, steps + 1):
            sim.simulationStep()
            n = vehicle.getIDCount()
            updates += n
            if n > max_in_net:
                max_in_net = n
            dep = simulation.getDepartedNumber()
            arr = simulation.getArrivedNumber()
            inserted += dep
            arrived += arr
            series_in_net[k - 1], series_departed[k - 1], series_arrived[k - 1] = n, dep, arr
            loaded += simulation.getLoadedNumber()
            tp = simulation.getStartingTeleportNumber()
            if tp:
                teleports += tp
                teleported.update(simulation.getStartingTeleportIDList())
            if simulation.getCollidingVehiclesNumber():
                now = simulation.getTime()
                for c in simulation.getCollisions():
                    collision_events += 1
                    key = tuple(sorted((c.collider, c.victim)))
                    if key not in pairs:
                        pairs[key] = (c.type, c.lane)
                        if len(collision_log) < COLLISION_LOG_LIMIT:
                            collision_log.append({"time": now, "collider": c.collider, "victim": c.victim,
                                                  "type": c.type, "lane": c.lane, "pos": c.pos})
            if record_every and k % record_every == 0:
                r0 = time.perf_counter()
                ids = sorted(vehicle.getIDList(), key=lambda v: index_of.get(v, -1))
                rec_time.append(simulation.getTime())
                rec_vid.extend(ids)
                rec_lane.extend(vehicle.getLaneID(v) for v in ids)
                rec_pos.extend(vehicle.getLanePosition(v) for v in ids)
                rec_speed.extend(vehicle.getSpeed(v) for v in ids)
                rec_offsets.append(len(rec_vid))
                record_s += time.perf_counter() - r0
    except Exception as exc:  # noqa: BLE001
        raise SumoSimulationError(f"SUMO failed at step {k} (t = {k * step_length:g} s): {type(exc).__name__}: {exc}",
                                  _read_text(error_log)) from exc
    wall_s = time.perf_counter() - t_start - record_s
    trajectories = None
    if record_every:
        trajectories = {
            "time": np.asarray(rec_time, dtype=np.float64),
            "offsets": np.asarray(rec_offsets, dtype=np.int64),
            "vehicle_id": np.asarray(rec_vid, dtype=str),
            "vehicle_index": np.asarray([index_of.get(v, -1) for v in rec_vid], dtype=np.int32),
            "lane_id": np.asarray(rec_lane, dtype=str),
            "lane_position": np.asarray(rec_pos, dtype=np.float64),
            "speed": np.asarray(rec_speed, dtype=np.float64),
        }
    return {
        "end_time": float(simulation.getTime()),
        "wall_s": wall_s,
        "record_s": record_s,
        "vehicle_updates": updates,
        "max_in_network": max_in_net,
        "loaded": loaded,
        "inserted": inserted,
        "arrived": arrived,
        "still_in_network": vehicle.getIDCount(),
        "still_queued_for_insertion": len(simulation.getPendingVehicles()),
        "teleports": teleports,
        "teleported_vehicles": len(teleported),
        "collisions": len(pairs),
        "collision_events": collision_events,
        "collisions_by_type": dict(Counter(t for t, _ in pairs.values())),
        "collisions_by_lane": dict(Counter(lane for _, lane in pairs.values()).most_common()),
        "collision_log": collision_log,
        "per_step": {"in_network": series_in_net, "departed": series_departed, "arrived": series_arrived},
        "trajectories": trajectories,
    }


def replay_departures_isolated(
    net_path: str | os.PathLike, departures: Departures, step_length: float = 1.0, duration: float | None = None,
    seed: int = 0, hv_type: VehicleType = HUMAN, rv_type: VehicleType = ROBOT, record_every: int = 0,
    use_traci: bool = False, *, timeout: float | None = None, **options: Any,
) -> dict[str, Any]:
    """:func:`replay_departures` in a fresh spawned process (see :mod:`.isolation`).

    A missing net file raises ``FileNotFoundError`` here, before any process starts; a
    failure in the child raises :class:`.isolation.SumoRunError` (with the child's
    traceback or exit code); ``timeout`` (s) kills a run that takes longer. ``options``
    are the keyword-only options of :func:`replay_departures`.
    """
    if not Path(net_path).is_file():
        raise FileNotFoundError(f"SUMO net file not found: {Path(net_path)}")
    user_dir = options.pop("work_dir", None)
    # The parent owns the work directory, so it is removed even if the child crashes, and
    # SUMO's error log can be read here after a crash.
    tmp = tempfile.TemporaryDirectory(prefix="narl-replay-") if user_dir is None else None
    work_dir = Path(tmp.name if tmp is not None else user_dir)
    kwargs = dict(net_path=str(net_path), departures=departures, step_length=step_length, duration=duration,
                  seed=seed, hv_type=hv_type, rv_type=rv_type, record_every=record_every, use_traci=use_traci,
                  work_dir=str(work_dir), **options)
    try:
        return run_isolated(replay_departures, kwargs, timeout=timeout, label=f"replay {Path(net_path).name}")
    except SumoRunError as err:
        if err.kind != "crash":
            raise
        log = _read_text(work_dir / "sumo-errors.log").strip()
        hint = (f"SUMO error log: {log}" if log else
                "SUMO left no message; it crashes like this on a malformed net or route file")
        raise SumoRunError(f"{err.summary} (net {net_path}). {hint}", kind=err.kind, label=err.label,
                           exitcode=err.exitcode, output_tail=err.output_tail) from None
    finally:
        if tmp is not None:
            tmp.cleanup()
