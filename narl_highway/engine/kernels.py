"""Compiled (numba) kernels for the parts of a step that walk a short, data-dependent
chain per vehicle: the look-ahead across lane ends. Written as scalar loops because
that is what they are; numba compiles them, so no Python loop runs per vehicle.
Measured on Colorado: the vectorized numpy look-ahead (8 masked array passes) cost
more than the rest of the step; this kernel removes most of it.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _find_connection(conn_key, key):
    p = np.searchsorted(conn_key, key)
    if p < conn_key.shape[0] and conn_key[p] == key:
        return p
    return -1


@njit(cache=True)
def lookahead(fv, lane0, pos0, k0, horizon, route_base, route_len, route_edges, lane_internal, lane_next,
              lane_length, lane_passenger, edge_lane_ptr, edge_lanes, conn_key, conn_link, n_edges, link_first_lane,
              lane_rear, lane_rear_speed, rear_space, max_depth):
    """For lane-front vehicles ``fv``: the gap to the first vehicle ahead on the lanes of
    their route (inf if none within ``horizon``), its speed, the junction link they take
    at the end of their current lane (-1 when on an internal lane or at route end), and
    the lane they will take after that link (-1 if not reached).

    Leaving a junction, the walk continues on the lane :func:`choose_lane` will pick
    (the lane choice happens there), so a vehicle sees the queue it will join.
    """
    n = fv.shape[0]
    gap = np.full(n, np.inf)
    lead_v = np.zeros(n)
    first_link = np.full(n, -1, np.int32)
    exit_lane = np.full(n, -1, np.int32)
    for i in range(n):
        v = fv[i]
        cur = lane0[i]
        k = k0[i]
        dist = lane_length[cur] - pos0[i]
        for depth in range(max_depth):
            if lane_internal[cur]:
                nl = lane_next[cur]
                if nl >= 0 and not lane_internal[nl]:
                    k += 1
                    chosen, _ = choose_lane(v, k, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes,
                                            lane_passenger, conn_key, n_edges, rear_space)
                    if chosen >= 0:
                        nl = chosen
                    if exit_lane[i] < 0 and first_link[i] >= 0:
                        exit_lane[i] = nl
            else:
                if k + 1 >= route_len[v]:
                    break
                c = _find_connection(conn_key, np.int64(cur) * n_edges + route_edges[route_base[v] + k + 1])
                if c < 0:
                    break
                link = conn_link[c]
                if depth == 0:
                    first_link[i] = link
                nl = link_first_lane[link]
            if nl < 0:
                break
            if lane_rear[nl] < np.inf:
                gap[i] = dist + lane_rear[nl]
                lead_v[i] = lane_rear_speed[nl]
                break
            dist += lane_length[nl]
            cur = nl
            if dist >= horizon[i]:
                break
    return gap, lead_v, first_link, exit_lane


@njit(cache=True)
def choose_lane(v, k, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes, lane_passenger, conn_key,
                n_edges, rear):
    """Lane of route edge ``k`` for vehicle ``v``: among the passenger lanes connecting to
    its next edge, the one with the most free space at its start (first on ties)."""
    edge = route_edges[route_base[v] + k]
    nxt = route_edges[route_base[v] + k + 1] if k + 1 < route_len[v] else -1
    best, best_space = -1, -np.inf
    for r in range(edge_lane_ptr[edge], edge_lane_ptr[edge + 1]):
        ln = edge_lanes[r]
        if not lane_passenger[ln]:
            continue
        if nxt >= 0 and _find_connection(conn_key, np.int64(ln) * n_edges + nxt) < 0:
            continue
        if rear[ln] > best_space:
            best, best_space = ln, rear[ln]
    return best, best_space


@njit(cache=True)
def lane_rear_space(act, lane, pos, length, lane_length):
    rear = lane_length.copy()
    for i in range(act.shape[0]):
        v = act[i]
        r = pos[v] - length[v]
        if r < rear[lane[v]]:
            rear[lane[v]] = r
    return rear


@njit(cache=True)
def insert_vehicles(cand, time_now, depart_speed, state, lane, pos, speed, k, insert_time, length, min_gap,
                    speed_factor, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes, lane_passenger,
                    lane_speed, conn_key, n_edges, rear):
    """Insert due departures (``cand``, in departure order) FIFO per origin edge: a vehicle
    that finds no room blocks the ones behind it on the same edge this step."""
    blocked = np.zeros(edge_lane_ptr.shape[0] - 1, np.bool_)
    inserted = 0
    for i in range(cand.shape[0]):
        v = cand[i]
        edge = route_edges[route_base[v]]
        if blocked[edge]:
            continue
        ln, space = choose_lane(v, 0, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes, lane_passenger,
                                conn_key, n_edges, rear)
        if ln < 0 or space < length[v] + min_gap[v]:
            blocked[edge] = True
            continue
        state[v] = 1
        lane[v] = ln
        pos[v] = length[v]
        speed[v] = min(depart_speed, lane_speed[ln] * speed_factor[v])
        k[v] = 0
        insert_time[v] = time_now
        rear[ln] = 0.0
        inserted += 1
    return inserted


@njit(cache=True)
def transitions(act, t_end, state, lane, pos, k, arrive_time, length, route_base, route_len, route_edges,
                lane_internal, lane_next, lane_length, lane_passenger, edge_lane_ptr, edge_lanes, conn_key, conn_link,
                n_edges, link_first_lane, rear):
    """Carry vehicles past lane ends: into junction links (returned as entry events),
    along internal lanes, onto the next edge (choosing its lane), or off the network."""
    n_entries = 0
    # a vehicle can cross more than one junction in a step only over very short edges
    entry_vehicle = np.empty(4 * act.shape[0] + 4, np.int64)
    entry_link = np.empty(4 * act.shape[0] + 4, np.int64)
    for i in range(act.shape[0]):
        v = act[i]
        for _ in range(16):
            ln = lane[v]
            excess = pos[v] - lane_length[ln]
            if excess <= 0.0:
                break
            if lane_internal[ln]:
                nl = lane_next[ln]
                if lane_internal[nl]:
                    lane[v] = nl
                    pos[v] = excess
                else:
                    k[v] += 1
                    new_lane, _ = choose_lane(v, k[v], route_base, route_len, route_edges, edge_lane_ptr, edge_lanes,
                                              lane_passenger, conn_key, n_edges, rear)
                    if new_lane < 0:
                        new_lane = nl
                    lane[v] = new_lane
                    # the look-ahead saw this lane's queue; never overlap the vehicle ahead
                    pos[v] = max(0.0, min(excess, rear[new_lane]))
                    if pos[v] - length[v] < rear[new_lane]:
                        rear[new_lane] = pos[v] - length[v]
            else:
                if k[v] + 1 >= route_len[v]:
                    state[v] = 2
                    arrive_time[v] = t_end
                    lane[v] = -1
                    break
                c = _find_connection(conn_key, np.int64(ln) * n_edges + route_edges[route_base[v] + k[v] + 1])
                link = conn_link[c]  # our lane choice guarantees a connection
                lane[v] = link_first_lane[link]
                pos[v] = excess
                entry_vehicle[n_entries] = v
                entry_link[n_entries] = link
                n_entries += 1
    return entry_vehicle[:n_entries], entry_link[:n_entries]
