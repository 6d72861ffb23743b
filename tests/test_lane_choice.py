"""Strategic lane choice: lanes that fork, chains of short edges, the look-ahead distance.

The engine has no lane changing on an edge: a vehicle picks its lane when it enters an
edge. These tests pin down how it picks on the Colorado net, at the places where a wrong
pick made turning vehicles queue on every lane and block the through traffic behind them
(docs/semantics.md, "Vehicles", lanes).
"""
from __future__ import annotations

import numpy as np
import pytest

from narl_highway.engine.kernels import choose_lane, reach_table, route_connection
from narl_highway.scenario import load_scenario
from narl_highway.simulation import make_engine

LOOKAHEAD = 300.0  # m, the engine's default


@pytest.fixture(scope="module")
def graph():
    return load_scenario("colorado_springs").lane_graph("signalized")


def _route(graph, *edge_ids):
    e = graph.edge_index()
    return np.array([e[x] for x in edge_ids], np.int32)


def _choose(graph, edges, rear, lookahead=LOOKAHEAD):
    slot_ptr, reach_tab = reach_table(np.array([0, len(edges)], np.int32), edges, graph, lookahead)
    ln, _ = choose_lane(0, 0, np.zeros(1, np.int32), np.array([len(edges)], np.int32), edges, graph.edge_lane_ptr,
                        graph.edge_lanes, graph.lane_passenger, rear, slot_ptr, reach_tab)
    return graph.lane_ids[ln]


def _lane(graph, lane_id):
    return graph.lane_ids.tolist().index(lane_id)


def test_a_left_turner_takes_the_turn_lane_before_a_short_edge_even_when_it_is_full(graph):
    # 978613913#0 (42.7 m, 5 lanes) feeds the 0.8 m edge 978613913#1, whose lane 4 alone
    # turns left into 1318569357: a left-turner must take lane 4 already on #0, or it
    # queues on a through lane and blocks the through traffic behind it
    left = _route(graph, "978613913#0", "978613913#1", "1318569357")
    through = _route(graph, "978613913#0", "978613913#1", "1318569361#0")
    rear = graph.lane_length.copy()
    assert _choose(graph, left, rear) == "978613913#0_4"
    assert _choose(graph, through, rear) in {f"978613913#0_{i}" for i in range(4)}
    rear[graph.lanes_of_edge(graph.edge_index()["978613913#0"])[-1]] = 1.0
    assert _choose(graph, left, rear) == "978613913#0_4"


# The ramp chain into intersection 17's approach: 229489602#3 (353 m, 3 lanes) ->
# 229489602#3-AddedOffRampEdge (92 m, 4 lanes; its lane 3 forks into lanes 3 and 4 of the
# next edge) -> 229489602#4 (161 m, 5 lanes; lane 4 alone turns left into 223369742#1).
RAMP = "229489602#3-AddedOffRampEdge"
LEFT = ("229489602#3", RAMP, "229489602#4", "223369742#1")
THROUGH = ("229489602#3", RAMP, "229489602#4", "229489592#2")


def test_the_lane_graph_keeps_both_connections_of_a_lane_that_forks(graph):
    fork = _lane(graph, f"{RAMP}_3")
    rows = np.flatnonzero(graph.conn_from_lane == fork)
    assert sorted(graph.lane_ids[graph.conn_to_lane[rows]].tolist()) == ["229489602#4_3", "229489602#4_4"]
    assert np.all(np.diff(graph.conn_key) >= 0)  # sorted, so a fork's rows are adjacent
    assert len(set(graph.conn_key[rows].tolist())) == 1


def test_a_vehicle_takes_the_branch_of_a_fork_that_leads_on_along_its_route(graph):
    fork = _lane(graph, f"{RAMP}_3")

    def branch(edges):
        c = route_connection(fork, 0, 1, np.zeros(1, np.int32), np.array([len(edges)], np.int32), edges,
                             graph.lane_length, graph.conn_key, graph.conn_to_lane, graph.n_edges, LOOKAHEAD)
        return graph.lane_ids[graph.conn_to_lane[c]]

    assert branch(_route(graph, *LEFT)) == "229489602#4_4"
    assert branch(_route(graph, *THROUGH)) == "229489602#4_3"  # the first, rightmost branch


def test_a_left_turner_takes_its_lane_before_a_chain_of_short_edges_even_when_it_is_the_fullest(graph):
    rear = graph.lane_length.copy()
    lanes = graph.lanes_of_edge(graph.edge_index()["229489602#3"])
    rear[lanes[2]] = 5.0  # the only lane that leads on to the left turn is nearly full
    # 92 + 161 m separate the end of 229489602#3 from the point where lanes 0-1 stop
    # leading on, well inside the look-ahead: the left-turner queues in lane 2 ...
    assert _choose(graph, _route(graph, *LEFT), rear) == "229489602#3_2"
    # ... through vehicles take the freest lane, and so would a left-turner that looked
    # only 100 m ahead (the queue would then form on every lane)
    assert _choose(graph, _route(graph, *THROUGH), rear) == "229489602#3_0"
    assert _choose(graph, _route(graph, *LEFT), rear, lookahead=100.0) == "229489602#3_0"
    # on the ramp edge itself, the fork's lane is the left-turner's only choice
    assert _choose(graph, _route(graph, *LEFT[1:]), rear) == f"{RAMP}_3"


