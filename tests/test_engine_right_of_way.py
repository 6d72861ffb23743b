"""Right of way over short lanes, turns waiting inside junctions (lane choice: test_lane_choice.py).

These are the rules that made the engine agree with SUMO per intersection on Colorado
Springs (docs/semantics.md, "Right of way at junctions"); each test pins one of them down.
"""
from __future__ import annotations

import numpy as np
import pytest

from narl_highway.demand import Departures
from narl_highway.engine.config import REVISION_10_JUNCTION_RULES
from narl_highway.network.lanegraph import SIG_RED
from narl_highway.scenario import load_scenario
from narl_highway.simulation import make_engine

#: the rules before SUMO's junction mechanism became the default (engine revision 11): the
#: tests of one rule switch it on alone against these, so that each pins its own effect
ONE_RULE_AT_A_TIME = REVISION_10_JUNCTION_RULES


def test_no_vehicle_runs_a_red_it_could_have_stopped_for():
    # Colorado has approach lanes of 0.2-3 m between small junctions and the signalized
    # ones: a vehicle must decide for a signal's line before it reaches the short lanes,
    # or it is carried through on red. The only red entries left are vehicles that could
    # not stop comfortably any more when the light turned red (yellow runners).
    eng = make_engine("colorado_springs", duration=400.0, seed=0, junction_mode="signal")
    g = eng.graph
    red_entries = entries = 0
    while not eng.done:
        sig = eng.signal_states()  # the signals the vehicles saw when they decided
        act = eng.active
        braking = dict(zip(act.tolist(), (eng.speed[act] ** 2 / (2 * eng.decel[act])).tolist()))
        to_line = dict(zip(act.tolist(), eng._line_distance(act).tolist()))
        eng.step()
        link, veh = eng.last_entries["link"], eng.last_entries["vehicle"]
        signalled = g.link_tl[link] >= 0
        entries += int(signalled.sum())
        for v in veh[signalled & (sig[link] == SIG_RED)].tolist():
            red_entries += 1
            assert braking[v] > to_line[v] - 0.5, f"vehicle {v} could have stopped {to_line[v]:.1f} m before the line"
    assert entries > 1000
    assert red_entries <= 0.002 * entries


def test_left_turns_wait_inside_the_junction_at_the_internal_junction(cross):
    # netgenerate's cross has internal junctions (SUMO cont links) on the left turns:
    # a left turn enters, halts at the wait point before the oncoming paths, and goes on
    # when they are clear; HV only, this never creates a conflict or a collision
    eng = make_engine(cross, duration=900.0, seed=5, junction_mode="priority")
    g = eng.graph
    waiting_inside = 0
    while not eng.done:
        eng.step()
        act = eng.active
        lane = eng.lane[act]
        first_part = eng._lane_is_wait[lane]
        stopped = eng.speed[act] < 0.1
        waiting_inside += int((first_part & stopped).sum())
        assert not eng.collisions_now().any()
    s = eng.metrics.summary()
    assert waiting_inside > 0
    assert s["conflicts_controlled"] == 0 and s["collisions"] == 0
    assert s["arrived"] > 0.8 * s["inserted"]
    assert np.isfinite(eng._link_wait).sum() > 0


def _yielding_goes_between(cross, rule: str, headway: float) -> bool:
    """A vehicle on a yielding link departs with a priority one (same arm length); a second
    priority vehicle follows ``headway`` s later. Does the yielding one enter the junction
    between the two?"""
    routes = cross.demand.routes
    minor, major = 0, 2  # A1B1 -> B1C1 yields to B0B1 -> B1B2 at B1
    dep = Departures(time=np.array([0.0, 0.0, headway]), route=np.array([minor, major, major], np.int32),
                     is_rv=np.zeros(3, bool), routes=routes, route_ids=cross.demand.route_ids, duration=90.0)
    eng = make_engine(cross, departures=dep, duration=90.0, junction_mode="priority",
                      **{**ONE_RULE_AT_A_TIME, "yield_clearance": rule})
    entered = {}
    while not eng.done:
        eng.step()
        for v in range(3):
            if v not in entered and eng.lane[v] >= 0 and eng.graph.lane_internal[eng.lane[v]]:
                entered[v] = eng.time
        assert not eng.collisions_now().any()
    assert len(entered) == 3
    return entered[1] < entered[0] < entered[2]


