"""Compiled (numba) kernels for the parts of a step that walk a short, data-dependent
chain per vehicle: the look-ahead across lane ends. Written as scalar loops because
that is what they are; numba compiles them, so no Python loop runs per vehicle.
Measured on Colorado: the vectorized numpy look-ahead (8 masked array passes) cost
more than the rest of the step; this kernel removes most of it.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from ..network.lanegraph import SIG_GREEN_MAJOR, SIG_RED, SIG_YELLOW
from ..semantics import GO, STOP
from .idm import idm_scalar
from .lanechange import group_by

#: junction links recorded per vehicle along its way (within the look-ahead horizon):
#: each is decided at its line now (over short lanes and small junctions, the third line
#: ahead can be within braking distance at arterial speeds) and announces the vehicle's
#: arrival to right of way there
APPROACH_LINKS = 4


@njit(cache=True)
def _find_connection(conn_key, key):
    """Row of the first connection with ``key`` (lane * edges + next edge); -1 if none.
    A lane that forks into two lanes of the next edge has adjacent rows with that key."""
    p = np.searchsorted(conn_key, key)
    if p < conn_key.shape[0] and conn_key[p] == key:
        return p
    return -1


#: s added to the arrival of an approaching foe that can still stop before its line, for
#: a fully impatient vehicle (SUMO's ``arrivalTimeBraking`` for such a foe: "arbitrarily
#: large", kept at 30 s so that a fractional impatience moves the arrival in proportion)
IMPATIENCE_BRAKING_DELAY = 30.0


@njit(cache=True)
def lookahead(fv, lane0, pos0, k0, horizon, route_base, route_len, route_edges, lane_internal, lane_next,
              lane_length, lane_passenger, edge_lane_ptr, edge_lanes, conn_key, conn_to_lane, conn_link, n_edges,
              link_first_lane, link_to_lane, link_length, lane_rear, lane_rear_speed, rear_space, max_depth,
              strategic_lookahead, exit_target, slot_ptr, reach_tab, lane_speed, speed_factor, decel, dt, limit_ahead):
    """For lane-front vehicles ``fv``: the gap to the first vehicle ahead on the lanes of
    their route (inf if none within ``horizon``), its speed, the junction link they take
    at the end of their current lane (-1 when on an internal lane or at route end), and
    the lane they will take after that link (-1 if not reached), and the first ``APPROACH_LINKS`` links
    on their way with the distance to each (for the approach times of right of way).

    The lane a vehicle will leave a junction onto is chosen as its walk enters the link
    (:func:`choose_lane`; for a vehicle inside, the lane chosen on entering it:
    ``exit_target``), and the walk goes on there, so a vehicle sees the queue it will
    join. ``exits`` and ``exit_dists``: those lanes, for the links on its way up to the
    first vehicle ahead (up to ``APPROACH_LINKS``; the link that vehicle is on included),
    with the distance to each lane's start (for the merge leaders of
    :func:`merge_leaders`).
    """
    n = fv.shape[0]
    gap = np.full(n, np.inf)
    lead_v = np.zeros(n)
    first_link = np.full(n, -1, np.int32)
    exit_lane = np.full(n, -1, np.int32)
    exits = np.full((n, APPROACH_LINKS), -1, np.int32)
    exit_dists = np.full((n, APPROACH_LINKS), np.inf)
    # junction links met along the way, with the distance to their entry: what this
    # vehicle is approaching (right of way must see vehicles upstream of a short lane,
    # not only those on the lane that feeds the link)
    app_link = np.full((n, APPROACH_LINKS), -1, np.int32)
    app_dist = np.full((n, APPROACH_LINKS), np.inf)
    v_cap = np.full(n, np.inf)
    for i in range(n):
        v = fv[i]
        cur = lane0[i]
        k = k0[i]
        dist = lane_length[cur] - pos0[i]
        n_app = 0
        n_exit = 0
        leaving = exit_target[v] if lane_internal[cur] else -1  # the exit lane of the link it is in
        for depth in range(max_depth):
            if lane_internal[cur]:
                nl = lane_next[cur]
                if nl >= 0 and not lane_internal[nl]:
                    k += 1
                    if leaving >= 0:
                        nl = leaving
            else:
                if k + 1 >= route_len[v]:
                    break
                c = route_connection(cur, v, k, route_base, route_len, route_edges, lane_length, conn_key,
                                     conn_to_lane, n_edges, strategic_lookahead)
                if c < 0:
                    break
                link = conn_link[c]
                if depth == 0:
                    first_link[i] = link
                if n_app < APPROACH_LINKS:
                    app_link[i, n_app] = link
                    app_dist[i, n_app] = dist
                    n_app += 1
                leaving, _ = choose_lane(v, k + 1, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes,
                                         lane_passenger, rear_space, slot_ptr, reach_tab, link_to_lane[link])
                if depth == 0:
                    exit_lane[i] = leaving
                if leaving >= 0 and n_exit < APPROACH_LINKS:
                    exits[i, n_exit] = leaving
                    exit_dists[i, n_exit] = dist + link_length[link]
                    n_exit += 1
                nl = link_first_lane[link]
            if nl < 0:
                break
            if limit_ahead:
                # Euler-safe: after moving vc * dt it can still brake to the limit by the
                # lane's start (or it reaches the lane in this step at no more than the limit)
                lim = lane_speed[nl] * speed_factor[v]
                b = decel[v]
                vc = max(lim, -b * dt + np.sqrt(b * b * dt * dt + lim * lim + 2.0 * b * max(dist, 0.0)))
                if vc < v_cap[i]:
                    v_cap[i] = vc
            if lane_rear[nl] < np.inf:
                gap[i] = dist + lane_rear[nl]
                lead_v[i] = lane_rear_speed[nl]
                break
            dist += lane_length[nl]
            cur = nl
            if dist >= horizon[i]:
                break
    return gap, lead_v, first_link, exit_lane, exits, exit_dists, app_link, app_dist, v_cap


#: :func:`_reach` scores a continuation as edges reached x this + metres (metres < this)
_PER_EDGE = 1e6
#: continuations that differ by less than this (m, same number of edges) count as equal
_REACH_TIE = 1.0


@njit(cache=True)
def _walk(ln, v, k, depth, dist, route_base, route_len, route_edges, lane_length, conn_key, conn_to_lane, n_edges,
          budget):
    """Follow vehicle ``v``'s route from lane ``ln`` of its route edge ``k`` without a lane
    change, ``depth`` edges and ``dist`` m past where the count started. Returns the
    score of :func:`_reach`, or, where the lane forks into two lanes of the next route
    edge, -1 with the lane, route index, depth and distance there, for :func:`_reach`
    to search the branches from."""
    while True:
        if k + 1 >= route_len[v]:
            return np.inf, ln, k, depth, dist
        key = ln * n_edges + route_edges[route_base[v] + k + 1]
        p = _find_connection(conn_key, key)
        if p < 0:
            return depth * _PER_EDGE + dist, ln, k, depth, dist
        if p + 1 < conn_key.shape[0] and conn_key[p + 1] == key:
            return -1.0, ln, k, depth, dist
        ln = conn_to_lane[p]
        dist += lane_length[ln]
        depth += 1
        k += 1
        if dist >= budget:
            return np.inf, ln, k, depth, dist


#: branches followed at once past a fork by :func:`_reach` (a lane rarely has more than
#: two connections to the same edge, and the search stops at the look-ahead distance)
_REACH_STACK = 32


@njit(cache=True)
def _reach(ln, v, k, depth, dist, route_base, route_len, route_edges, lane_length, conn_key, conn_to_lane, n_edges,
           budget):
    """How far vehicle ``v``, on lane ``ln`` of its route edge ``k`` (``depth`` edges and
    ``dist`` m past where the count started), can go on along its route without changing
    lanes, following the lane's connections (all branches, where a lane forks into two
    lanes of the next edge) to each next route edge. Scored first by the route edges
    reached, then by metres (:data:`_PER_EDGE`), so a lane that gets through one more
    junction wins even over a 0.2 m edge; ``inf`` once ``budget`` m are reached or the
    route ends. SUMO's best-lanes continuation length, capped (internal lanes are left
    out of the sum: they are a few metres).

    The walk is a plain loop up to the first fork (most lanes never meet one within the
    look-ahead); from a fork on, a depth-first search over the branches."""
    score, ln, k, depth, dist = _walk(ln, v, k, depth, dist, route_base, route_len, route_edges, lane_length,
                                      conn_key, conn_to_lane, n_edges, budget)
    if score >= 0.0:
        return score
    stack_lane = np.empty(_REACH_STACK, np.int64)
    stack_k = np.empty(_REACH_STACK, np.int64)
    stack_n = np.empty(_REACH_STACK, np.int64)
    stack_d = np.empty(_REACH_STACK)
    stack_lane[0], stack_k[0], stack_n[0], stack_d[0] = ln, k, depth, dist
    top, best = 1, depth * _PER_EDGE + dist
    while top > 0:
        top -= 1
        cur, kk, n, d = stack_lane[top], stack_k[top], stack_n[top], stack_d[top]
        if kk + 1 >= route_len[v]:
            return np.inf
        key = cur * n_edges + route_edges[route_base[v] + kk + 1]
        p = _find_connection(conn_key, key)
        while 0 <= p < conn_key.shape[0] and conn_key[p] == key:
            nd = d + lane_length[conn_to_lane[p]]
            if nd >= budget:
                return np.inf
            best = max(best, (n + 1) * _PER_EDGE + nd)
            if top < _REACH_STACK:
                stack_lane[top], stack_k[top], stack_n[top], stack_d[top] = conn_to_lane[p], kk + 1, n + 1, nd
                top += 1
            p += 1
    return best


@njit(cache=True)
def route_connection(ln, v, k, route_base, route_len, route_edges, lane_length, conn_key, conn_to_lane, n_edges,
                     budget):
    """The connection vehicle ``v`` takes from lane ``ln`` (of route edge ``k``) to its
    next edge: of several to that edge, the one that leads on farthest along its route
    (first on ties); -1 if the lane does not connect to the next edge."""
    key = np.int64(ln) * n_edges + route_edges[route_base[v] + k + 1]
    p = _find_connection(conn_key, key)
    if p < 0:
        return -1
    if p + 1 >= conn_key.shape[0] or conn_key[p + 1] != key:
        return p  # the usual case: one connection
    best, best_reach = p, -1.0
    while p < conn_key.shape[0] and conn_key[p] == key:
        to = conn_to_lane[p]
        reach = np.inf if lane_length[to] >= budget else _reach(
            to, v, k + 1, 1, lane_length[to], route_base, route_len, route_edges, lane_length, conn_key,
            conn_to_lane, n_edges, budget)
        if reach > best_reach + _REACH_TIE:
            best, best_reach = p, reach
        p += 1
    return best


#: m of free space another lane must offer over the one a junction link leads to for a
#: vehicle leaving the junction to take it instead (:func:`choose_lane`)
KEEP_LANE_SPACE = 10.0


@njit(cache=True)
def choose_lane(v, k, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes, lane_passenger, rear,
                slot_ptr, reach_tab, preferred=-1):
    """Lane of route edge ``k`` for vehicle ``v``: among the passenger lanes connecting to
    its next edge, those that lead on farthest along its route without a lane change
    (:func:`_reach`, counted up to ``strategic_lookahead`` m past the edge's end), and
    of those the one with the most free space at its start (first on ties).

    This is SUMO's strategic lane choice (best lanes), which matters before chains of
    short edges: a turn lane reached over a few metres, or over a ramp's short edges, is
    only reachable from some lanes; without it, turning vehicles would queue on every
    lane and block the through traffic behind them. A lane that leads on for the whole
    look-ahead counts as good as any: SUMO's vehicles take it and change lanes later.

    ``preferred``: leaving a junction, the lane its link leads to. It wins among equally
    good lanes unless another has at least :data:`KEEP_LANE_SPACE` m more free space: as
    in SUMO, a vehicle keeps the lane its link gives it unless changing gains room, so
    parallel streams through a junction stay parallel instead of all choosing one lane
    (and merging there).

    ``slot_ptr``, ``reach_tab``: :func:`reach_table`, each lane's :func:`_reach` along each
    route, made once (it depends on the route and the network only, not on the traffic)."""
    p = route_base[v] + k
    edge = route_edges[p]
    last = k + 1 >= route_len[v]
    best, best_score, best_reach = -1, -np.inf, -1.0
    for r in range(edge_lane_ptr[edge], edge_lane_ptr[edge + 1]):
        ln = edge_lanes[r]
        if not lane_passenger[ln]:
            continue
        reach = np.inf
        if not last:
            reach = reach_tab[slot_ptr[p] + r - edge_lane_ptr[edge]]
            if reach <= 0.0:
                continue  # no connection to the next edge
        score = rear[ln] + (KEEP_LANE_SPACE if ln == preferred else 0.0)
        if reach > best_reach + _REACH_TIE or (reach >= best_reach - _REACH_TIE and score > best_score):
            best, best_score, best_reach = ln, score, reach
    return best, (rear[best] if best >= 0 else -np.inf)


@njit(cache=True)
def _reach_table(route_ptr, route_edges, edge_lane_ptr, edge_lanes, lane_passenger, lane_length, conn_key,
                 conn_to_lane, n_edges, budget):
    n_pos = route_edges.shape[0]
    slot_ptr = np.zeros(n_pos + 1, np.int64)
    for p in range(n_pos):
        e = route_edges[p]
        slot_ptr[p + 1] = slot_ptr[p] + edge_lane_ptr[e + 1] - edge_lane_ptr[e]
    reach_tab = np.full(slot_ptr[n_pos], np.inf)
    base = route_ptr[:-1].copy()
    length = route_ptr[1:] - route_ptr[:-1]
    for q in range(base.shape[0]):
        for j in range(length[q] - 1):  # on a route's last edge every lane is as good (not looked up)
            p = base[q] + j
            e = route_edges[p]
            for r in range(edge_lane_ptr[e], edge_lane_ptr[e + 1]):
                ln = edge_lanes[r]
                if lane_passenger[ln]:
                    reach_tab[slot_ptr[p] + r - edge_lane_ptr[e]] = _reach(
                        ln, q, j, 0, 0.0, base, length, route_edges, lane_length, conn_key, conn_to_lane, n_edges,
                        budget)
    return slot_ptr, reach_tab


def reach_table(route_ptr, route_edges, graph, strategic_lookahead):
    """Per route position (an index into the compiled routes' ``edges``) and lane of that
    edge, how far the lane leads on along the route (:func:`_reach`, up to
    ``strategic_lookahead`` m): ``(slot_ptr, reach_tab)``, the lanes of position ``p`` at
    ``reach_tab[slot_ptr[p]:slot_ptr[p + 1]]`` in the edge's lane order. :func:`choose_lane`
    reads it instead of walking the route again for every lane at every junction of every
    look-ahead in every step: the walk's result depends on the route and the network only."""
    return _reach_table(np.asarray(route_ptr, np.int64), route_edges, graph.edge_lane_ptr, graph.edge_lanes,
                        graph.lane_passenger, graph.lane_length, graph.conn_key, graph.conn_to_lane, graph.n_edges,
                        float(strategic_lookahead))


@njit(cache=True)
def merge_leaders(order, target, vpos, excluded, veh, length, speed, lane_rear, lane_rear_speed, stop_line_margin):
    """Leaders of vehicles about to enter a lane from a junction, by that lane (their
    ``target``): SUMO's junction leaders on a merge. Vehicles inside a junction and the
    lane-front vehicles whose look-ahead reaches the lane will enter it in order of
    ``vpos`` (m: the front's position relative to the target lane's start, < 0), whatever
    internal lane they are on: two links that end on one lane merge there (and so do
    parallel links whose vehicles chose the same lane at the junction's exit).

    ``order`` sorts the vehicles by (target, vpos, slot). Each follows the nearest vehicle
    ahead of it in that order that is not ``excluded`` (held before a line or wait point:
    it will not enter first), or, with none, the target lane's rearmost vehicle. A
    leader alongside (its rear not yet ahead of the follower's front) is not followed at
    a negative gap: the follower must be able to stop short of the lane's start until it
    is ahead (as SUMO stops a vehicle at the crossing point of a foe leader it cannot
    follow yet). Returns per vehicle the gap, the leader's speed (inf and 0 without a
    leader), and the distance it may not move past in this step (``hard``): a leader on
    another lane is only passed through at the lane's start, so until then the follower
    brakes for it by IDM (within its deceleration limits) rather than being cut to the
    gap at once."""
    n = order.shape[0]
    gap = np.full(n, np.inf)
    hard = np.full(n, np.inf)
    lead_v = np.zeros(n)
    nxt = -1  # the nearest vehicle ahead that is not excluded, on the same target
    for q in range(n - 1, -1, -1):
        i = order[q]
        t = target[i]
        if q == n - 1 or target[order[q + 1]] != t:
            nxt = -1
        if nxt >= 0:
            g = vpos[nxt] - length[veh[nxt]] - vpos[i]
            to_lane = max(-vpos[i] - stop_line_margin, 0.0)
            if g >= 0.0:
                gap[i] = g
                lead_v[i] = speed[veh[nxt]]
                hard[i] = max(g, to_lane)
            else:
                gap[i] = to_lane
                hard[i] = to_lane
        elif lane_rear[t] < np.inf:
            gap[i] = lane_rear[t] - vpos[i]
            lead_v[i] = lane_rear_speed[t]
            hard[i] = gap[i]
        if not excluded[i]:
            nxt = i
    return gap, lead_v, hard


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
                    lane_speed, rear, slot_ptr, reach_tab, incoming_spare):
    """Insert due departures (``cand``, in departure order) FIFO per origin edge: a vehicle
    that finds no room blocks the ones behind it on the same edge this step. Room is the
    free length at the lane's start and, behind it, ``incoming_spare``: a vehicle about to
    enter the lane from a junction must be able to stop (at its comfortable deceleration)
    at least a minimum gap short of the new vehicle's rear, which stands at the lane's start."""
    blocked = np.zeros(edge_lane_ptr.shape[0] - 1, np.bool_)
    inserted = 0
    for i in range(cand.shape[0]):
        v = cand[i]
        edge = route_edges[route_base[v]]
        if blocked[edge]:
            continue
        ln, space = choose_lane(v, 0, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes, lane_passenger,
                                rear, slot_ptr, reach_tab)
        if ln < 0 or space < length[v] + min_gap[v] or incoming_spare[ln] < min_gap[v]:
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
def transitions(act, t_end, state, lane, pos, speed, k, arrive_time, length, route_base, route_len, route_edges,
                lane_internal, lane_next, lane_length, lane_passenger, lane_edge, edge_lane_ptr, edge_lanes, conn_key,
                conn_to_lane, conn_link, n_edges, link_first_lane, link_length, link_to_lane, rear, exit_room,
                strategic_lookahead, exit_target, dt, slot_ptr, reach_tab):
    """Carry vehicles past lane ends: into junction links (returned as entry events),
    along internal lanes, onto the next edge, or off the network.

    A vehicle leaves a junction onto its ``exit_target`` (the lane chosen when it entered
    the link, that its merge leaders were judged on: :func:`merge_leaders`), or, without
    one, the lane :func:`choose_lane` picks now. ``rear`` (per lane, the free length at its
    start after this step's movement) is what the lane held before anyone entered it in
    this step: a vehicle that would enter past it does not fit. It is then placed at that
    rear (its speed cut by the distance lost), or, where no room is left at all, held at
    the end of its internal lane, stopped: a merge-overlap event, returned, which the
    junction leaders make never happen (the metrics count them); vehicles that entered one
    lane in the same step are settled the same way, front first. ``exit_room``: per lane,
    its free length counting the vehicles inside junctions that will enter it (negative
    where one will)."""
    n_entries = 0
    n_merge = 0
    n_exits = 0
    # a vehicle can cross more than one junction in a step only over very short edges
    cap = 4 * act.shape[0] + 4
    entry_vehicle = np.empty(cap, np.int64)
    entry_link = np.empty(cap, np.int64)
    merge_vehicle = np.empty(cap, np.int64)
    exit_vehicle = np.empty(cap, np.int64)
    exit_from = np.empty(cap, np.int64)
    exit_to = np.empty(cap, np.int64)
    room = rear.copy()  # for lane choices now: updated as vehicles enter
    exit_room = exit_room.copy()  # for exit-lane choices on entering a junction: updated likewise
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
                    continue
                edge = route_edges[route_base[v] + k[v] + 1]
                new_lane = exit_target[v]
                if new_lane < 0 or lane_edge[new_lane] != edge:
                    new_lane, _ = choose_lane(v, k[v] + 1, route_base, route_len, route_edges, edge_lane_ptr,
                                              edge_lanes, lane_passenger, room, slot_ptr, reach_tab, nl)
                    if new_lane < 0:
                        new_lane = nl
                if new_lane != nl and excess > room[new_lane] + 1e-6 and room[nl] >= excess and lane_passenger[nl] and (
                        k[v] + 2 >= route_len[v]
                        or _find_connection(conn_key, nl * n_edges + route_edges[route_base[v] + k[v] + 2]) >= 0):
                    # a lane change at the junction's exit onto a lane that a vehicle entering
                    # it in this step took first: it keeps the lane its link leads to
                    new_lane = nl
                if rear[new_lane] < lane_length[new_lane] and excess > rear[new_lane] + 1e-6:
                    merge_vehicle[n_merge] = v
                    n_merge += 1
                    if rear[new_lane] < 0.0:  # no room at all: it stays inside, stopped
                        pos[v] = lane_length[ln]
                        speed[v] = 0.0
                        exit_target[v] = new_lane
                        break
                    speed[v] = max(0.0, speed[v] - (excess - rear[new_lane]) / dt)
                    excess = rear[new_lane]
                k[v] += 1
                lane[v] = new_lane
                pos[v] = excess
                exit_target[v] = -1
                exit_vehicle[n_exits] = v
                exit_from[n_exits] = ln
                exit_to[n_exits] = new_lane
                n_exits += 1
                if excess - length[v] < room[new_lane]:
                    room[new_lane] = excess - length[v]
            else:
                if k[v] + 1 >= route_len[v]:
                    state[v] = 2
                    arrive_time[v] = t_end
                    lane[v] = -1
                    break
                c = route_connection(ln, v, k[v], route_base, route_len, route_edges, lane_length, conn_key,
                                     conn_to_lane, n_edges, strategic_lookahead)
                link = conn_link[c]  # our lane choice guarantees a connection
                lane[v] = link_first_lane[link]
                pos[v] = excess
                # the exit lane: the look-ahead's choice (the one its merge leaders were
                # judged on in this step); without one, chosen now
                edge = route_edges[route_base[v] + k[v] + 1]
                t = exit_target[v]
                if t < 0 or lane_edge[t] != edge:
                    t, _ = choose_lane(v, k[v] + 1, route_base, route_len, route_edges, edge_lane_ptr, edge_lanes,
                                       lane_passenger, exit_room, slot_ptr, reach_tab, link_to_lane[link])
                if t < 0:
                    t = link_to_lane[link]
                exit_target[v] = t
                exit_room[t] = min(exit_room[t], excess - link_length[link] - length[v])
                entry_vehicle[n_entries] = v
                entry_link[n_entries] = link
                n_entries += 1
    # vehicles that entered one lane in this step, front first: each behind the one before
    # it (the lane's vehicles from before are ahead of them all: ``rear``)
    # ordered by (lane, -position), stable: two keys rather than lane * 1e7 - position,
    # whose rounding (and quicksort's tie order) would depend on how many lanes there are
    # (a batched engine's copies, engine/batch.py)
    stays = np.empty(n_exits, np.bool_)
    neg_pos = np.empty(n_exits)
    lane_key = np.empty(n_exits, np.int64)
    for j in range(n_exits):
        stays[j] = lane[exit_vehicle[j]] == exit_to[j]
        neg_pos[j] = -pos[exit_vehicle[j]]
        lane_key[j] = exit_to[j] if stays[j] else np.iinfo(np.int64).max
    by_pos = np.argsort(neg_pos, kind="mergesort")
    order = by_pos[np.argsort(lane_key[by_pos], kind="mergesort")]
    prev = -1
    free = 0.0
    for q in range(n_exits):
        j = order[q]
        if not stays[j]:
            break  # it went on past the lane it entered
        v, ln = exit_vehicle[j], exit_to[j]
        if ln != prev:
            prev, free = ln, rear[ln]
        if pos[v] > free + 1e-6:
            merge_vehicle[n_merge] = v
            n_merge += 1
            if free < 0.0:  # no room at all: back to the end of its internal lane, stopped
                lane[v] = exit_from[j]
                pos[v] = lane_length[exit_from[j]]
                k[v] -= 1
                exit_target[v] = ln
                speed[v] = 0.0
                continue
            speed[v] = max(0.0, speed[v] - (pos[v] - free) / dt)
            pos[v] = free
        free = pos[v] - length[v]
    return entry_vehicle[:n_entries], entry_link[:n_entries], merge_vehicle[:n_merge]


@njit(cache=True)
def link_members(act, lane, lane_internal, lane_link, n_links):
    """The vehicles inside each junction link, as CSR: ``members[ptr[k]:ptr[k + 1]]``."""
    count = np.zeros(n_links + 1, np.int64)
    for i in range(act.shape[0]):
        ln = lane[act[i]]
        if ln >= 0 and lane_internal[ln]:
            count[lane_link[ln] + 1] += 1
    ptr = np.cumsum(count)
    fill = ptr[:-1].copy()
    members = np.empty(ptr[-1], np.int64)
    for i in range(act.shape[0]):
        v = act[i]
        ln = lane[v]
        if ln >= 0 and lane_internal[ln]:
            members[fill[lane_link[ln]]] = v
            fill[lane_link[ln]] += 1
    return ptr, members


@njit(cache=True)
def _threat(o, cross, lane, pos, speed, length, lane_link_offset, lane_link, link_wait, entered_go, waiting_speed):
    """Is vehicle ``o`` (inside a link) short of clearing the point ``cross`` (m along its
    link) and a threat there: moving, or already over the point? A vehicle standing
    still before the point (a turn waiting inside the junction) yields; it is not one,
    nor is one still short of its wait point when the point lies beyond it (it yields
    there), unless it is an RV that entered on Go (it does not wait)."""
    front = lane_link_offset[lane[o]] + pos[o]
    if front - length[o] >= cross:
        return False
    w = link_wait[lane_link[lane[o]]]
    if cross >= w and front <= w + 0.1 and not entered_go[o]:
        return False
    return front >= cross - 0.5 or speed[o] >= waiting_speed


@njit(cache=True)
def _clear_time(o, cross, lane, pos, speed, length, lane_link_offset):
    """Seconds until vehicle ``o`` (inside a link) has cleared the point ``cross`` (m along
    its link) at its speed; inf when it stands."""
    if speed[o] <= 0.0:
        return np.inf
    return (cross - (lane_link_offset[lane[o]] + pos[o] - length[o])) / speed[o]


@njit(cache=True)
def _both_major(link_sig, a, b):
    """Do links ``a`` and ``b`` both have a major green now? Such foes do not hold each
    other (see :func:`junction_blocked`)."""
    return link_sig[a] == SIG_GREEN_MAJOR and link_sig[b] == SIG_GREEN_MAJOR


@njit(cache=True)
def tl_phases(time, tl_offset, tl_phase_ptr, phase_duration):
    """Current phase (row of phase_signal) of every traffic-light program."""
    n = tl_offset.shape[0]
    out = np.empty(n, np.int64)
    for t in range(n):
        start, end = tl_phase_ptr[t], tl_phase_ptr[t + 1]
        cycle = 0.0
        for p in range(start, end):
            cycle += phase_duration[p]
        tpos = (time - tl_offset[t]) % cycle
        acc = 0.0
        out[t] = start
        for p in range(start, end):
            if tpos >= acc and tpos < acc + phase_duration[p]:
                out[t] = p
                break
            acc += phase_duration[p]
    return out


@njit(cache=True)
def _time_to_cover(dist, v, accel):
    """s to drive ``dist`` m from speed ``v`` at constant acceleration ``accel``."""
    return (-v + np.sqrt(v * v + 2.0 * accel * dist)) / accel


@njit(cache=True)
def _leave_time(i, x, lk, end, whole, d_link, exit_to, lane, pos, speed, accel, decel, length, min_gap, tau, delta,
                speed_factor, lane_speed, lane_link_offset, lane_rear, lane_rear_speed, mem_ptr, members, dt,
                link_first_lane, leave_via_limit):
    """s until vehicle ``x`` has left the first ``end`` m of link ``lk`` (its rear past
    them), as SUMO's ``MSLink::getLeaveTime``: the time to reach the link, accelerating,
    then the link part plus the vehicle's length at the mean of its arrival and leave
    speeds, where the leave speed is lowered to the speed it could follow the vehicle
    ahead with (``adaptLeaveSpeed``: IDM's next speed behind the nearest vehicle ahead on
    the link or, when it decides for the whole link, the rearmost one on its exit lane).
    So a vehicle that would leave behind a slow one needs a longer gap. With
    ``leave_via_limit`` the leave speed is capped by the link's own (internal lane's) speed
    limit, as SUMO's ``estimateLeaveSpeed`` (a turn is left at the turn's speed)."""
    v = speed[x]
    a = accel[x]
    to = exit_to[i]
    lim = lane_speed[to]
    if leave_via_limit and link_first_lane[lk] >= 0:
        lim = min(lim, lane_speed[link_first_lane[lk]])
    vmax = max(lim * speed_factor[x], 0.1)
    dl = max(d_link[i], 0.0)
    t_arr = _time_to_cover(dl, v, a) if dl > 0.0 else 0.0
    v_arr = min(np.sqrt(v * v + 2.0 * a * dl), max(vmax, v))
    v_lv = min(np.sqrt(v_arr * v_arr + 2.0 * a * max(end + min(d_link[i], 0.0), 0.0)), max(vmax, v_arr))
    # the nearest vehicle ahead, from this vehicle's front now (own position on the link: -d_link)
    gap = np.inf
    lead_v = 0.0
    if whole and lane_rear[to] < np.inf:
        gap = d_link[i] + end + lane_rear[to]
        lead_v = lane_rear_speed[to]
    for m in range(mem_ptr[lk], mem_ptr[lk + 1]):
        o = members[m]
        if o == x:
            continue
        rear = lane_link_offset[lane[o]] + pos[o] - length[o]
        g = rear + d_link[i]
        if g > -0.5 * length[o] and g < gap:  # ahead of this vehicle
            gap = g
            lead_v = speed[o]
    if gap < np.inf:
        # SUMO's IDM follow speed from that leave speed (adaptLeaveSpeed): one step of dt, as
        # the SUMO backend sets IDM's stepping to the step length (SUMO's default 0.25 s
        # would integrate it in four sub-steps)
        acc = idm_scalar(v_lv, vmax, gap, v_lv - lead_v, a, decel[x], tau[x], delta[x], min_gap[x])
        v_lv = min(v_lv, max(v_lv + max(acc, -decel[x] * 10.0) * dt, 0.0))
    return t_arr + (max(end + min(d_link[i], 0.0), 0.0) + length[x]) / max(0.5 * (v_arr + v_lv), 0.1), t_arr, v_lv


@njit(cache=True)
def _foe_braking(d, v, t_foe, t_ego, b, imp, dt):
    """SUMO's view of an approaching foe ``d`` m from its line at ``v`` m/s (arriving in
    ``t_foe`` s) by a yielding vehicle that arrives in ``t_ego`` s: (its arrival time when
    it brakes, its speed at the line then). With the yielding vehicle's impatience ``imp``
    > 0 the foe is taken to brake only at ``b * imp`` from then
    (``MSLink::computeFoeArrivalTimeBraking``: 30 s later, at 0 m/s, if it can stop that way;
    else a little later, hardly slower); with none, it arrives on time at its own braking
    arrival speed at ``b`` (0 if it can stop before the line)."""
    own = 0.0 if v * v <= 2.0 * b * d else np.sqrt(max(v * v - 2.0 * b * d, 0.0))
    if imp <= 0.0 or t_ego >= t_foe:
        return t_foe, own
    t_e = np.ceil(t_ego / dt - 1e-9) * dt  # the yielding vehicle's arrival, on a step
    if np.floor(t_e / dt + 1e-9) == np.floor(t_foe / dt + 1e-9) or t_e >= t_foe:
        return t_foe, own  # the foe enters in the same step
    m = b * imp
    v_avg = d / (t_foe + dt)
    if 0.5 * v_avg * v_avg / m <= d - v_avg * t_e:
        return t_foe + IMPATIENCE_BRAKING_DELAY, 0.0  # it can still brake to a stop at m
    dtt = t_foe - t_e
    dd = dtt * m
    aa = dtt * dd / 2.0
    root = 4.0 * (v_avg - dd) * (v_avg - dd) - 8.0 * m * aa
    x = (np.sqrt(max(root, 0.0)) * -0.5 - dd + v_avg) / m
    return t_foe + x, max(v_avg - (dtt + x) * m, 0.0)


@njit(cache=True)
def _moving_approaches(app_veh, app_link, app_dist, speed, horizon, n_links):
    """The vehicles faster than 1 m/s approaching each link within ``horizon`` m, as CSR by
    link: (ptr, vehicle, distance to the link)."""
    n, k = app_link.shape
    veh = np.empty(n * k, np.int64)
    to = np.empty(n * k, np.int64)
    dist = np.empty(n * k)
    m = 0
    for i in range(n):
        if speed[app_veh[i]] <= 1.0:
            continue
        for j in range(k):
            if app_link[i, j] >= 0 and app_dist[i, j] < horizon:
                veh[m] = app_veh[i]
                to[m] = app_link[i, j]
                dist[m] = app_dist[i, j]
                m += 1
    return group_by(to[:m], veh[:m], dist[:m], n_links)


#: the decisions :func:`junction_blocked` makes, one row each: vehicle, link, the distance
#: to the point it must halt at and to the link's start, the range of crossing points
#: judged, decided at a wait point (else at a line), the lane it will leave onto
JunctionDecisions = namedtuple("JunctionDecisions", "veh link d_stop d_link cross_lo cross_hi at_wait exit_to")
#: the vehicles approaching links (right of way): vehicle, its next links and the distance to each
Approaches = namedtuple("Approaches", "veh link dist")
#: per-vehicle state that right of way reads (slot-indexed arrays of the engine)
VehicleState = namedtuple("VehicleState", "lane pos speed accel decel emergency length min_gap is_rv rv_cmd committed "
                                          "entered_go stand_time tau delta speed_factor")
#: static junction tables: per link its controlled intersection, wait lane and wait point
#: and length; per lane its link and offset in it; the foe pairs (CSR by link)
JunctionTables = namedtuple("JunctionTables", "link_ctrl wait_lane link_wait link_length lane_link lane_link_offset "
                                              "foe_ptr foe_link foe_yield foe_yield_back foe_cross_self foe_cross_other "
                                              "lane_speed link_equal link_first_lane link_to_lane")
#: the rule parameters (EngineConfig), as numbers
JunctionRules = namedtuple("JunctionRules", "dt gap_acceptance approach_horizon keep_clear rv_mode waiting_speed "
                                            "clear_link time_to_impatience leave_follow foe_accelerating inside_follow "
                                            "standing_request inside_hold_link inside_timed leave_via_limit "
                                            "merge_check impatient_sumo")


@njit(cache=True)
def junction_blocked(decisions, approaches, link_sig, lane_rear, lane_rear_speed, mem_ptr, members, vehicles, tables,
                     rules):
    """Must each vehicle ``veh`` halt instead of going on into ``link``?

    An entry is a decision at a stop line (``at_wait`` False: ``d_stop`` = ``d_link`` = the
    distance to the line) or, for a link with an internal junction (SUMO's ``cont``), at
    its wait point inside (``at_wait``: ``d_stop`` to the wait point, ``d_link`` <= 0).
    Only the foes whose crossing point lies in [``cross_lo``, ``cross_hi``) along the
    link are judged there: a left turn yields at the line to the paths it crosses before
    its wait point and at the wait point to the rest (so it enters and waits inside, as
    in SUMO).

    Rules (docs/semantics.md): a red signal, or yellow when it can still stop, halts it
    at the line; a major green lets it go unless a foe inside the junction is a threat
    short of the crossing point (not a foe that has a major green too: SUMO's ``G`` does
    not wait for anything, so a plan that gives two foe streams ``G`` at once lets both
    in, as SUMO does; with ``inside_follow`` foes inside do not hold it at a line: it
    enters and brakes for them as junction leaders, :func:`link_leaders`); otherwise (minor green, no signal) it also yields to a
    priority foe that arrives at its line (foes held by a red are not counted) less than
    ``gap_acceptance`` s after this vehicle, accelerating from its speed, has left the link
    part it decides for (``clear_link``, SUMO's rule: the whole link, or up to the wait
    point when decided at the line of a cont link) or only the crossing point. A vehicle's
    impatience (``stand_time`` over ``time_to_impatience``, at most 1; 0 when that is 0:
    SUMO's ``getImpatience`` with a vType impatience of 0) moves each foe's arrival
    towards the time it would arrive braking: ``IMPATIENCE_BRAKING_DELAY``
    s later for a foe that can still stop before its line (SUMO's
    ``arrivalTimeBraking``), so a vehicle that has stood long takes gaps a patient one
    refuses and the priority foe brakes for it. At a line,
    the exit lane and (for a cont link) the room before the wait point must be free (keep
    clear). In rv mode an RV's Go overrides all of this
    (also at the wait point of the link it entered on Go), a Stop halts it at the line
    unless it cannot stop comfortably (a forced commit). A vehicle that cannot stop even
    at emergency deceleration goes on. Vehicles about to move in this step are then
    arbitrated (see the comment below). ``link_sig``: the signal code of every link, -1
    where none applies; ``lane_rear``/``lane_rear_speed``: per lane, the rearmost
    vehicle's rear and speed; ``mem_ptr``/``members``: the vehicles inside each link
    (:func:`link_members`). Returns (blocked, forced).
    """
    veh, link, d_stop, d_link, cross_lo, cross_hi, at_wait, exit_to = decisions
    app_veh, app_link, app_dist = approaches
    (lane, pos, speed, accel, decel, emergency, length, min_gap, is_rv, rv_cmd, committed, entered_go,
     stand_time, tau, delta, speed_factor) = vehicles
    (link_ctrl, wait_lane, link_wait, link_length, lane_link, lane_link_offset, foe_ptr, foe_link, foe_yield,
     foe_yield_back, foe_cross_self, foe_cross_other, lane_speed, link_equal, link_first_lane, link_to_lane) = tables
    (dt, gap_acceptance, approach_horizon, keep_clear, rv_mode, waiting_speed, clear_link, time_to_impatience,
     leave_follow, foe_accelerating, inside_follow, standing_request, inside_hold_link, inside_timed,
     leave_via_limit, merge_check, impatient_sumo) = rules
    n_links = foe_ptr.shape[0] - 1
    n = veh.shape[0]
    blocked = np.zeros(n, np.bool_)
    forced = np.zeros(n, np.bool_)
    hopeless = np.zeros(n, np.bool_)
    override = np.zeros(n, np.bool_)  # RV Go or forced commit: never arbitrated away
    hi_eff = cross_hi.copy()
    # per link, the earliest arrival of an approaching vehicle: at its speed, and braking
    # from now at its comfortable deceleration (what an impatient vehicle assumes). An
    # impatient vehicle mixes the two minima, a lower bound on the earliest mixed arrival
    # (so it never takes a gap that SUMO's per-foe mix would refuse)
    impatient = time_to_impatience > 0.0
    link_eta = np.full(n_links, np.inf)
    link_eta_braking = np.full(n_links, np.inf)
    # standing_foes='request' (the default; 'ignore' before revision 11): a front vehicle
    # standing (or slower than 1 m/s) within SUMO's registration reach of its line requests to pass, as SUMO's
    # vehicle sets its request on the link ahead whatever its speed; it arrives
    # accelerating. Not an RV held by its Stop (its stop ahead ends its look-ahead)
    link_eta_standing = np.full(n_links, np.inf)
    for i in range(app_veh.shape[0]):
        a = app_veh[i]
        v = speed[a]
        for j in range(app_link.shape[1]):
            lk = app_link[i, j]
            d = app_dist[i, j]
            if lk < 0 or d >= approach_horizon:
                continue
            if standing_request and j == 0 and v <= 1.0:
                if is_rv[a] and rv_cmd[a] == STOP and not committed[a]:
                    continue
                # nor at a right-before-left junction, where standing requests would wait for
                # each other in a ring: SUMO withdraws a request there when it finds one
                # (circular yielding on its equal links, MSVehicle::planMoveInternal)
                if link_equal[lk]:
                    continue
                vn = v + accel[a] * dt
                if d <= vn * dt + vn * vn / (2.0 * decel[a]) + vn * tau[a]:
                    t = _time_to_cover(max(d, 0.0), v, accel[a])
                    if t < link_eta_standing[lk]:
                        link_eta_standing[lk] = t
                continue
            if foe_accelerating:
                # foe_arrival='accelerating' (an option, off): SUMO's arrival estimate,
                # accelerating towards its desired speed, so a slow or starting foe counts;
                # a standing one does not (its queue or a Stop holds it)
                if v < waiting_speed:
                    continue
                vm = max(lane_speed[lane[a]] * speed_factor[a], v, 0.1)
                d_acc = (vm * vm - v * v) / (2.0 * accel[a])
                t = _time_to_cover(d, v, accel[a]) if d <= d_acc else (vm - v) / accel[a] + (d - d_acc) / vm
            elif v > 1.0:
                t = d / v
            else:
                continue
            if t < link_eta[lk]:
                link_eta[lk] = t
            if not impatient:
                continue
            # it sees a vehicle that enters now one step later, so it must be able
            # to stop comfortably from there
            if v * v <= 2.0 * decel[a] * (d - v * dt):
                tb = t + IMPATIENCE_BRAKING_DELAY
            else:  # it cannot: it arrives braking, at sqrt(v2)
                v2 = max(v * v - 2.0 * decel[a] * d, 0.0)
                tb = max(t, d / (0.5 * (v + np.sqrt(v2))))
            if tb < link_eta_braking[lk]:
                link_eta_braking[lk] = tb
    # merge_speeds / impatient_arrival='sumo': per link, the moving vehicles approaching it,
    # for the checks of each foe below
    if merge_check or impatient_sumo:
        ap_ptr, ap_veh, ap_dist = _moving_approaches(app_veh, app_link, app_dist, speed, approach_horizon, n_links)
    else:
        ap_ptr, ap_veh, ap_dist = np.zeros(n_links + 1, np.int64), np.zeros(0, np.int64), np.zeros(0)
    for i in range(n):
        x = veh[i]
        v = speed[x]
        lk = link[i]
        s = link_sig[lk]
        occ = False
        yld = False
        hi = cross_hi[i]
        if not at_wait[i] and hi < np.inf:
            # a vehicle that cannot halt at the wait point (or would pass it in this
            # step) judges all its foes at the line
            reach = d_stop[i] + hi
            if v * v / (2.0 * decel[x]) > reach - 0.5 or (v + accel[x] * dt) * dt >= reach:
                hi = np.inf
        hi_eff[i] = hi
        imp = min(stand_time[x] / time_to_impatience, 1.0) if impatient else 0.0
        # SUMO's rule: the time to leave the link part decided for (the whole link, or up
        # to the wait point), accelerating from v; the same for every foe of the link
        t_link = 0.0
        t_arr_ego = 0.0
        v_leave = 0.0
        if clear_link:
            end = link_length[lk] if hi == np.inf else hi
            if leave_follow:
                t_link, t_arr_ego, v_leave = _leave_time(
                    i, x, lk, end, hi == np.inf, d_link, exit_to, lane, pos, speed, accel, decel, length, min_gap, tau,
                    delta, speed_factor, lane_speed, lane_link_offset, lane_rear, lane_rear_speed, mem_ptr, members,
                    dt, link_first_lane, leave_via_limit)
            else:
                t_link = _time_to_cover(max(d_link[i] + end, 0.0) + length[x], v, accel[x])
        for r in range(foe_ptr[lk], foe_ptr[lk + 1]):
            cs = foe_cross_self[r]
            if cs < cross_lo[i] or cs >= hi:
                continue
            f = foe_link[r]
            # two foe links with a major green at once (a defect of the plan: Colorado's
            # intersection 16, phase 2) do not hold each other: a G has priority, as in
            # SUMO, so both streams enter together and their crossings count as conflicts
            # inside_foes='follow': at a line, foes inside do not hold the vehicle; it enters
            # and brakes for them as junction leaders (link_leaders), as SUMO's entry link
            # (MSLink::opened) only judges approaching foes
            if not occ and not (inside_follow and not at_wait[i]) and not _both_major(link_sig, lk, f):
                for m in range(mem_ptr[f], mem_ptr[f + 1]):
                    o = members[m]
                    if _threat(o, foe_cross_other[r], lane, pos, speed, length, lane_link_offset, lane_link,
                               link_wait, entered_go, waiting_speed):
                        # inside_timing='timed' (an option, off): not a foe that clears the
                        # point, at its speed, gap_acceptance s before this vehicle could first
                        # reach it (SUMO lets it in behind such a foe; it brakes for it inside)
                        if inside_timed and not at_wait[i] and (
                                _clear_time(o, foe_cross_other[r], lane, pos, speed, length, lane_link_offset)
                                + gap_acceptance < _time_to_cover(max(d_link[i] + cs, 0.0), v, accel[x])):
                            continue
                        occ = True
                        break
                    # a foe with priority over this link (no signal here), halted inside short
                    # of the crossing, may move on at any moment: wait for it to clear
                    if foe_yield[r] and s < 0 and lane_link_offset[lane[o]] + pos[o] - length[o] < foe_cross_other[r]:
                        occ = True
                        break
                    # inside_foes='hold_link' (the default; 'hold' before revision 11): a foe it
                    # yields to holds it until the foe has left the first internal lane of its link, past the
                    # crossing point too. Chosen on the suite, where it agrees with SUMO best; not
                    # SUMO's mechanism (its source registers no approach for a vehicle inside;
                    # docs/fidelity.md, "foes inside a large junction")
                    if inside_hold_link and foe_yield[r] and s != SIG_GREEN_MAJOR and lane_link_offset[lane[o]] <= 0.0:
                        occ = True
                        break
            if foe_yield[r] and not yld and link_sig[f] != SIG_RED:
                if clear_link:
                    t_clear = t_link
                else:  # time to reach and clear the crossing point, accelerating from v
                    t_clear = _time_to_cover(max(d_link[i] + cs, 0.0) + length[x], v, accel[x])
                eta = link_eta[f] if imp <= 0.0 else (1.0 - imp) * link_eta[f] + imp * link_eta_braking[f]
                if impatient_sumo and imp > 0.0:
                    # impatient_arrival='sumo': each foe's arrival mixed with its braking
                    # arrival as SUMO computes it for this vehicle (braking at its
                    # deceleration x impatience), the earliest of them
                    eta = np.inf
                    for q in range(ap_ptr[f], ap_ptr[f + 1]):
                        a = ap_veh[q]
                        t_f = ap_dist[q] / speed[a]
                        fatb, _ = _foe_braking(ap_dist[q], speed[a], t_f, t_arr_ego, decel[a], imp, dt)
                        eta = min(eta, (1.0 - imp) * t_f + imp * fatb)
                # a standing foe can always stop, so an impatient vehicle counts it
                # IMPATIENCE_BRAKING_DELAY x impatience later (SUMO's arrivalTimeBraking); not
                # one that yields to this link too (each would wait for the other)
                if standing_request and not foe_yield_back[r]:
                    eta = min(eta, link_eta_standing[f] + imp * IMPATIENCE_BRAKING_DELAY)
                if eta < t_clear + gap_acceptance:
                    yld = True
                elif merge_check and leave_follow and hi == np.inf and link_to_lane[f] == link_to_lane[lk]:
                    # merge_speeds='sumo': leading a merge onto the foe's lane, each foe
                    # that arrives after this vehicle has left must be able to follow it:
                    # blocked if its speed at the line, braking as SUMO assumes it does
                    # (at its deceleration x this vehicle's impatience), needs more room to
                    # stop than this vehicle's leave speed (MSLink::blockedByFoe,
                    # unsafeMergeSpeeds)
                    for q in range(ap_ptr[f], ap_ptr[f + 1]):
                        a = ap_veh[q]
                        fv = speed[a]
                        _, fasb = _foe_braking(ap_dist[q], fv, ap_dist[q] / fv, t_arr_ego, decel[a], imp, dt)
                        if v_leave * v_leave / decel[x] <= fasb * fasb / decel[a]:
                            yld = True
                            break
        b = occ or yld
        if s >= 0:
            can_stop = v * v / (2.0 * decel[x]) <= d_stop[i] + 0.5
            if at_wait[i]:
                if s == SIG_GREEN_MAJOR:
                    b = occ
            elif s == SIG_RED or (s == SIG_YELLOW and can_stop):
                b = True
            elif s == SIG_GREEN_MAJOR or s == SIG_YELLOW:
                b = occ
        if keep_clear and not at_wait[i]:
            to = exit_to[i]
            if lane_rear[to] < length[x] + 0.5 * min_gap[x] and lane_rear_speed[to] < 1.0:
                b = True
            wl = wait_lane[lk]
            if wl >= 0 and lane_rear[wl] < length[x] + min_gap[x] and lane_rear_speed[wl] < 1.0:
                b = True
        if rv_mode and is_rv[x] and link_ctrl[lk] >= 0:
            if at_wait[i]:
                if entered_go[x]:
                    b = False
                    override[i] = True
            else:
                cmd = rv_cmd[x]
                if cmd == GO or committed[x]:
                    b = False
                    override[i] = True
                elif cmd == STOP:
                    if v * v / (2.0 * decel[x]) > d_stop[i] + 0.5:
                        forced[i] = True
                        override[i] = True
                        b = False
                    else:
                        b = True
        # a vehicle that cannot stop even at emergency deceleration goes on (here and in
        # the arbitration below, which must not hold it either)
        hopeless[i] = v * v / (2.0 * emergency[x]) > d_stop[i] + 0.5
        if hopeless[i]:
            b = False
        blocked[i] = b
    # same-step arbitration between vehicles about to enter foe links, or to move on from
    # a wait point, in this step: granted one at a time in order of precedence (RV Go and
    # forced commits, then vehicles inside moving past their wait points, then the rest;
    # within each, those without a yield duty first; ties by slot), each only if no foe
    # link has been granted a vehicle whose path it crosses in the range it decided for.
    # Greedy in a fixed order, so two vehicles can never both wait for each other.
    key = np.full(n, np.inf)
    for i in range(n):
        x = veh[i]
        v_next = speed[x] + accel[x] * dt
        step = v_next * dt  # Euler: x += v_new dt
        # moving past the line or wait point in this step; for a wait point also: unable to
        # halt before it after this step (it must be granted now or brake now)
        moving = d_stop[i] <= step + 0.1 or (at_wait[i] and d_stop[i] - step < v_next * v_next / (2.0 * decel[x]))
        if blocked[i] or not moving:
            continue
        s = link_sig[link[i]]
        yields = False
        if s < 0 or at_wait[i]:
            for r in range(foe_ptr[link[i]], foe_ptr[link[i] + 1]):
                cs = foe_cross_self[r]
                if foe_yield[r] and cs >= cross_lo[i] and cs < hi_eff[i]:
                    yields = True
                    break
        else:
            yields = s != SIG_GREEN_MAJOR
        if override[i]:
            rank = 0
        elif at_wait[i] and d_link[i] <= 0.0:  # already inside the junction
            rank = 2 if yields else 1
        else:
            rank = 4 if yields else 3
        key[i] = rank * 1.0e12 + x
    order = np.argsort(key)
    granted = np.zeros(n_links, np.bool_)  # a vehicle was granted a move on this link
    for q in range(n):
        i = order[q]
        if key[i] == np.inf:
            break
        lk = link[i]
        lose = False
        if not override[i]:
            for r in range(foe_ptr[lk], foe_ptr[lk + 1]):
                cs = foe_cross_self[r]
                if cs >= cross_lo[i] and cs < hi_eff[i] and granted[foe_link[r]] and not _both_major(
                        link_sig, lk, foe_link[r]):
                    lose = True
                    break
        if lose and not hopeless[i]:
            blocked[i] = True
        else:
            granted[lk] = True
    return blocked, forced


#: m short of a crossing point where a vehicle halts for a junction leader (about half a
#: lane: SUMO measures its distance to the crossing less half the foe lane's width)
LINK_LEADER_STOP = 1.5


@njit(cache=True)
def link_leaders(sub_veh, sub_link, sub_front, lane, pos, speed, length, lane_link_offset, lane_link, link_wait,
                 entered_go, waiting_speed, link_entry, mem_ptr, members, foe_ptr, foe_link, foe_cross_self,
                 foe_cross_other):
    """SUMO's internal-lane leaders (``MSLink::getLeaderInfo``, ``MSVehicle::checkLinkLeader``)
    for subjects ``sub_veh`` on (or about to enter) ``sub_link``, fronts at ``sub_front`` m
    along it (negative before its start): every vehicle on a foe link that has not cleared
    the crossing point and is a threat there (:func:`_threat`), and that leads the subject
    (it entered its junction earlier, or it is over the crossing point already: the later
    one brakes), is a leader projected onto the subject's path with the same distance to
    the crossing point. The subject follows it, or drives up to the crossing point and
    halts there (``LINK_LEADER_STOP`` short of it), whichever allows more: SUMO's
    ``getSafeFollowSpeed`` with ``distToCrossing``. Subjects over their crossing point do
    not brake for it (they clear it). Returns per pair: subject row, projected gap (m,
    bumper to bumper), the leader's speed, the distance to the halt point."""
    total = 0
    for i in range(sub_veh.shape[0]):
        lk = sub_link[i]
        for r in range(foe_ptr[lk], foe_ptr[lk + 1]):
            f = foe_link[r]
            total += mem_ptr[f + 1] - mem_ptr[f]
    row = np.empty(total, np.int64)
    gap = np.empty(total)
    lead_v = np.empty(total)
    d_halt = np.empty(total)
    n = 0
    for i in range(sub_veh.shape[0]):
        x = sub_veh[i]
        lk = sub_link[i]
        ex = link_entry[x] if sub_front[i] >= 0.0 else np.inf
        for r in range(foe_ptr[lk], foe_ptr[lk + 1]):
            cs = foe_cross_self[r]
            if sub_front[i] >= cs:
                continue
            co = foe_cross_other[r]
            f = foe_link[r]
            for m in range(mem_ptr[f], mem_ptr[f + 1]):
                o = members[m]
                if o == x or not _threat(o, co, lane, pos, speed, length, lane_link_offset, lane_link, link_wait,
                                         entered_go, waiting_speed):
                    continue
                front_o = lane_link_offset[lane[o]] + pos[o]
                leads = link_entry[o] < ex or (link_entry[o] == ex and o < x) or front_o >= co
                if not leads:
                    continue
                row[n] = i
                gap[n] = (cs - sub_front[i]) - (co - (front_o - length[o]))
                lead_v[n] = speed[o]
                d_halt[n] = max(cs - LINK_LEADER_STOP - sub_front[i], 0.0)
                n += 1
    return row[:n], gap[:n], lead_v[:n], d_halt[:n]


@njit(cache=True)
def covered_crossing_rows(inside, lane, pos, length, lane_link, lane_link_offset, foe_ptr, foe_cross_self,
                          foe_reverse):
    """The foe-pair rows, sorted, whose crossing point is covered by vehicles on both links,
    for the vehicles ``inside`` junctions: sparse, so that a batch of many copies never
    builds a mask over all their foe rows (:meth:`Engine.collisions_now`,
    :meth:`BatchEngine.collided_foe_rows`)."""
    n_rows = 0
    for i in range(inside.shape[0]):
        lk = lane_link[lane[inside[i]]]
        n_rows += foe_ptr[lk + 1] - foe_ptr[lk]
    rows = np.empty(n_rows, np.int64)
    m = 0
    for i in range(inside.shape[0]):
        o = inside[i]
        ln = lane[o]
        front = lane_link_offset[ln] + pos[o]
        rear = front - length[o]
        lk = lane_link[ln]
        for r in range(foe_ptr[lk], foe_ptr[lk + 1]):
            c = foe_cross_self[r]
            if rear <= c and c <= front:
                rows[m] = r
                m += 1
    covered = np.unique(rows[:m])
    both = np.empty(covered.shape[0], np.int64)
    k = 0
    for q in range(covered.shape[0]):
        rv = foe_reverse[covered[q]]
        if rv >= 0:
            at = np.searchsorted(covered, rv)
            if at < covered.shape[0] and covered[at] == rv:
                both[k] = covered[q]
                k += 1
    return both[:k]


@njit(cache=True)
def entry_conflicts(veh, link, go, lane, pos, speed, length, lane_link_offset, lane_link, mem_ptr, members, foe_ptr,
                    foe_link, foe_cross_self, foe_cross_other, link_wait, entered_go, waiting_speed, accel, timed):
    """For vehicles that just entered ``link``: is a vehicle on a foe link inside the
    junction and short of clearing the crossing point, and a threat there (moving, or
    already over the point)? A foe standing still before the crossing point (a left turn
    waiting inside the junction, as in SUMO) yields and is not a conflict; nor are the
    paths the entering vehicle crosses beyond its own wait point (``link_wait``, inf
    without one): it yields to those there, unless it enters on Go (``go``: an RV that
    does not wait).

    ``timed``: a foe counts only if it is still there when the entering vehicle could
    first reach the crossing point (accelerating from its speed): the foe's time to clear
    the point at its speed is not shorter. Entering behind a foe that is leaving the
    crossing is what SUMO's junction does (it lets a vehicle in and has it brake for a
    foe ahead inside); without the timing, nearly all of SUMO's conflicts are such entries
    (docs/fidelity.md)."""
    out = np.zeros(veh.shape[0], np.bool_)
    for e in range(veh.shape[0]):
        lk = link[e]
        x = veh[e]
        for r in range(foe_ptr[lk], foe_ptr[lk + 1]):
            if foe_cross_self[r] >= link_wait[lk] and not go[e]:
                continue
            f = foe_link[r]
            for m in range(mem_ptr[f], mem_ptr[f + 1]):
                o = members[m]
                if _threat(o, foe_cross_other[r], lane, pos, speed, length, lane_link_offset, lane_link,
                           link_wait, entered_go, waiting_speed):
                    if timed:
                        d_reach = max(foe_cross_self[r] - (lane_link_offset[lane[x]] + pos[x]), 0.0)
                        t_reach = _time_to_cover(d_reach, speed[x], accel[x])
                        if _clear_time(o, foe_cross_other[r], lane, pos, speed, length, lane_link_offset) < t_reach:
                            continue
                    out[e] = True
                    break
            if out[e]:
                break
    return out