def test_a_lane_that_leads_on_for_the_whole_lookahead_is_as_good_as_any(graph):
    # 892128262#0 lanes 3 and 4 both turn left into -229507553#3 (506 m, 2 lanes), whose
    # lane 1 only U-turns: lane 4 stops leading on 506 m past the junction. Within a 300 m
    # look-ahead both are good, so left-turners use both (as SUMO's, which change lanes on
    # the 506 m edge); looking 600 m ahead, lane 3 alone would serve the turn.
    edges = _route(graph, "892128262#0", "-229507553#3", "-229507553#2")
    rear = graph.lane_length.copy()
    lane3, lane4 = _lane(graph, "892128262#0_3"), _lane(graph, "892128262#0_4")
    rear[lane3] = 50.0
    assert _choose(graph, edges, rear) == "892128262#0_4"
    rear[lane3], rear[lane4] = graph.lane_length[lane3], 50.0
    assert _choose(graph, edges, rear) == "892128262#0_3"
    rear[lane3], rear[lane4] = 50.0, graph.lane_length[lane4]
    assert _choose(graph, edges, rear, lookahead=600.0) == "892128262#0_3"


def test_a_lane_that_gets_through_one_more_junction_wins_over_metres(graph):
    # 978613907#0 (28 m): only lane 4 reaches the left turn at J0, but that turn ends on a
    # 0.2 m dead-end lane; every lane's continuation is under half a metre. The one that
    # gets through the junction must still win, or left-turners spread over every lane.
    edges = _route(graph, "978613907#0", "978613907#1", "1318565916#0", "1318565916#1")
    rear = graph.lane_length.copy()
    rear[_lane(graph, "978613907#0_4")] = 1.0
    assert _choose(graph, edges, rear) == "978613907#0_4"


def test_the_lookahead_is_validated():
    with pytest.raises(ValueError, match="strategic_lookahead"):
        make_engine("colorado_springs", duration=10.0, strategic_lookahead=0.0)
    with pytest.raises(ValueError, match="strategic_lookahead"):
        make_engine("colorado_springs", duration=10.0, strategic_lookahead=float("inf"))


def _passes(incoming_speed: float | None, incoming_dist: float = 2.0) -> bool:
    """lanechange.pass_standing alone on one 2-lane edge (its last): vehicle 0 stands 8 m
    into lane 0 behind a standing vehicle (1) at 30 m; lane 1 is empty, and vehicle 2, at
    ``incoming_speed`` (None: absent), is about to enter lane 1 from the junction before it,
    ``incoming_dist`` m short of its start. Does vehicle 0 move to lane 1?"""
    from narl_highway.engine.lanechange import pass_standing

    f, i = (lambda *x: np.array(x, np.float64)), (lambda *x: np.array(x, np.int64))
    lane = np.array([0, 0, 2], np.int32)
    has = incoming_speed is not None
    inc_ptr = i(0, 0, 1 if has else 0, 1 if has else 0)
    v, new = pass_standing(i(0, 1), lane, f(8.0, 30.0, 0.0), f(0.0, 0.0, incoming_speed or 0.0), f(5.0, 5.0, 5.0),
                           f(2.5, 2.5, 2.5), f(4.5, 4.5, 4.5), i(0, 0, 0), np.ones(3, np.int32), np.zeros(3, np.int32),
                           np.array([False, False, True]), np.array([0, 0, 1], np.int32), f(100.0, 100.0, 5.0),
                           np.ones(3, bool), np.array([0, 1, 0], np.int32), np.array([0, 2, 3], np.int32),
                           np.array([0, 1, 2], np.int32), i(0), f(0.0), inc_ptr, i(2) if has else i(),
                           f(incoming_dist) if has else f(), 0.1, 1.0)
    return v.tolist() == [0] and new.tolist() == [1]


def test_a_vehicle_passes_a_standing_leader_only_if_vehicles_entering_the_lane_can_brake_for_it():
    # a vehicle about to leave the junction onto the free lane is a follower there too
    # (SUMO looks for followers on the lanes before): a change in front of one at 12 m/s
    # 2 m short of the lane made it brake at 11.5 m/s² in one step, past its emergency
    # deceleration (the physics invariants caught it on Colorado)
    assert _passes(None)
    assert not _passes(12.0)
    assert _passes(1.0)  # slow enough to brake for it comfortably
    assert _passes(12.0, incoming_dist=60.0)  # far enough
