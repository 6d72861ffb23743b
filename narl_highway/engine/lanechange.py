"""Passing a standing leader on an edge (``EngineConfig.lane_change="pass_standing"``, an option).

By default a vehicle keeps, along an edge, the lane it chose on entering it
(:func:`.kernels.choose_lane`). SUMO's vehicles also change lanes on the edge for speed
(LC2013's speed gain): a vehicle queued behind one that waits at a yielding line moves to
the neighbouring lane when that lane takes it the same way and is free, and reaches the
line beside the waiting vehicle. This option keeps only that case: a vehicle whose leader
on its lane stands (below ``waiting_speed``) within :data:`PASS_LOOK` m moves, at once and
at the same position (SUMO's default lane change takes one step), to a neighbouring lane
of the edge that

- leads on along its route as far as its own lane (``reach_table``; any lane on its last
  edge),
- gives it at least :data:`PASS_GAIN` m more room ahead than its own lane, and
- has safe gaps: to the new leader the vehicle can brake for it comfortably, and the new
  follower can brake for the vehicle comfortably within one step of reaction.

At most one vehicle enters a lane per step (so two never take the same gap); the gaps are
judged against the positions at the start of the step.
"""
from __future__ import annotations

import numpy as np
from numba import njit

#: m: a standing leader farther ahead than this is not passed (about the distance a vehicle
#: at 50 km/h covers while reacting and braking comfortably)
PASS_LOOK = 50.0
#: m of room ahead that the neighbouring lane must offer over the own lane
PASS_GAIN = 10.0
_REACH_TIE = 1.0  # m, as choose_lane's


@njit(cache=True)
def _brake_gap(v_follow, v_lead, decel):
    """Distance the follower needs beyond its minimum gap to brake to the leader's speed."""
    if v_follow <= v_lead:
        return 0.0
    return (v_follow * v_follow - v_lead * v_lead) / (2.0 * decel)


@njit(cache=True)
def pass_standing(s_act, lane, pos, speed, length, min_gap, decel, route_base, route_len, k, lane_internal,
                  lane_edge, lane_length, lane_passenger, lane_slot, edge_lane_ptr, edge_lanes, slot_ptr, reach_tab,
                  waiting_speed, dt):
    """New lanes for the vehicles that pass a standing leader in this step.

    ``s_act``: the active vehicles sorted by (lane, position). Returns (vehicles, lanes)."""
    n = s_act.shape[0]
    n_lanes = lane_length.shape[0]
    first = np.full(n_lanes, -1, np.int64)  # per lane, its first index in s_act
    count = np.zeros(n_lanes, np.int64)
    for i in range(n):
        ln = lane[s_act[i]]
        if first[ln] < 0:
            first[ln] = i
        count[ln] += 1
    taken = np.zeros(n_lanes, np.bool_)
    out_v = np.empty(n, np.int64)
    out_l = np.empty(n, np.int64)
    m = 0
    for i in range(n - 1):
        v = s_act[i]
        ln = lane[v]
        if lane_internal[ln] or lane[s_act[i + 1]] != ln:
            continue
        lead = s_act[i + 1]
        gap = pos[lead] - length[lead] - pos[v]
        if speed[lead] >= waiting_speed or gap > PASS_LOOK:
            continue
        e = lane_edge[ln]
        p = route_base[v] + k[v]
        last = k[v] + 1 >= route_len[v]
        own_reach = np.inf if last else reach_tab[slot_ptr[p] + lane_slot[ln]]
        best, best_room = -1, gap + PASS_GAIN
        for step in (-1, 1):
            s2 = lane_slot[ln] + step
            if s2 < 0 or s2 >= edge_lane_ptr[e + 1] - edge_lane_ptr[e]:
                continue
            l2 = edge_lanes[edge_lane_ptr[e] + s2]
            if taken[l2] or not lane_passenger[l2] or pos[v] > lane_length[l2]:
                continue
            reach = np.inf if last else reach_tab[slot_ptr[p] + s2]
            if reach <= 0.0 or reach < own_reach - _REACH_TIE:
                continue
            # the vehicles around it on the other lane (ahead: the first with a larger position)
            room = np.inf
            ok = True
            lo = max(first[l2], 0)
            for j in range(lo, lo + count[l2]):
                o = s_act[j]
                if pos[o] > pos[v]:
                    room = pos[o] - length[o] - pos[v]
                    if room < min_gap[v] + _brake_gap(speed[v], speed[o], decel[v]):
                        ok = False
                    break
                # a follower (the last one at or behind its position is the nearest)
                back = pos[v] - length[v] - pos[o]
                if back < min_gap[o] + _brake_gap(speed[o], speed[v], decel[o]) + speed[o] * dt:
                    ok = False
                else:
                    ok = True
            if ok and room >= best_room:
                best, best_room = l2, room
        if best >= 0:
            taken[best] = True
            out_v[m] = v
            out_l[m] = best
            m += 1
    return out_v[:m], out_l[:m]
