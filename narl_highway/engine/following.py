"""Car following along lanes, compiled: the step's order by (lane, position), each
vehicle's leader on its own lane, and the integration of one step (IDM, then the caps
that keep a vehicle behind its leader and short of a line it must halt at).

These were whole-array NumPy passes in ``Engine._advance``; at a few thousand vehicles a
step is many small passes, each a fixed cost, so here each is one loop. Every result is
the same to the last bit as the NumPy passes it replaces (the same operations in the same
order; ``tests/test_following.py`` checks them against the NumPy forms)."""
from __future__ import annotations

import numpy as np
from numba import njit

from .idm import idm_scalar
from .lanechange import group_by

_INF = np.inf


@njit(cache=True)
def order_by_lane(lane, pos):
    """Indices sorting the vehicles by (lane, position), ties by index: the same order as
    ``np.lexsort((pos, lane))``. A counting sort by lane, then an insertion sort within
    each lane: linear in the vehicles plus, per lane, at most k(k - 1)/2 comparisons for
    its k vehicles (a lane holds a few; slots are in departure order, so a long queue is
    the worst case), where a general sort is n log n on every step."""
    n = len(lane)
    if n == 0:
        return np.empty(0, np.int64)
    lo = lane.min()
    start, out, _ = group_by(lane - lo, np.arange(n), pos, lane.max() - lo + 1)  # stable: index order per lane
    for b in range(len(start) - 1):
        for j in range(start[b] + 1, start[b + 1]):
            x = out[j]
            p = pos[x]
            m = j - 1
            while m >= start[b] and pos[out[m]] > p:  # strict: equal positions keep index order
                out[m + 1] = out[m]
                m -= 1
            out[m + 1] = x
    return out


@njit(cache=True)
def lane_leaders(order, act, lane, pos, speed, length, n_lanes):
    """For the active vehicles ``act`` (``order``: their order by lane and position):
    the gap to the leader on the same lane (inf without one), its speed (0 without), and
    whether the vehicle is its lane's front one; per lane, the rear of its rearmost
    vehicle (inf when empty) and that vehicle's speed."""
    n = len(act)
    gap = np.full(n, _INF)
    lead_v = np.zeros(n)
    front = np.zeros(n, np.bool_)
    lane_rear = np.full(n_lanes, _INF)
    lane_rear_speed = np.zeros(n_lanes)
    for j in range(n):
        i = order[j]
        x = act[i]
        if j + 1 < n and lane[act[order[j + 1]]] == lane[x]:
            y = act[order[j + 1]]
            gap[i] = pos[y] - length[y] - pos[x]
            lead_v[i] = speed[y]
        else:
            front[i] = True
        if j == 0 or lane[act[order[j - 1]]] != lane[x]:
            lane_rear[lane[x]] = pos[x] - length[x]
            lane_rear_speed[lane[x]] = speed[x]
    return gap, lead_v, front, lane_rear, lane_rear_speed


@njit(cache=True)
def integrate(act, v0, gap, lead_v, stop_dist, a_merge, hard_gap, a_cap, speed, pos, stand_time, accel, decel,
              tau, delta, min_gap, emergency, stop_line_margin, waiting_speed, dt):
    """One step of every active vehicle ``act`` (the rows of the other row arrays):
    IDM towards the nearer of its leader and the point it must halt at (``stop_dist``),
    no harder than ``a_merge`` (merge and junction leaders) and ``a_cap`` (a slower lane
    ahead; inf for none), no harder than the emergency deceleration; then never past its
    leader (``hard_gap``) nor a line it must halt at. Writes speed, position and the
    standing clock; returns the new speeds."""
    n = len(act)
    v_new = np.empty(n)
    for i in range(n):
        x = act[i]
        v = speed[x]
        line_gap = stop_dist[i] - stop_line_margin + min_gap[x]
        if line_gap < gap[i]:
            a = idm_scalar(v, v0[i], line_gap, v - 0.0, accel[x], decel[x], tau[x], delta[x], min_gap[x])
        else:
            a = idm_scalar(v, v0[i], gap[i], v - lead_v[i], accel[x], decel[x], tau[x], delta[x], min_gap[x])
        a = min(a, a_cap[i])
        a = max(min(a, a_merge[i]), -emergency[x])
        vn = max(v + a * dt, 0.0)
        vn = min(vn, max(hard_gap[i], 0.0) / dt)
        vn = min(vn, max(stop_dist[i] - stop_line_margin, 0.0) / dt)
        v_new[i] = vn
        speed[x] = vn
        pos[x] = pos[x] + vn * dt
        stand_time[x] = stand_time[x] + dt if vn < waiting_speed else 0.0
    return v_new
