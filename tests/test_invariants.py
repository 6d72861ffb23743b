"""Physics invariants, checked after every step (engine/invariants.py), and the lane-merge
rule that keeps them: a vehicle leaving a junction follows the vehicles that enter its
lane before it, whatever internal lane they come from."""
from __future__ import annotations

import numpy as np
import pytest

import nets
from narl_highway.engine.controllers import make_controller
from narl_highway.engine.invariants import InvariantViolation, StepSnapshot, check_step
from narl_highway.scenario import Scenario
from narl_highway.simulation import make_engine

CONTROLLERS = ("signalized", "unsignalized", "always_go", "fcfs")


def _run_checked(scenario, controller: str, duration: float, seed: int = 0):
    mode = {"signalized": "signal", "unsignalized": "priority"}.get(controller, "rv")
    eng = make_engine(scenario, duration=duration, seed=seed, rv_rate=0.6 if mode == "rv" else 0.0,
                      junction_mode=mode, check_invariants=True)
    eng.run(make_controller(controller) if mode == "rv" else None)
    return eng


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_colorado_keeps_every_invariant_for_the_whole_protocol_run(controller):
    # 1,500 s (the evaluation protocol's run), every invariant checked after every step;
    # merges on Colorado (lane drops, parallel turn lanes onto one lane, on-ramps) made
    # vehicles overlap by up to 5 m and brake at 27.7 m/s² before engine revision 8. Since
    # revision 11 a merge-overlap event is rare, not absent (1 in 24 runs of 1,500 s, seeds
    # 0-5 x these controllers): a vehicle that switches its exit lane in its last step
    # before a junction, onto a lane another vehicle approaches from another link too fast
    # to brake for it; it is held at the end of its internal lane, stopped, and counted
    s = _run_checked("colorado_springs", controller, 1500.0).metrics.summary()
    assert s["merge_overlaps"] <= 1
    assert s["arrived"] > 1500 and s["passages"] > 5000


@pytest.mark.parametrize("grid", ["grid-2x2", "grid-4x4"])
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_grids_keep_every_invariant(grid, controller):
    s = _run_checked(grid, controller, 600.0, seed=1).metrics.summary()
    assert s["merge_overlaps"] == 0
    assert s["arrived"] > 0


@pytest.fixture(scope="module")
def parallel_merge(tmp_path_factory):
    """Both lanes of a 2-lane road take one lane at a junction, over links that are not
    foes: nothing but the merge leaders orders them (tests/nets.py, merge_net)."""
    net = nets.merge_net(tmp_path_factory.mktemp("merge"), "parallel")
    return Scenario.from_net(net, nets.single_route_demand([["ab", "bc", "cd"]], rate=0.5), name="parallel merge")


def test_parallel_streams_onto_one_lane_neither_overlap_nor_brake_hard(parallel_merge):
    # before revision 8 this scene had 158 overlapping vehicle-steps in 900 s (vehicles put
    # at position 0 of the merge lane inside the one ahead) and vehicles braking above 9 m/s²
    eng = make_engine(parallel_merge, duration=900.0, seed=0, junction_mode="priority", check_invariants=True)
    used = set()
    while not eng.done:
        act = eng.active
        used.update(eng.graph.lane_ids[eng.lane[act]].tolist())
        eng.step()
    s = eng.metrics.summary()
    assert {"ab_0", "ab_1"} <= used  # both lanes of ab carry traffic, and all of it merges
    assert s["merge_overlaps"] == 0
    assert s["arrived"] > 300


def test_merging_vehicles_enter_the_lane_one_behind_the_other(parallel_merge):
    eng = make_engine(parallel_merge, duration=600.0, seed=3, junction_mode="priority")
    g = eng.graph
    to_cd = g.lane_edge[g.link_to_lane] == int(np.flatnonzero(g.edge_ids == "cd")[0])
    (merge_lane,) = g.link_from_lane[to_cd]  # the one lane of bc that leads on
    seen = 0
    while not eng.done:
        eng.step()
        on = eng.active[eng.lane[eng.active] == merge_lane]
        order = on[np.argsort(eng.pos[on])]
        gaps = eng.pos[order[1:]] - eng.length[order[1:]] - eng.pos[order[:-1]]
        assert (gaps >= -1e-6).all(), f"t = {eng.time:g} s: vehicles overlap on {g.lane_ids[merge_lane]}"
        seen += len(on)
    assert seen > 1000


