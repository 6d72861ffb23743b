"""The libsumo backend (validation/sumo_backend.py) against the lightweight engine.

Parity tolerances (measured values in brackets, libsumo 1.28):

- Car following, one lane, an HV leader at 10 m/s and three RVs behind it, 150 s:
  SUMO moves a vehicle for the first time in the step *after* its insertion, the engine
  in its insertion step, so the engine's state at time t is compared with SUMO's at
  t + dt. With IDM ``stepping`` = step length (the backend's default) positions agree
  within 0.5 m [0.10 m at 1 s and 0.5 s steps: SUMO's departPos "base" is 0.1 m
  ahead] and speeds within 0.05 m/s [0.0013 at 1 s, 7e-10 at 0.5 s]; with SUMO's
  default IDM stepping (0.25 s) at a 1 s step within 2 m [1.72] and 0.6 m/s [0.53].
  Without the one-step shift the insertion lag dominates: 17 m and 2.6 m/s at 1 s.
- One signalized 4-way intersection, 0.24 veh/s for 400 s, run 600 s: the same number
  of passages (every vehicle passes), mean waiting per passage within 3 s and a factor
  1.33 [seeds 0-5: |diff| 0.2-2.4 s, ratio 0.94-1.20], the same signal state on
  every link at every step (SUMO reports, between steps, the state the step just made ran
  under, i.e. the engine's program state one step earlier; ``signal_states()`` is the
  engine's, the state the next step runs under, on both backends).
"""
from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

import nets
from rv_scenes import assert_bad_commands_leave_state_untouched, hold_first_rv_at_line, release, stop_all
from narl_highway.demand import Departures
from narl_highway.engine.controllers import AlwaysGo, FirstComeFirstServed
from narl_highway.engine.core import Engine, EngineError
from narl_highway.engine.metrics import MetricsRecorder
from narl_highway.scenario import Scenario
from narl_highway.semantics import GO, HUMAN, ROBOT, STOP
from narl_highway.simulation import make_departures, make_engine

libsumo = pytest.importorskip("libsumo")

from narl_highway.validation.sumo_backend import (  # noqa: E402
    SumoBackendError, SumoEngine, make_sumo_engine, run_sumo_summary, run_sumo_summary_isolated,
)
from narl_highway.validation.sumo_runtime import SumoSimulationError, check_sumo  # noqa: E402


def truncated(dep: Departures, until: float, duration: float) -> Departures:
    keep = dep.time < until
    return Departures(dep.time[keep], dep.route[keep], dep.is_rv[keep], dep.routes, dep.route_ids, duration)


# ------------------------------------------------------------------------ accounting
def test_conservation_and_mirror_of_sumo_state(cross):
    # 0.64 veh/s into four single-lane arms: more than insertion capacity, the queue is not empty
    with make_sumo_engine(cross, duration=300.0, seed=3, junction_mode="signal", measure_start=0.0) as eng:
        assert isinstance(eng, Engine) and type(eng.metrics).__mro__[1] is MetricsRecorder
        sim = eng._sim
        while not eng.done:
            eng.step()
            inserted = int(np.isfinite(eng.insert_time).sum())
            assert inserted == (eng.state == 2).sum() + (eng.state == 1).sum()
            s = eng.metrics.summary()
            assert s["departures"] == inserted + s["insertion_queue"]
            # SUMO's own books: vehicles on the road, and its insertion queue (departures it has tried)
            act = eng.active
            assert len(act) == sim.vehicle.getIDCount()
            tried = (eng.depart_time <= eng.time - eng.dt + 1e-9) & ~np.isfinite(eng.insert_time)
            assert eng.sumo_pending() == int(tried.sum())
            lanes = eng.lane[act]
            assert (lanes >= 0).all()
            ids = [eng.vehicle_ids[v] for v in act[:5]]
            assert [eng.graph.lane_ids[eng.lane[v]] for v in act[:5]] == [sim.vehicle.getLaneID(i) for i in ids]
            assert (eng.pos[act] <= eng.graph.lane_length[lanes] + 1e-6).all()
            edge = eng.routes.edges[eng.route_base[act] + eng.k[act]]
            normal = ~eng.graph.lane_internal[lanes]
            assert (eng.graph.lane_edge[lanes][normal] == edge[normal]).all()  # k is the current edge
    assert s["insertion_queue"] > 0 and s["arrived"] > 0 and s["passages"] > 0
    assert s["backend"] == "libsumo" and s["sumo_version"] == check_sumo() == eng.sumo_version
    assert s["teleports"] == 0
    assert eng.closed


