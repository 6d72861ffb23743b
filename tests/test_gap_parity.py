"""Gap acceptance at a priority junction, light engine against SUMO, vehicle by vehicle.

A minor-road vehicle reaches its line just before a major-road vehicle passes; a second
major vehicle follows G s behind the first. Each backend either lets the minor vehicle in
between the two (it accepts the gap) or behind the second. The light engine must take
the same decision as SUMO for every G but at most one (the critical gap may differ by
one second), and enter within 2 s of SUMO's entry time. With a major vehicle that turns
(a left turn, which yields at its wait point inside the junction and so reaches the
crossing slowly), this holds with ``minor_links='wait_point'`` (docs/fidelity.md).
"""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libsumo")

from narl_highway.demand import Departures  # noqa: E402
from narl_highway.semantics import HUMAN  # noqa: E402
from narl_highway.scenario import Scenario  # noqa: E402
from narl_highway.simulation import make_engine  # noqa: E402
from narl_highway.validation.sumo_backend import make_sumo_engine  # noqa: E402

from nets import junction_entry_times, priority_cross, single_route_demand  # noqa: E402

GAPS = (4.0, 5.0, 6.0, 7.0, 8.0, 10.0)
HUMAN_DECEL = HUMAN.decel  # m/s^2, comfortable
MINOR = {"straight": ["SC", "CN"], "left": ["SC", "CW"]}


@pytest.fixture(scope="module")
def cross_net(tmp_path_factory):
    return priority_cross(tmp_path_factory.mktemp("pcross"))


def _entry_times(sc, dep, backend, **options):
    """Run ``dep`` on ``sc`` without signals in ``backend``: each vehicle's junction entry time (s)."""
    make = make_engine if backend == "light" else make_sumo_engine
    eng = make(sc, departures=dep, duration=dep.duration, junction_mode="priority", measure_start=0.0, **options)
    try:
        return junction_entry_times(eng)
    finally:
        if backend == "sumo":
            eng.close()


def _scenario(net, routes):
    demand = single_route_demand(routes)
    return Scenario.from_net(net, demand, controlled=["C"], unsignalized_net=net, name="priority cross"), demand


def _entries(net, major, minor, gap, backend, **options):
    """Entry times (s) of the minor vehicle and the two major ones."""
    sc, demand = _scenario(net, [major, minor])
    # the minor vehicle (400 m) reaches its line at about 35 s, the first major one (300 m) a
    # few seconds later
    dep = Departures(np.array([0.0, 10.0, 10.0 + gap]), np.array([1, 0, 0], np.int32), np.zeros(3, bool),
                     demand.routes, demand.route_ids, 150.0)
    return _entry_times(sc, dep, backend, **options)


def _compare(net, major, minor, **options):
    disagree, worst = 0, 0.0
    for gap in GAPS:
        light = _entries(net, major, minor, gap, "light", **options)
        sumo = _entries(net, major, minor, gap, "sumo")
        assert np.isfinite(light).all() and np.isfinite(sumo).all(), (gap, light, sumo)
        disagree += bool(light[0] < light[2]) != bool(sumo[0] < sumo[2])
        worst = max(worst, abs(light[0] - sumo[0]))
    return disagree, worst


@pytest.mark.parametrize("minor", sorted(MINOR))
def test_gap_to_a_straight_major_vehicle_is_judged_as_in_sumo(cross_net, minor):
    disagree, worst = _compare(cross_net, ["WC", "CE"], MINOR[minor])
    assert disagree <= 1
    assert worst <= 6.0  # the one gap judged differently moves the entry by that gap


@pytest.mark.parametrize("major", [["EC", "CS"], ["WC", "CN"]], ids=["left-across", "left-onto-the-minor-exit"])
def test_gap_behind_a_turning_major_vehicle_with_wait_point_rule(cross_net, major):
    disagree, worst = _compare(cross_net, major, MINOR["straight"], minor_links="wait_point")
    assert disagree == 0
    assert worst <= 2.0


def test_side_road_waits_for_a_left_turn_standing_at_its_wait_point(cross_net):
    """A main-road left turn (east -> south) stands at its wait point inside the junction
    while right turns from the west merge into its exit; the side-road vehicle going
    straight does not yield to those right turns, but it does to the left turn, whose path
    it crosses beyond the wait point: both backends let it in only after the left turn."""
    sc, demand = _scenario(cross_net, [["WC", "CS"], ["EC", "CS"], ["SC", "CN"]])
    stream = np.arange(8.0, 60.0, 2.5)  # right turners from the west every 2.5 s
    times = np.concatenate(([0.0, 10.0], stream))
    routes = np.concatenate(([2, 1], np.zeros(len(stream), int))).astype(np.int32)
    order = np.argsort(times, kind="stable")
    dep = Departures(times[order], routes[order], np.zeros(len(times), bool), demand.routes, demand.route_ids, 150.0)
    side, left = int(np.flatnonzero(order == 0)[0]), int(np.flatnonzero(order == 1)[0])
    for backend in ("light", "sumo"):
        entered = _entry_times(sc, dep, backend)
        # the left turn entered long before the last right turner had passed, and stood
        assert entered[left] < 45.0
        last_right = max(t for i, t in enumerate(entered) if i not in (side, left) and np.isfinite(t))
        assert entered[side] > last_right, backend