def test_yielding_vehicles_clear_the_whole_link_before_a_priority_foe_arrives(cross):
    # SUMO (MSLink::blockedByFoe) lets a yielding vehicle go only if every priority foe
    # arrives after it has left the link (plus jmTimegapMinor), not merely after it has
    # passed the crossing point: it accepts no gap the crossing-point rule refuses, and
    # refuses some that rule accepts (here a 5 s headway).
    headways = range(3, 9)
    by_crossing = [_yielding_goes_between(cross, "crossing", h) for h in headways]
    by_link = [_yielding_goes_between(cross, "link", h) for h in headways]
    assert by_link[-1] and not by_link[0]
    assert all(c or not lk for c, lk in zip(by_crossing, by_link))
    assert by_crossing[headways.index(5)] and not by_link[headways.index(5)]
    with pytest.raises(ValueError, match="yield_clearance"):
        make_engine(cross, duration=10.0, junction_mode="priority", yield_clearance="stop line")


def _minor_entry_in_a_stream(cross, time_to_impatience: float, headway: float = 4.0, n: int = 50) -> float:
    """A vehicle on a yielding link departs with a priority stream of ``n`` vehicles at
    ``headway`` s (too short a gap for the whole-link window); when does it enter?"""
    routes = cross.demand.routes
    minor, major = 0, 2  # A1B1 -> B1C1 yields to B0B1 -> B1B2 at B1
    dep = Departures(time=np.r_[0.0, np.arange(n) * headway], route=np.r_[minor, np.full(n, major)].astype(np.int32),
                     is_rv=np.zeros(n + 1, bool), routes=routes, route_ids=cross.demand.route_ids, duration=400.0)
    eng = make_engine(cross, departures=dep, duration=400.0, junction_mode="priority",
                      time_to_impatience=time_to_impatience)
    entered = None
    while not eng.done:
        eng.step()
        if entered is None and eng.lane[0] >= 0 and eng.graph.lane_internal[eng.lane[0]]:
            entered = eng.time
        assert not eng.collisions_now().any()
    s = eng.metrics.summary()
    # the priority vehicle it went in front of braked for it (it could stop comfortably)
    assert s["conflicts"] == 0 and s["arrived"] == n + 1
    return entered


def test_impatience_lets_a_vehicle_that_has_stood_long_force_a_gap(cross):
    # SUMO (MSLink::blockedByFoe with MSBaseVehicle::getImpatience): the longer a vehicle
    # has stood, the later it takes each priority foe that can still stop to arrive, so
    # it goes in front of one a patient vehicle waits for; the foe brakes
    stream_end = 49 * 4.0
    patient = _minor_entry_in_a_stream(cross, 0.0)
    assert patient > stream_end  # without impatience it waits for the stream to pass
    quick, slow = _minor_entry_in_a_stream(cross, 100.0), _minor_entry_in_a_stream(cross, 300.0)
    assert quick < slow < stream_end
    with pytest.raises(ValueError, match="time_to_impatience"):
        make_engine(cross, duration=10.0, junction_mode="priority", time_to_impatience=-1.0)


def test_an_rv_held_inside_a_small_junction_of_its_zone_still_awaits_a_decision():
    # 1318569356#0 -> (junction of 1.6 m) -> 1318569356#1 (0.2 m) -> intersection 8: an RV
    # told Stop halts just short of the line, on the small junction's internal lane. It
    # must still be asked (before this was fixed it dropped out of the requests and stood
    # there under its Stop for good, which starved a whole approach of intersection 8)
    import dataclasses

    from narl_highway.demand import DemandTable

    base = load_scenario("colorado_springs")
    route = ("1318569356#0", "1318569356#1", "978613917#0", "978613917#1")
    sc = dataclasses.replace(base, demand=DemandTable(("r",), (route,), np.array([0.01])))
    dep = Departures(time=np.array([0.0]), route=np.zeros(1, np.int32), is_rv=np.ones(1, bool),
                     routes=sc.demand.routes, route_ids=sc.demand.route_ids, duration=120.0)
    # a zone as long as the edge: the Stop comes early enough to halt at the line
    eng = make_engine(sc, departures=dep, duration=120.0, junction_mode="rv", control_zone_length=120.0)
    g = eng.graph
    while eng.time < 60.0:
        asked = eng.decision_requests()["vehicle"]
        if eng.state[0] == 1 and eng._line_distance(np.array([0]))[0] <= eng.config.control_zone_length:
            assert 0 in asked, f"t = {eng.time:g} s: the held RV is not asked (lane {g.lane_ids[eng.lane[0]]})"
        eng.step(asked, np.zeros(len(asked), np.int8))
    assert eng.speed[0] < 0.1
    assert g.lane_internal[eng.lane[0]], "the scene no longer holds the RV inside the small junction"
    xing_before = int(eng.xing[0])
    for _ in range(20):
        asked = eng.decision_requests()["vehicle"]
        eng.step(asked, np.ones(len(asked), np.int8))
    assert eng.xing[0] == xing_before + 1, "Go did not take the RV into intersection 8"