# ------------------------------------------------------------------ step-level parity
def _trajectories(factory, scenario, dep, **kw):
    eng = factory(scenario, dep, **kw)
    xs, vs = [], []
    while not eng.done:
        eng.step()
        on = eng.state == 1
        xs.append(np.where(on, eng._coord(np.arange(len(dep))), np.nan))
        vs.append(np.where(on, eng.speed, np.nan))
    if isinstance(eng, SumoEngine):
        eng.close()
    return np.array(xs), np.array(vs), eng


@pytest.mark.parametrize("dt, stepping, tol_x, tol_v", [(1.0, None, 0.5, 0.05), (0.5, None, 0.5, 0.05),
                                                       (1.0, 0.25, 2.0, 0.6)])
def test_car_following_trajectories_agree(road, dt, stepping, tol_x, tol_v):
    slow = dataclasses.replace(HUMAN, speed_factor=0.5)  # leader at 10 m/s, followers want 20 m/s
    dep = Departures(np.array([0.0, 4.0, 8.0, 12.0]), np.zeros(4, np.int32), np.array([False, True, True, True]),
                     road.demand.routes, road.demand.route_ids, 150.0)
    kw = dict(hv=slow, rv=ROBOT, step_length=dt)
    xl, vl, light = _trajectories(make_engine, road, dep, **kw)
    xs, vs, sumo = _trajectories(make_sumo_engine, road, dep, idm_stepping=stepping, **kw)
    np.testing.assert_array_equal(light.insert_time, sumo.insert_time)
    # SUMO moves a vehicle from the step after its insertion: compare light(t) with SUMO(t + dt)
    dx = np.abs(xl[:-1] - xs[1:])
    dv = np.abs(vl[:-1] - vs[1:])
    both = np.isfinite(dx)
    assert both.sum(axis=0).min() > 0.8 * len(dx)  # every vehicle compared over most of the run
    assert np.nanmax(dx) < tol_x, np.nanmax(dx, axis=0)
    assert np.nanmax(dv) < tol_v, np.nanmax(dv, axis=0)
    assert (np.diff(xs[-1]) < 0).all()  # order kept, nobody passed through its leader
    assert sumo.speed[0] == pytest.approx(10.0, abs=0.05)


def test_signalized_intersection_passages_and_waiting_agree(tmp_path):
    sc = nets.cross_scenario(tmp_path, rate=0.03)
    dep = truncated(make_departures(sc, 600.0, seed=1), 400.0, 600.0)
    kw = dict(junction_mode="signal", measure_start=0.0)
    light = make_engine(sc, dep, **kw)
    light.run()
    with make_sumo_engine(sc, dep, seed=1, **kw) as sumo:
        prev = None
        while not sumo.done:
            sumo.step()
            # SUMO reports the state the step just made ran under: the engine's program one step earlier
            if prev is not None:
                np.testing.assert_array_equal(sumo.sumo_signal_states(), prev)
            prev = sumo.signal_states()
    a, b = light.metrics.summary(), sumo.metrics.summary()
    assert a["arrived"] == b["arrived"] == len(dep)
    assert a["passages"] == b["passages"] == len(dep)  # one controlled crossing per route
    assert abs(a["mean_waiting"] - b["mean_waiting"]) <= 3.0
    assert 1 / 1.33 <= b["mean_waiting"] / a["mean_waiting"] <= 1.33
    assert b["mean_waiting"] > 5.0  # the scene does make vehicles wait at red
    assert b["collisions"] == 0 and b["sumo_collisions"] == 0


