"""The compiled car-following kernels (engine/following.py) against the NumPy passes they
replaced, bit for bit, on vehicles taken from a running Colorado episode and on
constructed edge cases (ties in position, empty lanes, one vehicle, a free road)."""
from __future__ import annotations

import numpy as np
import pytest

from narl_highway.engine.following import integrate, lane_leaders, order_by_lane
from narl_highway.engine.idm import idm_acceleration, idm_scalar, power
from narl_highway.simulation import make_engine
from narl_highway.scenario import load_scenario

_INF = np.inf


def _idm_numpy(v, v0, gap, dv, accel, decel, tau, delta, min_gap):
    """The array form of the law as the engine computed it before it was compiled."""
    s_star = min_gap + np.maximum(0.0, v * tau + v * dv / (2.0 * np.sqrt(accel * decel)))
    free = 1.0 - power(np.maximum(v, 0.0) / np.maximum(v0, 1e-6), delta)
    gap = np.maximum(gap, 1e-3)
    interaction = np.where(np.isfinite(gap), (s_star / gap) ** 2, 0.0)
    return accel * (free - interaction)


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return a.shape == b.shape and bool(np.array_equal(a.view(np.int64), b.view(np.int64)))


def _leaders_numpy(order, act, lane_all, pos_all, speed, length, n_lanes):
    lane, pos = lane_all[act], pos_all[act]
    s_act, s_lane, s_pos = act[order], lane[order], pos[order]
    same = np.append(s_lane[1:] == s_lane[:-1], False)
    gap, lead_v = np.full(len(act), _INF), np.zeros(len(act))
    nxt = np.minimum(np.arange(len(act)) + 1, len(act) - 1)
    gap[order] = np.where(same, s_pos[nxt] - length[s_act[nxt]] - s_pos, _INF)
    lead_v[order] = np.where(same, speed[s_act[nxt]], 0.0)
    front = np.zeros(len(act), bool)
    front[order] = ~same
    is_rear = np.concatenate(([True], s_lane[1:] != s_lane[:-1]))
    lane_rear, lane_rear_speed = np.full(n_lanes, _INF), np.zeros(n_lanes)
    lane_rear[s_lane[is_rear]] = s_pos[is_rear] - length[s_act[is_rear]]
    lane_rear_speed[s_lane[is_rear]] = speed[s_act[is_rear]]
    return gap, lead_v, front, lane_rear, lane_rear_speed


@pytest.fixture(scope="module")
def colorado_states():
    """(engine, active vehicles) at a few moments of an HV-only signalized episode."""
    eng = make_engine(load_scenario("colorado_springs"), duration=900.0, seed=4, junction_mode="signal")
    states = []
    while not eng.done:
        eng.step()
        if int(eng.time) in (200, 500, 800) and abs(eng.time - round(eng.time)) < 1e-9:
            states.append((eng.lane.copy(), eng.pos.copy(), eng.speed.copy(), eng.length.copy(), eng.active.copy(),
                           eng.graph.n_lanes))
    assert len(states) == 3 and all(len(s[4]) > 500 for s in states)
    return states


def test_order_is_lexsorts_on_an_episode(colorado_states):
    for lane, pos, _, _, act, _ in colorado_states:
        assert np.array_equal(order_by_lane(lane[act], pos[act]), np.lexsort((pos[act], lane[act])))


def test_order_breaks_ties_by_index_and_handles_edge_cases():
    rng = np.random.default_rng(0)
    lane = rng.integers(-1, 6, 400)  # -1: lexsort puts it first, as any other smallest lane
    pos = rng.integers(0, 5, 400).astype(float)  # many equal positions on one lane
    assert np.array_equal(order_by_lane(lane, pos), np.lexsort((pos, lane)))
    assert len(order_by_lane(np.zeros(0, np.int64), np.zeros(0))) == 0
    assert np.array_equal(order_by_lane(np.array([3]), np.array([1.5])), [0])


def test_lane_leaders_match_the_numpy_passes(colorado_states):
    for lane, pos, speed, length, act, n_lanes in colorado_states:
        order = np.lexsort((pos[act], lane[act]))
        got = lane_leaders(order, act, lane, pos, speed, length, n_lanes)
        want = _leaders_numpy(order, act, lane, pos, speed, length, n_lanes)
        for g, w in zip(got, want):
            assert np.array_equal(g, w) and g.dtype.kind == w.dtype.kind
        gap, _, front = got[:3]
        assert np.isinf(gap[front]).all() and np.isfinite(gap[~front]).all()