def test_two_foe_streams_with_a_major_green_both_enter(tmp_path):
    # A plan that gives two foe links G at once (Colorado's intersection 16, phase 2, has
    # one such pair; scenarios/colorado_springs/README.md) lets both streams in: a G does
    # not wait for anything in SUMO, so neither stream waits for the other and their
    # crossings are conflicts (the parity with SUMO is in test_sumo_backend.py)
    import nets

    # arriving in the same step (the arbitration), or at 5 m/s 1 s after the foe entered,
    # while it is inside short of the crossing (the foe-inside check)
    for lag, speed in ((0.0, 13.89), (1.0, 5.0)):
        folder = tmp_path / f"lag{lag:g}"
        folder.mkdir()
        sc, dep = nets.all_green_cross(folder, lag=lag, speed=speed)
        eng = make_engine(sc, dep, duration=120.0, junction_mode="signal", measure_start=0.0)
        entered = nets.junction_entry_times(eng)
        s = eng.metrics.summary()
        assert np.isfinite(entered).all() and s["arrived"] == len(dep)
        np.testing.assert_array_equal(entered[1::2], entered[0::2] + lag)  # neither stream waits for the other
        assert s["mean_waiting"] == 0.0
        assert s["conflicts"] >= len(dep) // 2  # at least one per pair, counted by the shared definition


def _prio_cross(tmp_path, arm: float):
    from tests.nets import cross, single_route_demand
    from narl_highway.scenario import Scenario

    net = cross(tmp_path, tls=False, arm=arm)
    routes = [["A1B1", "B1C1"], ["C1B1", "B1A1"], ["B0B1", "B1B2"], ["B2B1", "B1B0"]]
    return Scenario.from_net(net, single_route_demand(routes, 0.05), controlled=["B1"], unsignalized_net=net, name="x")


def _entries(sc, times, routes, **config):
    from tests.nets import junction_entry_times

    dep = Departures(time=np.array(times, float), route=np.array(routes, np.int32), is_rv=np.zeros(len(times), bool),
                     routes=sc.demand.routes, route_ids=sc.demand.route_ids, duration=120.0)
    eng = make_engine(sc, departures=dep, duration=120.0, junction_mode="priority", **{**ONE_RULE_AT_A_TIME, **config})
    entered = junction_entry_times(eng)
    s = eng.metrics.summary()
    assert s["collisions"] == 0 and s["arrived"] == len(times)
    return entered


def test_a_yielding_vehicle_behind_a_slow_one_needs_a_longer_gap(tmp_path):
    # SUMO's leave time (MSLink::getLeaveTime with adaptLeaveSpeed): a vehicle that will
    # leave the junction behind a slow vehicle leaves slowly, so its window is longer.
    # Two minor vehicles wait at the line of a priority stream with headway H: the first
    # takes a gap; the second, right behind it, needs a longer one ('follow') than when
    # it is assumed to accelerate freely ('free', the rule before engine revision 9)
    sc = _prio_cross(tmp_path, 200.0)
    later = []
    for headway in (6.0, 7.0, 8.0, 10.0):
        times, routes = [0.0, 0.0] + list(np.arange(10) * headway), [0, 0] + [2] * 10
        free = _entries(sc, times, routes, leave_speed="free")
        follow = _entries(sc, times, routes, leave_speed="follow")
        assert follow[0] == free[0] and follow[1] >= free[1]
        later.append(follow[1] > free[1])
    assert later[0] and not later[-1]  # short gaps refused, long ones still taken
    with pytest.raises(ValueError, match="leave_speed"):
        make_engine(sc, duration=10.0, junction_mode="priority", leave_speed="slow")


