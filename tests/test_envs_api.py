"""Gymnasium / PettingZoo API conformance of the environments, masks, transitions, determinism."""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import narl_highway.envs  # noqa: F401  (registers the ids)
from narl_highway.envs import NO_ACTION, NarlEnv, NarlParallelEnv, SingleAgentEnv


def short(cross, **over):
    cfg = {"scenario": cross, "duration": 120.0, "warmup": 20.0}
    cfg.update(over)
    return cfg


def random_actions(info, rng):
    m = info["action_mask"]
    return np.where(m, rng.integers(0, 2, len(m)), NO_ACTION)


def _check(env_id, config):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # check_env's advisory warnings (e.g. wrapped env)
        check_env(SingleAgentEnv(gym.make(env_id, config=config)))


def test_check_env_single(cross):
    _check("narl-single-v0", short(cross))


def test_check_env_grid():
    try:
        from narl_highway.envs.base import resolve_scenario

        resolve_scenario("grid-1x2")
    except Exception as exc:  # the grid builder (scenarios issue) or SUMO tools unavailable
        pytest.skip(f"grid scenario not available yet: {type(exc).__name__}: {exc}")
    _check("narl-grid-v0", {"grid": {"rows": 1, "cols": 2}, "duration": 80.0, "warmup": 10.0})


def test_check_env_colorado():
    try:
        from narl_highway.envs.base import resolve_scenario

        resolve_scenario("colorado_springs")
    except Exception as exc:
        pytest.skip(f"colorado_springs scenario data not built yet: {type(exc).__name__}: {exc}")
    _check("narl-colorado-v0", {"duration": 40.0, "warmup": 10.0})


