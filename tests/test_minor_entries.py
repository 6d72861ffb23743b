"""The entry observer at yielding lines (validation/minor_entries.py): what it records
agrees with the junction entries themselves, it changes nothing in the run, and it reads
the SUMO backend's mirrored arrays the same way."""
from __future__ import annotations

import numpy as np
import pytest

import nets
from narl_highway.demand import Departures
from narl_highway.scenario import Scenario
from narl_highway.simulation import make_engine
from narl_highway.validation.minor_entries import FOLLOW_WINDOW_S, MinorEntries, main, summarize


def _scene(tmp_path, headway: float):
    """Two side-road vehicles at a priority cross (200 m arms) at t = 0, a dense priority
    stream crossing their way (every 3 s up to 45 s: the two queue at the line), then one
    every ``headway`` s."""
    net = nets.cross(tmp_path, tls=False, arm=200.0)
    routes = [["A1B1", "B1C1"], ["C1B1", "B1A1"], ["B0B1", "B1B2"], ["B2B1", "B1B0"]]
    sc = Scenario.from_net(net, nets.single_route_demand(routes, 0.05), controlled=["B1"], unsignalized_net=net,
                           name="x")
    stream = list(np.arange(0.0, 45.0, 3.0)) + [t for t in 45.0 + headway * np.arange(1, 5) if t < 120.0]
    times = [0.0, 0.0] + stream
    dep = Departures(time=np.array(times), route=np.array([0, 0] + [2] * len(stream), np.int32),
                     is_rv=np.zeros(len(times), bool),
                     routes=sc.demand.routes, route_ids=sc.demand.route_ids, duration=200.0)
    return sc, dep


def _run(sc, dep, observer=None, backend="light", **config):
    eng = make_engine(sc, departures=dep, duration=200.0, junction_mode="priority", measure_start=0.0,
                      backend=backend, **config)
    try:
        entered = np.full(len(dep.time), np.nan)
        while not eng.done:
            eng.step()
            if observer is not None:
                observer(eng)
            act = eng.active
            inside = act[eng.graph.lane_internal[eng.lane[act]]]
            entered[inside[np.isnan(entered[inside])]] = eng.time
        return entered, eng.metrics.summary()
    finally:
        if hasattr(eng, "close"):
            eng.close()


@pytest.mark.parametrize("headway", [7.0, 30.0])
def test_leaders_and_followers_are_the_side_road_entries(tmp_path, headway):
    sc, dep = _scene(tmp_path, headway)
    obs = MinorEntries()
    entered, summary = _run(sc, dep, obs, leave_speed="follow")
    assert summary["collisions"] == 0 and summary["arrived"] == len(dep.time)
    # the priority stream does not yield: only the two side-road vehicles are leaders, the
    # first with the second right behind it, the second alone
    assert [e.has_follower for e in obs.entries] == [True, False]
    first, second = obs.entries
    # each found inside the step after its entry decision, at the time the engine shows it
    assert first.time == entered[0] and second.time == entered[1]
    # it followed exactly when the second entered within the window of the first
    assert first.followed == (entered[1] - entered[0] <= FOLLOW_WINDOW_S)
    # a leader takes a gap, so no priority foe was about to arrive when it went
    assert first.foe_arrival > 3.0 and second.foe_arrival > 3.0
    assert first.stood > 0.0
    s = summarize(obs.entries)
    assert s["leaders"] == 2 and s["with_follower"] == 1 and s["followed"] == float(first.followed)
    stood = [x.stood for x in obs.entries if x.stood > 0]
    assert s["leader_stood"] == len(stood) / 2 and s["leader_stood_mean"] == np.mean(stood)
    assert summarize(obs.entries, at={5})["leaders"] == 0


def test_observing_changes_nothing(tmp_path):
    sc, dep = _scene(tmp_path, 6.0)
    plain = _run(sc, dep)
    observed = _run(sc, dep, MinorEntries())
    assert np.array_equal(plain[0], observed[0], equal_nan=True)
    assert plain[1].keys() == observed[1].keys()
    for k, v in plain[1].items():
        assert np.array_equal(np.asarray(v), np.asarray(observed[1][k]), equal_nan=True), k


def test_the_sumo_backend_is_read_the_same_way(tmp_path):
    pytest.importorskip("libsumo")
    sc, dep = _scene(tmp_path, 30.0)
    obs = MinorEntries()
    entered, _ = _run(sc, dep, obs, backend="sumo")
    assert [e.has_follower for e in obs.entries] == [True, False]
    first = obs.entries[0]
    assert first.time == entered[0] and first.foe_arrival > 3.0 and first.stood > 0.0
    assert first.followed == (entered[1] - entered[0] <= FOLLOW_WINDOW_S)


@pytest.mark.parametrize("variant, message", [
    ("leave_speed=follow,inside_foes", "KEY=VALUE"),
    ("leave_speeds=follow", "unknown light option 'leave_speeds'"),
    ("waiting_speed=1", "set by the validation itself"),
    ("inside_timing=late", "inside_timing must be"),
])
def test_the_command_refuses_a_bad_variant_before_running(capsys, variant, message):
    with pytest.raises(SystemExit):
        main(["colorado_springs", "--no-sumo", "--variant", variant])
    assert message in capsys.readouterr().err