def test_a_starting_priority_foe_counts_by_its_accelerating_arrival(tmp_path):
    # SUMO estimates a foe's arrival accelerating towards its desired speed, so a
    # priority vehicle that has just started 40 m from its line (below 1 m/s, or with an
    # arrival far off at its current speed) holds a minor vehicle that would otherwise go
    sc = _prio_cross(tmp_path, 40.0)
    current = _entries(sc, [0.0, 2.0], [0, 2], foe_arrival="current")
    accelerating = _entries(sc, [0.0, 2.0], [0, 2], foe_arrival="accelerating")
    assert current[0] < current[1]  # minor first, 2 s ahead of the priority vehicle
    assert accelerating[0] > accelerating[1]  # it waits for it
    with pytest.raises(ValueError, match="foe_arrival"):
        make_engine(sc, duration=10.0, junction_mode="priority", foe_arrival="now")


def _entry_conflict(foe_speed: float, timed: bool) -> bool:
    """One vehicle enters link 0 at 3 m/s; a foe on link 1 has its rear 2 m short of the
    crossing point (5 m along both links)."""
    from narl_highway.engine.kernels import entry_conflicts

    inf = np.inf
    lane, pos = np.array([0, 1]), np.array([0.5, 8.0])
    speed, length, accel = np.array([3.0, foe_speed]), np.array([5.0, 5.0]), np.array([2.6, 2.6])
    i64 = lambda *a: np.array(a, np.int64)  # noqa: E731
    out = entry_conflicts(i64(0), i64(0), np.zeros(1, bool), lane, pos, speed, length, np.zeros(2), i64(0, 1),
                          i64(0, 1, 2), i64(0, 1), i64(0, 1, 2), i64(1, 0), np.array([5.0, 5.0]), np.array([5.0, 5.0]),
                          np.array([inf, inf]), np.zeros(2, bool), 0.1, accel, timed)
    return bool(out[0])


def test_a_conflict_is_a_foe_still_at_the_crossing_when_the_vehicle_could_reach_it():
    # SUMO lets a vehicle in while a foe inside is leaving the crossing point (its junction
    # leader logic brakes it if needed): 96 % of SUMO's conflicts by occupancy alone were
    # such entries on grid-2x2 (docs/fidelity.md). 'timed' counts a foe only if it cannot
    # clear the point, at its speed, before the entering vehicle could reach it
    assert _entry_conflict(10.0, timed=False)  # occupancy: the foe is short of clearing
    assert not _entry_conflict(10.0, timed=True)  # it clears in 0.2 s; the vehicle needs 1.1 s
    assert _entry_conflict(1.0, timed=True) and _entry_conflict(1.0, timed=False)  # 2 s: still there
    assert _entry_conflict(0.0, timed=True)  # standing over the point


def _enters_while_foe_inside(tmp_path, rule: str):
    """A minor vehicle (west->east) takes a gap at full speed; a priority one (south->north)
    follows 2 s behind it and is 26 m from its line when the minor one is inside. When does
    the priority one enter, how slow does it get before, and was the minor one inside the
    junction while it approached?"""
    tmp_path.mkdir()
    sc = _prio_cross(tmp_path, 200.0)
    dep = Departures(time=np.array([0.0, 2.0]), route=np.array([0, 2], np.int32), is_rv=np.zeros(2, bool),
                     routes=sc.demand.routes, route_ids=sc.demand.route_ids, duration=120.0)
    eng = make_engine(sc, departures=dep, duration=120.0, junction_mode="priority",
                      **{**ONE_RULE_AT_A_TIME, "inside_foes": rule})
    g = eng.graph
    entered, slowest, foe_inside = np.full(2, np.nan), np.inf, False
    inside = lambda v: eng.lane[v] >= 0 and bool(g.lane_internal[eng.lane[v]])  # noqa: E731
    while not eng.done:
        eng.step()
        for v in (0, 1):
            if np.isnan(entered[v]) and inside(v):
                entered[v] = eng.time
        if np.isnan(entered[1]) and eng.time > 12.0:  # up to speed, 60 m from its line
            slowest = min(slowest, float(eng.speed[1]))
            foe_inside |= inside(0)
        assert not eng.collisions_now().any()
    s = eng.metrics.summary()
    assert s["collisions"] == 0 and s["conflicts"] == 0 and s["arrived"] == 2
    return entered, slowest, foe_inside