def test_two_foe_streams_with_a_major_green_enter_together_in_both_backends(tmp_path):
    # a plan with two foe links on G at once: SUMO lets both streams in (a G does not
    # wait), and so does the engine; entries agree within SUMO's one-step lag
    sc, dep = nets.all_green_cross(tmp_path)
    kw = dict(duration=120.0, junction_mode="signal", measure_start=0.0)
    light = make_engine(sc, dep, **kw)
    entered_light = nets.junction_entry_times(light)
    with make_sumo_engine(sc, dep, seed=0, **kw) as sumo:
        entered_sumo = nets.junction_entry_times(sumo)
    assert np.isfinite(entered_light).all() and np.isfinite(entered_sumo).all()
    assert np.abs(entered_sumo - entered_light).max() <= 2.0
    assert np.abs(entered_sumo[0::2] - entered_sumo[1::2]).max() <= 1.0  # each pair enters together in SUMO
    a, b = light.metrics.summary(), sumo.metrics.summary()
    assert a["mean_waiting"] == 0.0 and b["mean_waiting"] == 0.0
    assert a["conflicts"] > 0 and b["conflicts"] > 0


# -------------------------------------------------------------------------- rv mode
@pytest.mark.parametrize("controller", [FirstComeFirstServed, AlwaysGo])
def test_rv_controllers_run_end_to_end(cross, controller):
    kw = dict(duration=300.0, seed=1, rv_rate=0.6, junction_mode="rv", measure_start=50.0)
    with make_sumo_engine(cross, **kw) as eng:
        n_req = 0
        while not eng.done:
            req = eng.decision_requests()
            assert set(req) == {"vehicle", "intersection", "direction", "movement", "distance", "speed", "command"}
            assert eng.is_rv[req["vehicle"]].all() and (req["distance"] <= eng.config.control_zone_length).all()
            n_req += len(req["vehicle"])
            eng.step(*controller()(eng)) if len(req["vehicle"]) else eng.step()
            assert set(eng.last_entries) == {"vehicle", "link", "junction", "intersection", "conflict", "command", "forced"}
        s = eng.metrics.summary()
    assert n_req > 0 and s["passages"] > 30 and s["arrived"] > 30
    assert s["forced_commits"] == s["stop_refusals"]
    if controller is AlwaysGo:
        assert s["max_rv_hold"] == 0.0
        assert s["conflicts_controlled"] > 0 and s["rv_conflicts"] <= s["conflicts_controlled"]
    else:
        assert s["max_rv_hold"] > 5.0  # Stop commands held RVs


def test_stop_holds_rv_at_line_and_go_releases_it(cross):
    with make_sumo_engine(cross, duration=300.0, seed=2, rv_rate=1.0, junction_mode="rv",
                          control_zone_length=120.0) as eng:
        held = hold_first_rv_at_line(eng)
        assert held is not None
        vid = eng.vehicle_ids[held]
        for _ in range(30):  # stays until Go
            assert held in eng.decision_requests()["vehicle"]
            stop_all(eng)
            assert eng.speed[held] < 0.1 and 0 < eng._line_distance(np.array([held]))[0] < 1.0
        assert eng._sim.vehicle.isStopped(vid)
        assert eng.metrics.max_hold >= 25
        release(eng, held)
        assert held not in eng.decision_requests()["vehicle"]
        for _ in range(15):
            eng.step()
        assert eng.xing[held] == eng.xing_end[held]  # passed its intersection
        assert eng._sim.vehicle.getSpeedMode(vid) == 31  # back to SUMO's default after the junction
        p = eng.metrics.passages()
        assert p["hold"][p["vehicle"] == held][0] >= 25