# -- the checker fails where it must ---------------------------------------------------
@pytest.fixture
def stepped(road):
    eng = make_engine(road, duration=300.0, seed=0, junction_mode="priority")
    for _ in range(120):
        eng.step()
    assert len(eng.active) >= 3
    return eng


def _check_after(eng, corrupt):
    before = StepSnapshot.take(eng)
    corrupt(eng)
    check_step(eng, before)


def _two_on_one_lane(eng):
    act = eng.active
    for lane in np.unique(eng.lane[act]):
        on = act[eng.lane[act] == lane]
        if len(on) >= 2:
            return on[np.argsort(eng.pos[on])]
    pytest.skip("no lane holds two vehicles")


def test_the_checker_reports_an_overlap(stepped):
    f, lead = _two_on_one_lane(stepped)[:2]

    def overlap(e):
        e.pos[f] = e.pos[lead] - e.length[lead] + 1.0

    with pytest.raises(InvariantViolation, match=rf"vehicle {f} .* overlaps the vehicle ahead, {lead}, by 1.000 m"):
        _check_after(stepped, overlap)


@pytest.mark.parametrize("field,value,message", [
    ("speed", np.nan, "must be finite"), ("speed", -1.0, "speed >= 0"), ("pos", np.inf, "must be finite"),
    ("pos", 1e6, "outside the lane"), ("pos", -3.0, "outside the lane"),
])
def test_the_checker_reports_a_bad_position_or_speed(stepped, field, value, message):
    v = int(stepped.active[0])

    def corrupt(e):
        getattr(e, field)[v] = value

    with pytest.raises(InvariantViolation, match=message):
        _check_after(stepped, corrupt)


def test_the_checker_reports_an_unexplained_hard_brake(stepped):
    v = int(stepped.active[np.argmax(stepped.speed[stepped.active])])
    assert stepped.speed[v] > 10.0

    def brake(e):
        e.speed[v] = 0.0

    with pytest.raises(InvariantViolation, match=rf"vehicle {v} .* above its emergency deceleration"):
        _check_after(stepped, brake)
    # a counted merge event explains it
    before = StepSnapshot.take(stepped)
    stepped.speed[v] = 0.0
    stepped.metrics.merge_overlap_vehicles = np.array([v])
    check_step(stepped, before)


@pytest.mark.parametrize("corrupt,message", [
    (lambda e, v: (e.state.__setitem__(v, 2), e.lane.__setitem__(v, -1)), "arrival time exactly when arrived"),
    (lambda e, v: e.lane.__setitem__(v, -1), "lane exactly when active"),
    (lambda e, v: e.state.__setitem__(v, 0), "state 0 after 1"),
    (lambda e, v: e.state.__setitem__(v, 7), "state 7"),
])
def test_the_checker_reports_a_vehicle_in_no_or_two_states(stepped, corrupt, message):
    v = int(stepped.active[0])
    with pytest.raises(InvariantViolation, match=message):
        _check_after(stepped, lambda e: corrupt(e, v))


def test_the_checks_change_nothing():
    a, b = (make_engine("grid-2x2", duration=300.0, seed=2, junction_mode="priority", measure_start=100.0,
                        check_invariants=check) for check in (False, True))
    a.run()
    b.run()
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.speed, b.speed)
    sa, sb = a.metrics.summary(), b.metrics.summary()
    assert sa["passages"] > 0 and sa["mean_waiting"] == sb["mean_waiting"]


def test_simulate_check_invariants_flag_runs_clean():
    from typer.testing import CliRunner

    from narl_highway.cli import app

    r = CliRunner().invoke(app, ["simulate", "grid-2x2", "--controller", "fcfs", "--duration", "200",
                                 "--warmup", "100", "--check-invariants"])
    assert r.exit_code == 0, r.output
    assert "merge overlaps" in r.output


@pytest.mark.parametrize("scenario,controller", [("cologne3", "fcfs"), ("spider-4x3", "unsignalized"),
                                                 ("grid-3x3-rbl", "signalized")])
def test_no_vehicle_is_inserted_in_front_of_one_that_cannot_stop_for_it(scenario, controller):
    # on these suite networks a vehicle was inserted at the start of a lane that another
    # was about to enter from a junction at 13-14 m/s, 1-5 m away: it braked at 9-12.8
    # m/s² (each case failed the checks before insertion looked at the incoming vehicles)
    s = _run_checked(scenario, controller, 300.0).metrics.summary()
    assert s["merge_overlaps"] == 0 and s["inserted"] > 0