def test_a_vehicle_enters_behind_a_foe_leaving_the_crossing_with_junction_leaders(tmp_path):
    # SUMO's entry link (MSLink::opened) judges approaching foes only; a foe already inside
    # is a junction leader (MSLink::getLeaderInfo): the vehicle goes on and brakes for it
    # only as far as following it (or halting short of the crossing point) needs. 'hold'
    # (engine revision 9) brakes it to halt at its line until the foe has cleared the point
    hold, slow_hold, inside_hold = _enters_while_foe_inside(tmp_path / "hold", "hold")
    follow, slow_follow, inside_follow = _enters_while_foe_inside(tmp_path / "follow", "follow")
    assert inside_hold and inside_follow
    assert hold[0] == follow[0] and hold[0] < follow[1] < hold[1]  # it goes in right behind the foe
    assert slow_hold < 6.0 < 10.0 < slow_follow  # braking for the line / hardly at all
    with pytest.raises(ValueError, match="inside_foes"):
        make_engine(_prio_cross(tmp_path / "hold", 200.0), duration=10.0, junction_mode="priority", inside_foes="yield")


def _leaders(front_x: float, foe_rear: float, foe_speed: float, entry_x: float = np.inf, entry_o: float = 0.0):
    """Vehicle 0 on link 0 (front ``front_x`` m along it, negative before it), vehicle 1 on
    foe link 1 (length 5, rear at ``foe_rear``); the paths cross 5 m along both links."""
    from narl_highway.engine.kernels import link_leaders

    i64 = lambda *a: np.array(a, np.int64)  # noqa: E731
    lane, pos = np.array([0, 1]), np.array([max(front_x, 0.0), foe_rear + 5.0])
    return link_leaders(i64(0), i64(0), np.array([front_x]), lane, pos, np.array([5.0, foe_speed]),
                        np.array([5.0, 5.0]), np.zeros(2), i64(0, 1), np.array([np.inf, np.inf]), np.zeros(2, bool),
                        0.1, np.array([entry_x, entry_o]), i64(0, 1, 2), i64(0, 1), i64(0, 1, 2), i64(1, 0),
                        np.array([5.0, 5.0]), np.array([5.0, 5.0]))


def test_junction_leaders_are_projected_onto_the_path_and_allow_driving_up_to_the_crossing():
    from narl_highway.engine.kernels import LINK_LEADER_STOP

    # 3 m before the link, the foe's rear 2 m short of the crossing: a leader 8 - 2 m ahead
    row, gap, lead_v, halt = _leaders(-3.0, 3.0, 4.0)
    assert row.tolist() == [0] and gap[0] == pytest.approx(6.0) and lead_v[0] == 4.0
    assert halt[0] == pytest.approx(8.0 - LINK_LEADER_STOP)
    assert len(_leaders(-3.0, 5.5, 4.0)[0]) == 0  # the foe has cleared the point
    assert len(_leaders(6.0, 3.0, 4.0, entry_x=1.0)[0]) == 0  # over the point itself: it clears it
    # inside both: the one that entered later brakes, unless the other is over the point
    assert len(_leaders(1.0, -1.0, 4.0, entry_x=1.0, entry_o=2.0)[0]) == 0  # foe's front 1 m short of the point
    assert len(_leaders(1.0, -1.0, 4.0, entry_x=3.0, entry_o=2.0)[0]) == 1
    assert len(_leaders(1.0, 1.0, 4.0, entry_x=1.0, entry_o=2.0)[0]) == 1  # its front is over the point
    assert len(_leaders(1.0, -1.0, 0.0, entry_x=3.0, entry_o=2.0)[0]) == 0  # standing short of it: no threat


def _entry_speed(sc, route: int, **config) -> float:
    """The speed at which a vehicle alone on the network enters the junction."""
    dep = Departures(time=np.array([0.0]), route=np.array([route], np.int32), is_rv=np.zeros(1, bool),
                     routes=sc.demand.routes, route_ids=sc.demand.route_ids, duration=60.0)
    eng = make_engine(sc, departures=dep, duration=60.0, junction_mode="priority", **{**ONE_RULE_AT_A_TIME, **config})
    while not eng.done:
        eng.step()
        if eng.lane[0] >= 0 and eng.graph.lane_internal[eng.lane[0]]:
            return float(eng.speed[0])
    raise AssertionError("it never entered")


def test_a_yielding_vehicle_approaches_slowly_until_it_sees_the_foes(tmp_path):
    # SUMO (MSVehicle::processLinkApproaches): on a link that yields, a vehicle farther
    # than the foe visibility distance from its line brakes as if to halt there, even on an
    # empty network; within it, it goes on. A priority vehicle is not slowed
    sc = _prio_cross(tmp_path, 200.0)
    minor_free, minor_vis = _entry_speed(sc, 0), _entry_speed(sc, 0, foe_visibility=4.5)
    assert minor_free > 13.0 and 0.5 < minor_vis < 7.0
    assert _entry_speed(sc, 2) == _entry_speed(sc, 2, foe_visibility=4.5)
    with pytest.raises(ValueError, match="foe_visibility"):
        make_engine(sc, duration=10.0, junction_mode="priority", foe_visibility=-1.0)