def test_idm_forms_agree_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 50_000
    v = rng.uniform(0, 25, n)
    v[::7] = 0.0
    gap = rng.uniform(-1, 150, n)
    gap[::5] = np.inf  # a free road
    gap[::11] = 0.0
    args = (v, rng.uniform(5, 20, n), gap, rng.uniform(-10, 10, n), rng.uniform(1, 3, n), rng.uniform(2, 5, n),
            rng.uniform(0.5, 2, n), np.full(n, 4.0), rng.uniform(1, 3, n))
    want = _idm_numpy(*args)
    assert _same_bits(idm_acceleration(*args), want)
    assert _same_bits([idm_scalar(*(float(a[i]) for a in args)) for i in range(0, n, 97)], want[::97])
    # free road at rest: the full acceleration
    assert idm_scalar(0.0, 10.0, np.inf, 0.0, 2.6, 4.5, 1.0, 4.0, 2.5) == 2.6


def test_integrate_matches_the_numpy_step():
    rng = np.random.default_rng(5)
    n_all, n = 300, 200
    act = np.sort(rng.choice(n_all, n, replace=False))
    speed, pos, stand = rng.uniform(0, 20, n_all), rng.uniform(0, 300, n_all), rng.uniform(0, 9, n_all)
    speed[act[::9]] = 0.0
    accel, decel, tau = rng.uniform(1, 3, n_all), rng.uniform(3, 5, n_all), rng.uniform(0.8, 1.5, n_all)
    delta, min_gap, emergency = np.full(n_all, 4.0), rng.uniform(1.5, 3, n_all), np.full(n_all, 9.0)
    v0 = rng.uniform(5, 20, n)
    gap = np.where(rng.random(n) < 0.3, np.inf, rng.uniform(0, 60, n))
    lead_v = np.where(np.isinf(gap), 0.0, rng.uniform(0, 20, n))
    stop_dist = np.where(rng.random(n) < 0.5, np.inf, rng.uniform(-2, 40, n))
    a_merge = np.where(rng.random(n) < 0.7, np.inf, rng.uniform(-12, 2, n))
    hard_gap = np.minimum(gap, np.where(rng.random(n) < 0.2, rng.uniform(-1, 5, n), np.inf))
    a_cap = np.where(rng.random(n) < 0.8, np.inf, rng.uniform(-4, 1, n))
    margin, wspeed, dt = 0.5, 0.1, 0.5

    v = speed[act]
    line_gap = stop_dist - margin + min_gap[act]
    use_line = line_gap < gap
    a = _idm_numpy(v, v0, np.where(use_line, line_gap, gap), v - np.where(use_line, 0.0, lead_v), accel[act],
                   decel[act], tau[act], delta[act], min_gap[act])
    a = np.maximum(np.minimum(np.minimum(a, a_cap), a_merge), -emergency[act])
    want_v = np.maximum(v + a * dt, 0.0)
    want_v = np.minimum(want_v, np.maximum(hard_gap, 0.0) / dt)
    want_v = np.minimum(want_v, np.maximum(stop_dist - margin, 0.0) / dt)
    want_pos = pos[act] + want_v * dt
    want_stand = np.where(want_v < wspeed, stand[act] + dt, 0.0)

    others = np.setdiff1d(np.arange(n_all), act)
    before = (speed[others].copy(), pos[others].copy(), stand[others].copy())
    got_v = integrate(act, v0, gap, lead_v, stop_dist, a_merge, hard_gap, a_cap, speed, pos, stand, accel, decel,
                      tau, delta, min_gap, emergency, margin, wspeed, dt)
    assert _same_bits(got_v, want_v) and _same_bits(speed[act], want_v)
    assert _same_bits(pos[act], want_pos) and _same_bits(stand[act], want_stand)
    # vehicles not in the step are not touched
    assert all(_same_bits(x[others], b) for x, b in zip((speed, pos, stand), before))
    # never past a line it must halt at, never negative
    assert (got_v >= 0).all() and (got_v * dt <= np.maximum(stop_dist - margin, 0.0) + 1e-12).all()