def test_a_stop_sent_twice_leaves_one_hold_and_go_releases_it(cross):
    # a Stop re-sent for the same crossing (the request re-registers on a new lane) must
    # not schedule a second hold: the Go that ends the first would leave the RV held by the
    # second for the rest of the run (seen in Colorado, where it locked a cluster)
    with make_sumo_engine(cross, duration=300.0, seed=2, rv_rate=1.0, junction_mode="rv",
                          control_zone_length=120.0) as eng:
        V = eng._sim.vehicle
        while not eng.done:
            v = eng.decision_requests()["vehicle"]
            far = v[(eng.speed[v] > 1.0) & (eng._line_distance(v) > 60.0)] if len(v) else v
            if len(far):
                break
            eng.step()
        rv = int(far[0])
        vid = eng.vehicle_ids[rv]
        assert eng._set_stop(rv, vid) and eng._set_stop(rv, vid)
        assert len(V.getStops(vid, 5)) == 1
        eng._release(vid)
        assert len(V.getStops(vid, 5)) == 0
        held = hold_first_rv_at_line(eng)
        vid = eng.vehicle_ids[held]
        assert V.isStopped(vid) and eng._set_stop(held, vid)  # re-sent while holding: kept as is
        assert len(V.getStops(vid, 5)) == 1
        release(eng, held)
        for _ in range(15):
            eng.step()
        assert eng.xing[held] == eng.xing_end[held] and len(V.getStops(vid, 5)) == 0


def test_bad_commands_raise_engine_errors(cross):
    with make_sumo_engine(cross, duration=100.0, seed=0, rv_rate=1.0, junction_mode="rv") as eng:
        assert_bad_commands_leave_state_untouched(eng)
        eng.run(AlwaysGo())
        with pytest.raises(EngineError, match="finished"):
            eng.step()
    eng = make_sumo_engine(cross, duration=100.0, seed=0)
    eng.step()
    eng.close()
    with pytest.raises(EngineError, match="closed"):
        eng.step()
    eng.close()  # idempotent