def test_parallel_api(cross):
    env = NarlParallelEnv(config=short(cross, duration=150.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # pettingzoo's own deprecations
        warnings.simplefilter("error", UserWarning)  # its API warnings (tests/test_gym_contract.py)
        from pettingzoo.test.parallel_test import parallel_api_test

        parallel_api_test(env, num_cycles=1000)


def test_parallel_agents_leave_when_they_enter_the_junction(cross):
    env = NarlParallelEnv(config=short(cross))
    rng = np.random.default_rng(0)
    terminated_seen = 0
    total = 0.0
    while env.agents:
        obs, rew, term, trunc, infos = env.step({a: int(rng.integers(0, 2)) for a in env.agents})
        total += sum(rew.values())
        batched = env.env
        for a, t in term.items():
            if t:
                terminated_seen += 1
                rv = int(a[2:].split("_")[0])
                assert a not in env.agents
                # it has passed that crossing: its next crossing index moved on
                k = int(a.split("_")[1])
                assert batched.engine.xing[rv] - batched.routes.xing_ptr[batched.engine.route[rv]] > k
        for a in env.agents:
            assert obs[a].shape == (batched.obs_dim,) and obs[a].dtype == np.float32
    assert terminated_seen > 10
    assert np.isfinite(total)


def test_masks_expose_exactly_the_rvs_awaiting_a_decision(cross):
    env = NarlEnv(short(cross, max_rvs=6))  # small batch: overflow is exercised too
    rng = np.random.default_rng(1)
    obs, info = env.reset(seed=3)
    overflow = 0
    for _ in range(400):
        m, ids = info["action_mask"], info["rv_ids"]
        req = env.engine.decision_requests()
        assert set(ids[m].tolist()) <= set(req["vehicle"].tolist())
        assert len(ids[m]) == min(len(req["vehicle"]), env.max_rvs)
        assert (ids[~m] == -1).all() and (obs[~m] == 0).all()
        assert m[: m.sum()].all()  # awaiting rows first, in increasing RV id
        assert (np.diff(ids[m]) > 0).all() and env.engine.is_rv[ids[m]].all()
        assert info["overflow"] == max(0, len(req["vehicle"]) - env.max_rvs)
        overflow += info["overflow"]
        obs, r, term, trunc, info = env.step(random_actions(info, rng))
        if trunc:
            break
    assert env.max_rvs == 6


def test_default_batch_is_a_bound_and_every_returned_step_has_rows(cross):
    env = NarlEnv(short(cross))
    rng = np.random.default_rng(2)
    obs, info = env.reset(seed=0)
    while True:
        assert info["overflow"] == 0
        obs, r, term, trunc, info = env.step(random_actions(info, rng))
        if trunc:
            break
        assert info["action_mask"].any()  # skip_idle: no empty decision steps before the end


def test_bad_actions_are_clear_errors(cross):
    env = NarlEnv(short(cross))
    obs, info = env.reset(seed=0)
    n = int(info["action_mask"].sum())
    assert 0 < n < env.max_rvs
    good = np.where(info["action_mask"], 1, NO_ACTION)
    with pytest.raises(ValueError, match="shape"):
        env.step(good[:-1])
    with pytest.raises(ValueError, match="shape"):
        env.step(good.reshape(1, -1))
    bad = good.copy()
    bad[n] = 2  # a padding row: 0/1 are ignored there, other values are outside the space
    with pytest.raises(ValueError, match="outside the action space"):
        env.step(bad)
    bad = good.copy()
    bad[0] = NO_ACTION  # an awaiting RV without a decision
    with pytest.raises(ValueError, match="needs 0"):
        env.step(bad)
    bad = good.copy()
    bad[0] = 2
    with pytest.raises(ValueError, match="needs 0"):
        env.step(bad)
    with pytest.raises(ValueError, match="integers"):
        env.step(good + 0.5)
    env.step(good)  # the env is still usable after rejected actions
    with pytest.raises(RuntimeError, match="reset"):
        NarlEnv(short(cross)).step(good)


def test_transitions_close_every_decision_exactly_once(cross):
    env = NarlEnv(short(cross, duration=200.0))
    rng = np.random.default_rng(4)
    obs, info = env.reset(seed=5)
    decisions, closed, total = 0, [], 0.0
    while True:
        m = info["action_mask"]
        decisions += int(m.sum())
        prev_obs, prev_ids = obs, info["rv_ids"]
        obs, r, term, trunc, info = env.step(random_actions(info, rng))
        tr = info["transitions"]
        assert r == pytest.approx(float(tr.reward.sum()), abs=1e-4)
        total += r
        np.testing.assert_allclose(tr.reward, tr.r_local + tr.r_conflict + env.alpha * tr.r_neighbor, atol=1e-6)
        # a transition decided at the previous step carries that row's observation
        now = tr.decision_step == info["decision_step"] - 1
        row = {int(v): j for j, v in enumerate(prev_ids.tolist()) if v >= 0}
        for k in np.flatnonzero(now):
            np.testing.assert_array_equal(tr.obs[k], prev_obs[row[int(tr.rv_id[k])]])
        # not terminated and not truncated => the RV has a row again, whose obs is next_obs
        cont = ~tr.terminated & ~tr.truncated
        cur = {int(v): j for j, v in enumerate(info["rv_ids"].tolist()) if v >= 0}
        for k in np.flatnonzero(cont):
            np.testing.assert_array_equal(tr.next_obs[k], obs[cur[int(tr.rv_id[k])]])
        assert set(info["rv_terminated"].rv_id.tolist()) == set(tr.rv_id[tr.terminated].tolist())
        closed.append(tr)
        if trunc:
            break
    assert info["metrics"]["passages"] > 0 and "mean_waiting" in info["metrics"]
    n_closed = sum(t.n for t in closed)
    assert n_closed == decisions  # nothing left open after the time limit, nothing closed twice
    assert sum(int(t.terminated.sum()) for t in closed) > 0
    assert closed[-1].truncated.any() or not closed[-1].n
    with pytest.raises(RuntimeError, match="episode is over"):
        env.step(np.full(env.max_rvs, NO_ACTION))


def test_determinism_per_seed(cross):
    def rollout(seed, steps=60):
        env = NarlEnv(short(cross))
        rng = np.random.default_rng(7)
        obs, info = env.reset(seed=seed)
        out = [obs.copy(), info["rv_ids"].copy()]
        for _ in range(steps):
            obs, r, term, trunc, info = env.step(random_actions(info, rng))
            out += [obs.copy(), info["rv_ids"].copy(), np.float64(r)]
            if trunc:
                break
        return out

    a, b, c = rollout(11), rollout(11), rollout(12)
    assert len(a) == len(b) and all(np.array_equal(x, y) for x, y in zip(a, b))
    assert len(a) != len(c) or not all(np.array_equal(x, y) for x, y in zip(a, c))
    # reset() without a seed continues the env's RNG: a new episode; reset(seed) replays
    env = NarlEnv(short(cross))
    o1, i1 = env.reset(seed=11)
    o2, i2 = env.reset()
    o3, i3 = env.reset(seed=11)
    assert np.array_equal(o1, o3) and np.array_equal(i1["rv_ids"], i3["rv_ids"])
    assert env.episode_seed == 11


def test_baseline_modes_have_no_agents(cross):
    for mode in ("signal", "priority"):
        env = NarlEnv(short(cross, junction_mode=mode, duration=30.0, warmup=0.0, decision_interval=5.0))
        obs, info = env.reset(seed=0)
        steps = 0
        while True:
            assert not info["action_mask"].any()
            obs, r, term, trunc, info = env.step(np.full(env.max_rvs, NO_ACTION))
            steps += 1
            assert info["sub_steps"] == 5 and r == 0.0
            if trunc:
                break
        assert steps == 6 and info["time"] == pytest.approx(30.0)


def test_warmup_controller_answers_rvs_during_warmup(cross):
    env = NarlEnv(short(cross, warmup=40.0, warmup_controller="fcfs"))
    obs, info = env.reset(seed=0)
    assert info["time"] >= 40.0 and info["action_mask"].any()


def test_async_vector_env_with_spawn(cross):
    cfg = short(cross, duration=40.0, warmup=5.0)
    # "module:id" imports the registering module in the spawned process too
    fns = [lambda: gym.make("narl_highway.envs:narl-single-v0", config=cfg) for _ in range(2)]
    venv = gym.vector.AsyncVectorEnv(fns, context="spawn")
    try:
        obs, info = venv.reset(seed=[1, 2])
        assert obs.shape[0] == 2 and obs.dtype == np.float32
        for _ in range(5):
            m = info["action_mask"]
            obs, r, term, trunc, info = venv.step(np.where(m, 1, NO_ACTION))
            assert r.shape == (2,) and info["rv_ids"].shape == m.shape
            assert info["transitions"].shape == (2,)  # one Transitions object per env
    finally:
        venv.close()


def test_envs_of_one_scenario_name_share_no_state():
    """Each env gets its own copy of a named scenario (loaded and compiled once per process):
    changing one env's network or metadata changes no other env's."""
    config = {"scenario": "colorado_springs", "junction_mode": "signal", "duration": 20.0, "warmup": 0.0}
    a, b = NarlEnv(config), NarlEnv(config)
    assert a.scenario is not b.scenario and a.graph is not b.graph and a.routes is not b.routes
    speed, dirs = b.graph.lane_speed.copy(), b.inter.dir_edge.copy()
    a.graph.lane_speed[:] = 0.0
    a.inter.dir_edge[:] = -1
    a.scenario.metadata["name"] = "changed"
    c = NarlEnv(config)
    for env in (b, c):
        np.testing.assert_array_equal(env.graph.lane_speed, speed)
        np.testing.assert_array_equal(env.inter.dir_edge, dirs)
        assert env.scenario.metadata["name"] == "colorado_springs"


def test_grid_names():
    from narl_highway.scenario import grid_size

    assert grid_size("grid-3x12") == (3, 12)
    assert grid_size("grid-3x") is None and grid_size("colorado_springs") is None and grid_size("xgrid-1x1") is None


def test_action_shield_records_the_action_carried_out(cross):
    """action_shield='fcfs': an all-Go policy's Gos are carried out only where FCFS grants
    them, and the transitions record what was carried out (what the learner learns)."""
    from narl_highway.envs.config import ConfigError

    with pytest.raises(ConfigError, match="action_shield"):
        NarlEnv(short(cross, action_shield="psychic"))
    for shield in (None, "fcfs"):
        env = NarlEnv(short(cross, duration=300.0, action_shield=shield))
        obs, info = env.reset(seed=0)
        stops = 0
        for _ in range(400):
            m = info["action_mask"]
            obs, r, term, trunc, info = env.step(np.where(m, 1, NO_ACTION))
            stops += int((info["transitions"].action == 0).sum())
            if trunc:
                break
        assert (stops == 0) if shield is None else (stops > 0), (shield, stops)