def _merge_after_platoon(net, **options):
    """A side-road right turn (south -> east) stands while a platoon (every 3 s) passes west
    -> east, then the next major vehicle comes G s behind the platoon's last: does it merge
    in that gap? The number of G (of 6-10 s) at which the backends decide differently."""
    sc, demand = _scenario(net, [["WC", "CE"], ["SC", "CE"]])
    platoon = np.arange(10.0, 41.0, 3.0)
    disagree = 0
    for gap in (6.0, 7.0, 8.0, 9.0, 10.0):
        times = np.concatenate(([0.0], platoon, [platoon[-1] + gap]))
        routes = np.concatenate(([1], np.zeros(len(platoon) + 1, int))).astype(np.int32)
        dep = Departures(times, routes, np.zeros(len(times), bool), demand.routes, demand.route_ids, 200.0)
        light = _entry_times(sc, dep, "light", **options)
        sumo = _entry_times(sc, dep, "sumo")
        disagree += bool(light[0] < light[-1]) != bool(sumo[0] < sumo[-1])
    return disagree


def test_merge_after_a_platoon_with_sumos_merge_speed_check(cross_net):
    """SUMO's vehicle that has stood (impatience > 0) assumes a foe brakes only at its
    deceleration x that impatience, so it does not merge ahead of one that could then not
    follow it safely: with ``merge_speeds='sumo'`` the light engine refuses the same gaps."""
    assert _merge_after_platoon(cross_net, merge_speeds="sumo") == 0


@pytest.mark.xfail(strict=True, reason="known difference (docs/fidelity.md): by default the light engine has no "
                                       "merge-speed check, so after a platoon it merges into gaps of 6-9 s that SUMO "
                                       "refuses")
def test_merge_after_a_platoon_by_default(cross_net):
    assert _merge_after_platoon(cross_net) <= 1


@pytest.mark.parametrize("option", ["approach_speed", "minor_links", "merge_speeds", "impatient_arrival"])
def test_unknown_option_values_are_refused_by_name(cross_net, option):
    sc, _ = _scenario(cross_net, [["WC", "CE"], ["SC", "CN"]])
    with pytest.raises(ValueError, match=option):
        make_engine(sc, duration=10.0, junction_mode="priority", **{option: "sometimes"})


def test_foe_braking_matches_sumos_formula():
    """kernels._foe_braking against MSLink::computeFoeArrivalTimeBraking, by hand."""
    from narl_highway.engine.kernels import IMPATIENCE_BRAKING_DELAY, _foe_braking

    # no impatience: on time, at its own braking arrival speed (0: it can stop in 150 m)
    assert _foe_braking(150.0, 13.9, 150.0 / 13.9, 0.5, 4.5, 0.0, 1.0) == (150.0 / 13.9, 0.0)
    # ... and one that cannot stop (10 m at 13.9 m/s) arrives at sqrt(v^2 - 2 b d)
    t, v = _foe_braking(10.0, 13.9, 10.0 / 13.9, 0.0, 4.5, 0.0, 1.0)
    assert v == pytest.approx(np.sqrt(13.9 ** 2 - 2 * 4.5 * 10.0))
    # strong impatience: braking at 4.5 x 0.9 it stops within 150 m: 30 s later, at 0 m/s
    t, v = _foe_braking(150.0, 13.9, 150.0 / 13.9, 0.5, 4.5, 0.9, 1.0)
    assert t == pytest.approx(150.0 / 13.9 + IMPATIENCE_BRAKING_DELAY) and v == 0.0
    # slight impatience: braking at 4.5 x 0.01 it hardly slows: SUMO's closed form
    d, v0, t_foe, imp = 150.0, 13.9, 150.0 / 13.9, 0.01
    m = 4.5 * imp
    v_avg = d / (t_foe + 1.0)
    t_e = 1.0  # the yielding vehicle's arrival (0.5 s) on the next step
    dtt = t_foe - t_e
    dd, aa = dtt * m, dtt * dtt * m / 2
    x = (np.sqrt(4 * (v_avg - dd) ** 2 - 8 * m * aa) * -0.5 - dd + v_avg) / m
    t, v = _foe_braking(d, v0, t_foe, 0.5, 4.5, imp, 1.0)
    assert t == pytest.approx(t_foe + x) and v == pytest.approx(v_avg - (dtt + x) * m)
    assert v > 0.9 * v_avg  # so a merge ahead of it is unsafe: the check that holds a stood vehicle


def test_turns_are_entered_at_the_turns_speed_with_approach_speed_limit(cross_net):
    """A major-road left turn (east -> south) with a free way: by default it enters at the
    road's speed and brakes inside; with approach_speed='limit' it arrives at the turn's
    limit and never brakes harder than its comfortable deceleration."""
    sc, demand = _scenario(cross_net, [["EC", "CS"]])
    dep = Departures(np.array([0.0]), np.array([0], np.int32), np.zeros(1, bool), demand.routes, demand.route_ids,
                     60.0)
    seen = {}
    for mode in ("free", "limit"):
        eng = make_engine(sc, departures=dep, duration=60.0, junction_mode="priority", measure_start=0.0,
                          approach_speed=mode)
        g = eng.graph
        first_inside, worst_brake, prev = None, 0.0, None
        while not eng.done:
            eng.step()
            if eng.state[0] != 1:
                continue
            if prev is not None:
                worst_brake = max(worst_brake, (prev - eng.speed[0]) / eng.dt)
            prev = float(eng.speed[0])
            ln = eng.lane[0]
            if first_inside is None and g.lane_internal[ln]:
                first_inside = (float(eng.speed[0]), float(g.lane_speed[ln]))
        seen[mode] = (first_inside, worst_brake)
    (v_free, limit), brake_free = seen["free"]
    (v_lim, _), brake_lim = seen["limit"]
    assert limit < 13.0  # a turn slower than the road
    assert v_free > 1.2 * limit and brake_free > HUMAN_DECEL
    assert v_lim <= 1.05 * limit and brake_lim <= HUMAN_DECEL + 1e-9
