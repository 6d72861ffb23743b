"""Engine physics and semantics on small nets with analytic expectations."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import nets
from rv_scenes import assert_bad_commands_leave_state_untouched, hold_first_rv_at_line, release, stop_all
from narl_highway.demand import Departures
from narl_highway.engine.controllers import AlwaysGo, FirstComeFirstServed
from narl_highway.engine.core import EngineError
from narl_highway.engine.idm import idm_acceleration, steady_state_gap
from narl_highway.scenario import Scenario
from narl_highway.semantics import HUMAN, ROBOT
from narl_highway.simulation import make_engine


def departures(times, routes, rv=None, route_list=(("x",),), duration=300.0):
    times = np.asarray(times, float)
    return Departures(times, np.asarray(routes, np.int32), np.asarray(rv if rv is not None else np.zeros(len(times)), bool),
                      tuple(route_list), tuple(f"r{i}" for i in range(len(route_list))), duration)


def test_idm_steady_state_gap_is_equilibrium():
    v, v0 = 8.0, 20.0
    s = steady_state_gap(v, v0, HUMAN.tau, HUMAN.delta, HUMAN.min_gap)
    a = idm_acceleration(np.array([v]), np.array([v0]), np.array([s]), np.array([0.0]), HUMAN.accel, HUMAN.decel,
                         HUMAN.tau, HUMAN.delta, HUMAN.min_gap)
    assert abs(a[0]) < 1e-9


def test_follower_reaches_idm_steady_state_gap_across_lane_ends(road):
    slow = dataclasses.replace(HUMAN, speed_factor=0.5)  # leader drives at 10 m/s
    fast = dataclasses.replace(ROBOT, speed_factor=1.0)  # follower wants 20 m/s
    dep = departures([0.0, 4.0], [0, 0], rv=[False, True], route_list=road.demand.routes, duration=150.0)
    eng = make_engine(road, dep, hv=slow, rv=fast, step_length=0.2)
    gaps = []
    while not eng.done:
        eng.step()
        if eng.state[1] == 1 and eng.state[0] == 1:
            x = eng._coord(np.array([0, 1]))
            gaps.append(x[0] - slow.length - x[1])
            assert gaps[-1] > 0, "follower passed through its leader"
        assert (eng.speed >= 0).all()
    expected = steady_state_gap(10.0, 20.0, fast.tau, fast.delta, fast.min_gap)
    assert eng.speed[0] == pytest.approx(10.0, abs=0.05)
    assert gaps[-1] == pytest.approx(expected, abs=0.5)


def test_stop_at_red_without_overshoot_and_discharge_at_green(tmp_path):
    net = nets.cross(tmp_path, tls=True)
    nets.set_program(net, [(60, "rrrrrrrrrrrr"), (60, "GGGGGGGGGGGG")])
    demand = nets.single_route_demand([["A1B1", "B1C1"]])
    sc = Scenario.from_net(net, demand, controlled=["B1"])
    dep = departures([0, 2, 4, 6, 8], [0] * 5, route_list=demand.routes, duration=120.0)
    eng = make_engine(sc, dep, junction_mode="signal", measure_start=0.0)
    g = eng.graph
    lane_len = g.lane_length[g.lanes_of_edge(g.edge_index()["A1B1"])[0]]
    for _ in range(59):
        eng.step()
    assert eng.state[0] == 1
    assert not g.lane_internal[eng.lane[0]]
    assert eng.speed[0] < 0.1
    assert lane_len - 1.0 <= eng.pos[0] <= lane_len + 1e-9  # halted at the line, no overshoot
    order = np.argsort(-eng.pos[:5])
    assert (np.diff(eng.pos[:5][order]) < 0).all()
    eng.run()
    s = eng.metrics.summary()
    assert s["arrived"] == 5  # the queue discharged at green
    assert s["passages"] == 5 and s["mean_waiting"] > 20


def test_priority_junction_hv_only_no_foe_shares_junction(cross):
    eng = make_engine(cross, duration=900.0, seed=3, junction_mode="priority")
    g = eng.graph
    while not eng.done:
        eng.step()
        assert not eng.collisions_now().any()
    s = eng.metrics.summary()
    assert s["collisions"] == 0
    assert s["conflicts_controlled"] == 0
    assert s["arrived"] > 0.8 * s["inserted"]


def test_fcfs_produces_zero_conflicts(cross):
    eng = make_engine(cross, duration=900.0, seed=1, rv_rate=1.0, junction_mode="rv", control_zone_length=100.0)
    eng.run(FirstComeFirstServed())
    s = eng.metrics.summary()
    assert s["passages"] > 50
    assert s["conflicts_controlled"] == 0 and s["collisions"] == 0


def test_always_go_conflicts_are_attributed_to_rvs(cross):
    eng = make_engine(cross, duration=900.0, seed=1, rv_rate=1.0, junction_mode="rv")
    eng.run(AlwaysGo())
    s = eng.metrics.summary()
    assert s["conflicts_controlled"] > 0
    assert s["rv_conflicts"] == s["conflicts_controlled"]


def test_conservation_and_determinism(cross):
    def run():
        eng = make_engine(cross, duration=600.0, seed=7, rv_rate=0.5, junction_mode="rv")
        traj = []
        while not eng.done:
            req = eng.decision_requests()
            acts = (((req["vehicle"] + eng.step_index) // 7) % 2).astype(np.int8)  # a deterministic Stop/Go mix
            eng.step(req["vehicle"], acts)
            traj.append(np.concatenate([eng.pos, eng.speed]))
            inserted = np.isfinite(eng.insert_time).sum()
            assert inserted == (eng.state == 2).sum() + (eng.state == 1).sum()
            departed = (eng.depart_time <= eng.time).sum()
            assert departed == inserted + eng.metrics.summary()["insertion_queue"]
        return np.array(traj), eng.metrics.summary()

    a, sa = run()
    b, sb = run()
    assert np.array_equal(a, b)
    assert sa["passages"] > 0
    np.testing.assert_equal({k: v for k, v in sa.items()}, {k: v for k, v in sb.items()})


def test_stop_holds_rv_at_line_and_go_releases_it(cross):
    eng = make_engine(cross, duration=300.0, seed=2, rv_rate=1.0, junction_mode="rv", control_zone_length=120.0)
    held = hold_first_rv_at_line(eng)
    assert held is not None
    for i in range(30):  # stays until Go (after creeping up to the line)
        assert held in eng.decision_requests()["vehicle"]
        stop_all(eng)
        assert i < 3 or eng.speed[held] < 0.1
        assert eng._line_distance(np.array([held]))[0] > 0
    assert eng._line_distance(np.array([held]))[0] <= eng.config.control_zone_length
    assert eng.metrics.max_hold >= 25
    release(eng, held)
    assert held not in eng.decision_requests()["vehicle"]


def test_bad_commands_leave_state_untouched(cross):
    eng = make_engine(cross, duration=100.0, seed=0, rv_rate=1.0, junction_mode="rv")
    assert_bad_commands_leave_state_untouched(eng)
    eng.run(AlwaysGo())
    with pytest.raises(EngineError, match="finished"):
        eng.step()


def test_bad_config_and_departures(cross):
    with pytest.raises(ValueError, match="step_length"):
        make_engine(cross, duration=10.0, step_length=float("nan"))
    with pytest.raises(ValueError, match="junction_mode"):
        make_engine(cross, duration=10.0, junction_mode="chaos")
    with pytest.raises(ValueError, match="accel"):
        make_engine(cross, duration=10.0, hv=dataclasses.replace(HUMAN, accel=-1.0))
    with pytest.raises(ValueError, match="route"):
        make_engine(cross, departures([1.0], [99], route_list=cross.demand.routes))
    with pytest.raises(ValueError, match="rv_rate"):
        make_engine(cross, duration=10.0, rv_rate=1.7)