def test_same_seed_gives_identical_runs(cross):
    def run():
        with make_sumo_engine(cross, duration=200.0, seed=7, rv_rate=0.5, junction_mode="rv", measure_start=0.0) as eng:
            traj = []
            while not eng.done:
                req = eng.decision_requests()
                acts = (((req["vehicle"] + eng.step_index) // 7) % 2).astype(np.int8)  # a deterministic Stop/Go mix
                eng.step(req["vehicle"], acts)
                traj.append(np.concatenate([eng.pos, eng.speed]))
            return np.array(traj), eng.metrics.summary()

    a, sa = run()
    b, sb = run()
    assert np.array_equal(a, b)
    assert sa["passages"] > 0
    np.testing.assert_equal(sa, sb)


# ------------------------------------------------------------------ process and input
def test_one_libsumo_simulation_per_process(cross):
    first = make_sumo_engine(cross, duration=30.0)
    with pytest.raises(SumoBackendError, match="already running"):
        make_sumo_engine(cross, duration=30.0)
    first.run()
    first.close()
    with make_sumo_engine(cross, duration=30.0) as second:  # after close(), a new one starts
        second.run()
        assert second.metrics.summary()["inserted"] == first.metrics.summary()["inserted"]
    assert second.closed and first.metrics.summary()["time"] == 30.0  # results stay readable


def test_bad_input_clear_errors(cross, tmp_path):
    v = "unsignalized"
    args = (cross.lane_graph(v), cross.intersections(v), cross.routes(v), make_departures(cross, 20.0))
    with pytest.raises(ValueError, match="net_path"):
        SumoEngine(*args)
    with pytest.raises(FileNotFoundError, match="nope.net.xml"):
        SumoEngine(*args, net_path=tmp_path / "nope.net.xml")
    with pytest.raises(SumoBackendError, match="not the net"):
        SumoEngine(*args, net_path=cross.net_path("signalized"))
    # a net our reader accepts but SUMO rejects
    bad = tmp_path / "bad.net.xml"
    bad.write_text(cross.net_path(v).read_text().replace('<junction id="B1" type="priority"',
                                                         '<junction id="B1" type="chaos"'))
    bad_sc = Scenario.from_net(bad, cross.demand, controlled=["B1"])
    with pytest.raises(SumoSimulationError, match="not a valid node type"):
        make_sumo_engine(bad_sc, duration=20.0)
    with make_sumo_engine(cross, duration=20.0) as ok:  # a failed start leaves nothing behind
        ok.run()


def test_teleports_are_counted_and_reported(cross):
    with make_sumo_engine(cross, duration=200.0, seed=1, junction_mode="signal", time_to_teleport=5.0) as eng:
        while not eng.done:
            eng.step()
            assert np.isfinite(eng.insert_time).sum() == (eng.state == 2).sum() + (eng.state == 1).sum()
        s = eng.metrics.summary()
    assert s["teleports"] == eng.teleports > 0


def test_isolated_run_matches_in_process_run(cross):
    kw = dict(duration=120.0, seed=4, rv_rate=0.6, junction_mode="rv")
    here = run_sumo_summary(cross, "fcfs", **kw)
    there = run_sumo_summary_isolated(cross, "fcfs", timeout=120, **kw)
    for key in ("passages", "mean_waiting", "arrived", "inserted", "insertion_queue", "conflicts", "forced_commits",
                "vehicle_updates", "sumo_version", "backend"):
        assert here[key] == there[key] or (here[key] != here[key] and there[key] != there[key]), key


@pytest.mark.skipif(shutil.which("sumo") is None and not __import__("os").environ.get("SUMO_HOME"),
                    reason="no sumo binary for TraCI")
def test_traci_gives_the_same_run(cross):
    kw = dict(duration=60.0, seed=2, rv_rate=0.6, junction_mode="rv")
    lib = run_sumo_summary(cross, "fcfs", **kw)
    tra = run_sumo_summary(cross, "fcfs", use_traci=True, **kw)
    assert tra["backend"] == "traci" and lib["backend"] == "libsumo"
    for key in ("passages", "arrived", "inserted", "vehicle_updates", "conflicts", "forced_commits"):
        assert lib[key] == tra[key], key


def test_a_stop_carried_over_a_small_junction_is_released_by_go():
    # ingolstadt1: approach 653473569#5 -> small uncontrolled junction -> 164051413 (8.9 m)
    # -> the controlled junction. An RV told Stop on the first edge keeps its command (and
    # its hold, placed on the crossing's edge) over the small junction; the Go it gets
    # there must release the hold. It once did not (the backend forgot the Stop at every
    # junction entry, so the Go left the RV held for good, and FCFS, which reserves the
    # link of a granted RV, locked the whole net at t = 450 s).
    held_on_go = {}  # RV slot: steps it stood held by SUMO while told Go

    def upstream_stop(eng):
        v = eng.decision_requests()["vehicle"]
        # Go from the step after the RV entered the small junction (it is inside it, or past it)
        past = (eng.k[v] == eng.routes.xing_step[eng.xing[v]]) | eng.graph.lane_internal[eng.lane[v]]
        for x in v[past & (eng.rv_cmd[v] == GO)].tolist():
            if eng._sim.vehicle.isStopped(eng.vehicle_ids[x]):
                held_on_go[x] = held_on_go.get(x, 0) + 1
        return v, np.where(past, GO, STOP).astype(np.int8)

    with make_sumo_engine("ingolstadt1", duration=400.0, seed=0, rv_rate=1.0, junction_mode="rv") as eng:
        eng.run(upstream_stop)
        stuck = sorted(eng.vehicle_ids[x] for x, n in held_on_go.items() if n > 3)
        assert not stuck, f"RVs told Go but still held at their stop: {stuck[:5]}"
        assert len(eng.metrics.passages()["vehicle"]) > 50