def _queued_behind_a_yielding_vehicle(tmp_path, **config):
    """Two minor-road vehicles (A, then B) on one lane of a 2-lane arm, a priority stream
    every 4 s holding A at its line. Per step while both are on normal lanes: (A's lane,
    A's speed, B's lane, B's distance to the line); and the engine."""
    from tests.nets import cross, single_route_demand
    from narl_highway.scenario import Scenario

    net = cross(tmp_path, tls=False, lanes=2)
    routes = [["A1B1", "B1C1"], ["B0B1", "B1B2"]]
    sc = Scenario.from_net(net, single_route_demand(routes, 0.05), controlled=["B1"], unsignalized_net=net, name="x")
    times = np.r_[4.0 * np.arange(25), 9.0, 11.0]
    order = np.argsort(times, kind="stable")
    route = np.r_[np.ones(25, np.int32), 0, 0][order]
    a, b = (int(np.flatnonzero(order == i)[0]) for i in (25, 26))
    dep = Departures(time=times[order], route=route, is_rv=np.zeros(27, bool), routes=sc.demand.routes,
                     route_ids=sc.demand.route_ids, duration=120.0)
    eng = make_engine(sc, departures=dep, duration=120.0, junction_mode="priority", check_invariants=True,
                      **{**ONE_RULE_AT_A_TIME, **config})
    g = eng.graph
    trace, placed = [], False
    while not eng.done:
        eng.step()
        if not placed and eng.lane[b] >= 0:
            # B was given the free lane on insertion: put it on A's lane, as a vehicle
            # that came in behind A there
            eng.lane[b], placed = eng.lane[a], True
        if eng.lane[a] >= 0 and eng.lane[b] >= 0 and not g.lane_internal[eng.lane[a]]:
            trace.append((int(eng.lane[a]), float(eng.speed[a]), int(eng.lane[b]),
                          float(g.lane_length[eng.lane[b]] - eng.pos[b])))
    return trace, eng


def test_a_vehicle_queued_behind_one_waiting_at_a_yielding_line_passes_it_on_the_free_lane(tmp_path):
    # SUMO's speed-gain lane change (LC2013): a vehicle queued behind one that waits at a
    # yielding line moves to the free neighbouring lane that goes its way and reaches the
    # line beside it. lane_change='none' keeps it on its lane behind the first
    kept, e_kept = _queued_behind_a_yielding_vehicle(tmp_path)
    passed, e_pass = _queued_behind_a_yielding_vehicle(tmp_path, lane_change="pass_standing")
    first_waits = [(l0, l1, d1) for l0, v0, l1, d1 in kept if v0 < 0.1]
    assert first_waits and all(l1 == l0 and d1 > 5.0 for l0, l1, d1 in first_waits)
    assert e_kept.lane_changes == 0
    beside = [d1 for l0, v0, l1, d1 in passed if v0 < 0.1 and l1 != l0]
    assert e_pass.lane_changes >= 1 and beside and min(beside) < 1.0
    with pytest.raises(ValueError, match="lane_change"):
        make_engine("grid-2x2", duration=10.0, junction_mode="priority", lane_change="overtake")


def _minor_entry_beside_a_held_rv(tmp_path, **config):
    """A minor-road HV and a priority-road RV told Stop reach the junction together: the
    time the HV enters, and the RV's speed then."""
    sc = _prio_cross(tmp_path, 200.0)
    dep = Departures(time=np.array([0.0, 0.0]), route=np.array([2, 0], np.int32), is_rv=np.array([True, False]),
                     routes=sc.demand.routes, route_ids=sc.demand.route_ids, duration=60.0)
    # a zone long enough for the Stop to come while the RV can still halt comfortably
    eng = make_engine(sc, departures=dep, duration=60.0, junction_mode="rv", control_zone_length=120.0,
                      check_invariants=True, **{**ONE_RULE_AT_A_TIME, **config})
    g = eng.graph
    while not eng.done:
        asked = eng.decision_requests()["vehicle"]
        eng.step(asked, np.zeros(len(asked), np.int8))  # every RV asked is told Stop
        if eng.lane[1] >= 0 and g.lane_internal[eng.lane[1]]:
            return eng.time, float(eng.speed[0])
    raise AssertionError("the HV never entered")


