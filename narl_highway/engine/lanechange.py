"""Passing a standing leader on an edge (``EngineConfig.lane_change="pass_standing"``, the
default since engine revision 11; ``"none"`` keeps every vehicle, along an edge, on the
lane it chose on entering it, :func:`.kernels.choose_lane`).

SUMO's vehicles also change lanes on the edge for speed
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
  follower can brake for the vehicle comfortably within one step of reaction; so can
  every vehicle about to enter that lane from upstream (inside the junction before it, or
  the front vehicle of a lane leading into it), counted from its distance to the lane's
  start (SUMO looks for followers on the lanes before, too).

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
#: m: vehicles farther upstream than this from a lane's start are not counted as about to
#: enter it (at 25 m/s a vehicle brakes comfortably to a stop in 70 m, and reacts in 25)
INCOMING_LOOK = 150.0


@njit(cache=True)
def _brake_gap(v_follow, v_lead, decel):
    """Distance the follower needs beyond its minimum gap to brake to the leader's speed."""
    if v_follow <= v_lead:
        return 0.0
    return (v_follow * v_follow - v_lead * v_lead) / (2.0 * decel)


@njit(cache=True)
def pass_standing(s_act, lane, pos, speed, length, min_gap, decel, route_base, route_len, k, lane_internal,
                  lane_edge, lane_length, lane_passenger, lane_slot, edge_lane_ptr, edge_lanes, slot_ptr, reach_tab,
                  inc_ptr, inc_veh, inc_dist, waiting_speed, dt):
    """New lanes for the vehicles that pass a standing leader in this step.

    ``s_act``: the active vehicles sorted by (lane, position). ``inc_ptr``/``inc_veh``/
    ``inc_dist``: per lane (CSR), the vehicles about to enter it from upstream and the
    distance from each one's front to the lane's start (:func:`incoming_vehicles`).
    Returns (vehicles, lanes)."""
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
            for j in range(inc_ptr[l2], inc_ptr[l2 + 1]):
                o = inc_veh[j]
                back = pos[v] - length[v] + inc_dist[j]
                if back < min_gap[o] + _brake_gap(speed[o], speed[v], decel[o]) + speed[o] * dt:
                    ok = False
            if ok and room >= best_room:
                best, best_room = l2, room
        if best >= 0:
            taken[best] = True
            out_v[m] = v
            out_l[m] = best
            m += 1
    return out_v[:m], out_l[:m]


@njit(cache=True)
def incoming_vehicles(s_act, lane, pos, exit_target, route_base, route_len, k, route_edges, lane_internal,
                      lane_length, lane_link, lane_link_offset, link_length, conn_key, conn_to_lane, n_edges):
    """Per lane (CSR: ``ptr``, vehicles, distances), the vehicles about to enter it from
    upstream, with the distance from each one's front to the lane's start: each vehicle
    inside a junction, for the lane it leaves onto (``exit_target``, chosen on entering),
    and the front vehicle of each normal lane, for every lane its connections to the next
    edge of its route lead to (to the end of its own lane: the junction's length is a
    margin). Only those within :data:`INCOMING_LOOK` m. ``s_act`` sorted by (lane,
    position)."""
    n = s_act.shape[0]
    n_lanes = lane_length.shape[0]
    cap = 0
    for i in range(n):  # at most one entry per vehicle inside, a connection fan per front
        cap += 1 if lane_internal[lane[s_act[i]]] else 4
    tgt = np.empty(cap, np.int64)
    veh = np.empty(cap, np.int64)
    dist = np.empty(cap)
    m = 0
    for i in range(n):
        v = s_act[i]
        ln = lane[v]
        if lane_internal[ln]:
            t = exit_target[v]
            d = link_length[lane_link[ln]] - (lane_link_offset[ln] + pos[v])
            if t >= 0 and t != ln and d < INCOMING_LOOK:
                tgt[m], veh[m], dist[m] = t, v, max(d, 0.0)
                m += 1
            continue
        if i + 1 < n and lane[s_act[i + 1]] == ln:
            continue  # not the front vehicle of its lane
        d = lane_length[ln] - pos[v]
        if k[v] + 1 >= route_len[v] or d >= INCOMING_LOOK:
            continue
        key = ln * n_edges + route_edges[route_base[v] + k[v] + 1]
        lo = np.searchsorted(conn_key, key)
        c = lo
        while c < conn_key.shape[0] and conn_key[c] == key and c - lo < 4:
            tgt[m], veh[m], dist[m] = conn_to_lane[c], v, max(d, 0.0)
            m += 1
            c += 1
    return group_by(tgt[:m], veh[:m], dist[:m], n_lanes)


@njit(cache=True)
def group_by(key, veh, dist, n_keys):
    """(vehicle, distance) pairs grouped by ``key`` in [0, ``n_keys``) as CSR: (ptr, vehicle,
    distance), in their order within each key."""
    ptr = np.zeros(n_keys + 1, np.int64)
    for j in range(key.shape[0]):
        ptr[key[j] + 1] += 1
    for g in range(n_keys):
        ptr[g + 1] += ptr[g]
    fill = ptr[:-1].copy()
    out_v = np.empty(key.shape[0], np.int64)
    out_d = np.empty(key.shape[0])
    for j in range(key.shape[0]):
        q = fill[key[j]]
        out_v[q], out_d[q] = veh[j], dist[j]
        fill[key[j]] += 1
    return ptr, out_v, out_d