def test_an_rv_told_stop_is_no_approaching_foe_with_held_rv_approach_none(tmp_path):
    # SUMO's vehicle with a stop ahead registers no approach beyond it
    # (MSVehicle::planMoveInternal), so a foe does not yield to an RV braking for its
    # hold; 'registered' (default) counts it by its speed until it is below 1 m/s
    t_reg, v_reg = _minor_entry_beside_a_held_rv(tmp_path)
    t_none, v_none = _minor_entry_beside_a_held_rv(tmp_path, held_rv_approach="none")
    assert t_none < t_reg
    assert v_none > 1.0 and v_reg <= 1.0  # it went while the held RV was still moving
    with pytest.raises(ValueError, match="held_rv_approach"):
        make_engine("grid-2x2", duration=10.0, junction_mode="rv", held_rv_approach="hide")


def _minor_blocked_by_a_standing_foe(request: bool, foe_dist: float = 0.3, foe_held_rv: bool = False,
                                     ego_stood: float = 0.0, mutual: bool = False, foe_speed: float = 0.0,
                                     accelerating: bool = False, foe_inside_at: float | None = None,
                                     hold_link: bool = False, timed: bool = False, equal: bool = False) -> bool:
    """The entry test alone (kernels.junction_blocked) on two links of one junction: the
    ego stands at the line of link 0, which yields to link 1, where a foe stands
    ``foe_dist`` m before its line (or, with ``foe_inside_at``, inside link 1 with its front
    that far along it). Is the ego held?"""
    from narl_highway.engine.kernels import (Approaches, JunctionDecisions, JunctionRules, JunctionTables,
                                             VehicleState, junction_blocked)
    from narl_highway.semantics import STOP

    f64, i64, b = (lambda *x: np.array(x, np.float64)), (lambda *x: np.array(x, np.int64)), (lambda *x: np.array(x, bool))
    inf = np.inf
    decisions = JunctionDecisions(i64(0), i64(0), f64(0.3), f64(0.3), f64(0.0), f64(inf), b(False), i64(2))
    inside = foe_inside_at is not None
    approaches = Approaches(i64(0, 1), i64(0, -1 if inside else 1).reshape(2, 1), f64(0.3, foe_dist).reshape(2, 1))
    vehicles = VehicleState(i64(0, 3 if inside else 1).astype(np.int32), f64(99.7, foe_inside_at if inside else 100 - foe_dist),
                            f64(0.0, foe_speed), f64(2.6, 2.6),
                            f64(4.5, 4.5), f64(9.0, 9.0), f64(5.0, 5.0), f64(2.5, 2.5), b(False, foe_held_rv),
                            np.array([-1, STOP if foe_held_rv else -1], np.int8), b(False, False), b(False, False),
                            f64(ego_stood, 0.0), f64(1.0, 1.0), f64(4.0, 4.0), f64(1.0, 1.0))
    lane_link = np.array([-1, -1, -1, 1], np.int32)  # lane 3: the internal lane of link 1
    tables = JunctionTables(np.array([0, 0], np.int32), np.array([-1, -1], np.int32), f64(inf, inf), f64(20.0, 20.0),
                            lane_link, np.zeros(4), i64(0, 1, 2).astype(np.int32),
                            i64(1, 0).astype(np.int32), b(True, mutual), b(mutual, True), f64(10.0, 10.0),
                            f64(10.0, 10.0), np.full(4, 14.0), b(equal, equal), np.array([-1, 3], np.int32),
                            np.array([2, 2], np.int32))
    rules = JunctionRules(1.0, 1.0, 200.0, True, True, 0.1, True, 300.0 if ego_stood else 0.0, False, accelerating,
                          False, request, hold_link, timed, False, False, False)
    mem_ptr, members = (i64(0, 0, 1), i64(1)) if inside else (np.zeros(3, np.int64), np.zeros(0, np.int64))
    blocked, _ = junction_blocked(decisions, approaches, np.array([-1, -1], np.int8), np.full(4, inf), np.zeros(4),
                                  mem_ptr, members, vehicles, tables, rules)
    return bool(blocked[0])


def test_a_standing_priority_foe_requests_its_link_with_standing_foes_request():
    # SUMO: a vehicle standing at the line of a priority link sets its request, arriving
    # now; a minor vehicle does not go in front of it. By default the engine counts only
    # foes faster than 1 m/s
    assert not _minor_blocked_by_a_standing_foe(request=False)
    assert _minor_blocked_by_a_standing_foe(request=True)
    # beyond SUMO's registration reach from a standstill (a step, plus braking and headway: 5.2 m)
    assert not _minor_blocked_by_a_standing_foe(request=True, foe_dist=8.0)
    # an RV held by its Stop requests nothing (its stop ends its look-ahead)
    assert not _minor_blocked_by_a_standing_foe(request=True, foe_held_rv=True)
    # a standing foe can stop: an impatient vehicle counts it 30 s x impatience later
    assert not _minor_blocked_by_a_standing_foe(request=True, ego_stood=300.0)
    # a foe that yields to the ego's link too is not counted (each would wait for the other)
    assert not _minor_blocked_by_a_standing_foe(request=True, mutual=True)
    # nor at a right-before-left junction (SUMO's equal links): there standing requests would
    # wait for each other in a ring, which SUMO breaks by withdrawing one
    assert not _minor_blocked_by_a_standing_foe(request=True, equal=True)
    with pytest.raises(ValueError, match="standing_foes"):
        make_engine("grid-2x2", duration=10.0, junction_mode="priority", standing_foes="always")


def test_no_vehicle_stands_inside_a_junction_for_minutes_on_a_real_network():
    # cologne1 (RESCO), always-Go at its full demand: a left turn
    # halted at its wait point waited for a priority vehicle halted inside, which had taken
    # an RV queued behind the left turn as its merge leader at their common exit lane; the
    # three stood for good and the network locked. A vehicle queued behind one halted at
    # its wait point is no merge leader (it cannot reach the exit first)
    from narl_highway.controllers import run_episode

    longest = []

    def watch(eng):
        act = eng.active
        inside = act[eng.graph.lane_internal[eng.lane[act]]]
        longest.append(float(eng.stand_time[inside].max()) if len(inside) else 0.0)

    ep = run_episode("cologne1", "always_go", seed=0, duration=1000.0, measure_start=300.0, progress=watch)
    assert max(longest) < 120.0
    assert ep.metrics["passages"] > 380  # SUMO: 420 on these departures


def test_an_impatient_vehicle_still_counts_foes_with_foe_arrival_accelerating():
    # the accelerating arrival estimate once skipped the braking arrival that impatience
    # mixes in, so a vehicle that had stood 3 s ignored every foe: a foe 30 m away at
    # 10 m/s (3 s) arrives long before the ego could have left the link
    for accelerating in (False, True):
        assert _minor_blocked_by_a_standing_foe(request=False, foe_dist=30.0, foe_speed=10.0, ego_stood=3.0,
                                                accelerating=accelerating)


def test_a_foe_past_the_crossing_holds_until_it_has_left_its_link_with_inside_foes_hold_link():
    # SUMO keeps a vehicle's approach registered on its link until it has left it, and a
    # minor link waits for every registered foe; the engine by default lets the minor
    # vehicle go once the foe's rear is past the crossing point (10 m along its 20 m link)
    assert _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=12.0, foe_speed=10.0)  # rear short of it
    assert not _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=18.0, foe_speed=10.0)
    assert _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=18.0, foe_speed=10.0, hold_link=True)
    with pytest.raises(ValueError, match="inside_foes"):
        make_engine("grid-2x2", duration=10.0, junction_mode="priority", inside_foes="wait")


def test_a_foe_leaving_the_crossing_does_not_hold_with_inside_timing_timed():
    # SUMO lets a minor vehicle in behind a foe that is leaving the crossing (it brakes for
    # it inside, if need be). The crossing is 10 m along both links; the ego stands 0.3 m
    # before its line, so it could reach the point in sqrt(2 x 10.3 / 2.6) = 2.8 s. A foe
    # inside with its rear 6 m short of the point (front at 9 m, 5 m long) clears it in
    # 0.5 s at 12 m/s and 3 s at 2 m/s: with 'timed' only a foe that clears it more than
    # gap_acceptance (1 s) before the ego's arrival lets the ego go
    assert _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=9.0, foe_speed=12.0)  # 'occupancy'
    assert not _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=9.0, foe_speed=12.0, timed=True)
    assert _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=9.0, foe_speed=2.0, timed=True)
    assert _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=9.0, foe_speed=0.0, timed=True)  # halted
    # the timing releases what hold_link would still hold too: the foe has not left its link
    assert not _minor_blocked_by_a_standing_foe(request=False, foe_inside_at=9.0, foe_speed=12.0, timed=True,
                                                hold_link=True)
    with pytest.raises(ValueError, match="inside_timing"):
        make_engine("grid-2x2", duration=10.0, junction_mode="priority", inside_timing="late")
