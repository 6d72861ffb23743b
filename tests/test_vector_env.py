"""The vector env (envs/vector.py): per copy, what B single envs give with the same seeds
and actions; lockstep idle skipping; SAME_STEP autoreset; action checks; spaces."""
from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import narl_highway  # noqa: F401 - registers the ids
from narl_highway.envs.base import Transitions
from narl_highway.envs.registration import ENV_ENTRY_POINTS
from narl_highway.envs.vector import NarlVectorEnv

GRID = {"grid": {"rows": 2, "cols": 2}, "warmup": 30.0}
RATES, SCALES = [0.6, 0.4, 1.0], [1.0, 1.3, 0.8]


@pytest.fixture(scope="module", autouse=True)
def _grid_available():
    from narl_highway.envs.base import resolve_scenario

    try:
        resolve_scenario("grid-2x2")
    except Exception as exc:  # noqa: BLE001 - built with SUMO's netgenerate on first use
        pytest.skip(f"grid-2x2 unavailable: {type(exc).__name__}: {exc}")


def _make(config, B=3, **kw):
    return gym.make_vec("narl-grid-v0", num_envs=B, vectorization_mode="vector_entry_point", config=config,
                        rv_rates=RATES[:B], demand_scales=SCALES[:B], **kw)


def _singles(config, B=3):
    return [gym.make("narl-grid-v0", config=dict(config, rv_rate=RATES[b], demand_scale=SCALES[b])).unwrapped
            for b in range(B)]


class Actions:
    """Random Stop/Go from a seeded generator, looked up by (copy, time, RV): the same
    decisions whichever env asks and whenever it steps."""

    def __init__(self, B, seed=11):
        self.table = np.random.default_rng(seed).integers(0, 2, size=(B, 2000, 4000))

    def __call__(self, env, rv, t):
        return self.table[env, int(round(t)), rv]


def _rows(obs, info, b):
    m = info["env_index"] == b
    return obs[m], info["rv_ids"][m]


def _concat(parts):
    return Transitions(*[np.concatenate([getattr(p, f) for p in parts]) for f in Transitions._fields])


def _run(config, B=3, seed=3):
    """Step a vector env and B single envs side by side; a single env steps when the vector
    env steps at its time. Checks the rows at every step; returns what to compare."""
    venv, singles, pick = _make(config, B), _singles(config, B), Actions(B)
    obs, info = venv.reset(seed=seed)
    sing = [s.reset(seed=seed + b) for b, s in enumerate(singles)]
    vtr, strs, rewards, times = [], [[] for _ in range(B)], [], []
    while True:
        t = info["time"]
        times.append(t)
        for b, s in enumerate(singles):
            o, r = _rows(obs, info, b)
            if s.engine.time == t:
                n = sing[b][1]["action_mask"].sum()
                assert np.array_equal(r, sing[b][1]["rv_ids"][:n]) and np.array_equal(o, sing[b][0][:n])
            else:  # that single env skipped ahead: the copy has no row now
                assert s.engine.time > t and len(r) == 0
        a = np.array([pick(e, r, t) for e, r in zip(info["env_index"], info["rv_ids"])], np.int64)
        obs, rew, term, trunc, info = venv.step(a)
        assert rew.dtype == np.float32 and rew.shape == (B,) and not term.any()
        vtr.append(info["transitions"])
        key = info["transitions"].env_index * 10**9 + info["transitions"].rv_id
        assert np.all(np.diff(key) > 0)  # sorted by (env, RV)
        srew = np.zeros(B, np.float32)
        for b, s in enumerate(singles):
            if s.engine.time == t and not s._done:
                si = sing[b][1]
                n = si["action_mask"].sum()
                sa = np.zeros(s.max_rvs, np.int64)
                sa[:n] = [pick(b, r, t) for r in si["rv_ids"][:n]]
                o, r, _, _, si = s.step(sa)
                sing[b] = (o, si)
                strs[b].append(si["transitions"])
                srew[b] = r
        rewards.append((rew, srew))
        if trunc.all():
            return venv, singles, info, _concat(vtr), [_concat(x) for x in strs], rewards, times
        assert len(obs) > 0 or not config.get("skip_idle", True) or info["time"] >= config["duration"]


def _same_metrics(got, want):
    assert got.keys() == want.keys()
    for k in want:
        assert np.array_equal(np.asarray(got[k]), np.asarray(want[k]), equal_nan=True), k


def test_vector_env_equals_single_envs_per_copy():
    config = dict(GRID, duration=150.0, skip_idle=False)
    venv, singles, info, vtr, strs, rewards, _ = _run(config)
    for b, s in enumerate(singles):
        _same_metrics(info["metrics"][b], s.engine.metrics.summary())
        mine = vtr.select(vtr.env_index == b)
        assert mine.n == strs[b].n > 0
        for f in Transitions._fields:
            want = getattr(strs[b], f) if f != "env_index" else np.full(mine.n, b)
            assert np.array_equal(getattr(mine, f), want), f
    for rew, srew in rewards:
        assert np.array_equal(rew, srew)
    assert vtr.env_index.dtype == np.int64
    assert info["metrics"][0]["passages"] > 0


def test_lockstep_skips_idle_time_only_while_no_copy_awaits():
    config = dict(GRID, duration=150.0, skip_idle=True)
    venv, singles, info, vtr, strs, _, times = _run(config)
    # the vector env decides exactly at the union of the copies' decision times
    single_times = set()
    for s, tr in zip(singles, strs):
        single_times |= set(np.round(tr.decision_time, 6).tolist())
    assert set(np.round(vtr.decision_time, 6).tolist()) == single_times
    assert len(times) < int(config["duration"])  # idle time was skipped
    for b, s in enumerate(singles):
        _same_metrics(info["metrics"][b], s.engine.metrics.summary())
        mine = vtr.select(vtr.env_index == b)
        # the same decisions (rows, actions, decision rewards); closing may come earlier
        assert np.array_equal(np.sort(mine.decision_time), np.sort(strs[b].decision_time))
        assert np.array_equal(np.sort(mine.r_local), np.sort(strs[b].r_local))


def test_same_step_autoreset():
    config = dict(GRID, duration=40.0, warmup=10.0)
    venv, pick = _make(config, 2), Actions(2)
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP
    obs, info = venv.reset(seed=9)
    first_seeds = venv.episode_seeds.copy()
    assert first_seeds.tolist() == [9, 10]
    while True:
        a = np.array([pick(e, r, info["time"]) for e, r in zip(info["env_index"], info["rv_ids"])], np.int64)
        obs, rew, term, trunc, info = venv.step(a)
        if trunc.any():
            break
    assert trunc.all() and len(info["metrics"]) == 2
    assert info["transitions"].truncated.any()
    seeds = venv.episode_seeds
    assert seeds.tolist() == [11, 12]  # episode k of copy i: seed + k * B + i, as SyncNarlVectorEnv
    # the returned rows are the first decision step of the next episodes
    for b, s in enumerate(_singles(config, 2)):
        so, si = s.reset(seed=int(seeds[b]))
        o, r = _rows(obs, info, b)
        if s.engine.time == info["time"]:
            n = si["action_mask"].sum()
            assert np.array_equal(r, si["rv_ids"][:n]) and np.array_equal(o, so[:n])
        else:
            assert len(r) == 0
    assert info["time"] < config["duration"]
    # the next episode runs on
    obs, rew, term, trunc, info = venv.step(np.ones(len(obs), np.int64))
    assert not trunc.any()


def test_bad_actions_rejected():
    venv = _make(dict(GRID, duration=60.0), 2)
    obs, info = venv.reset(seed=0)
    m = len(obs)
    assert m > 0
    with pytest.raises(ValueError, match=rf"shape \({m},\)"):
        venv.step(np.ones(m + 1, np.int64))
    with pytest.raises(ValueError, match="0 \\(Stop\\) or 1 \\(Go\\)"):
        venv.step(np.full(m, 2))
    with pytest.raises(ValueError, match="0 \\(Stop\\) or 1 \\(Go\\)"):
        venv.step(np.full(m, -1))
    with pytest.raises(ValueError, match="integers"):
        venv.step(np.full(m, 0.5))
    venv.step(np.ones(m, np.float64))  # integral floats are accepted, as in the single env
    with pytest.raises(ValueError, match="one value per copy"):
        gym.make_vec(
            "narl-grid-v0", num_envs=2, vectorization_mode="vector_entry_point", config=GRID, rv_rates=[0.5])
    with pytest.raises(ValueError, match="rv_rate"):
        gym.make_vec("narl-grid-v0", num_envs=2, vectorization_mode="vector_entry_point", config=GRID,
                     rv_rates=[0.5, 1.5])
    with pytest.raises(ValueError, match="num_envs"):
        gym.make_vec("narl-grid-v0", num_envs=0, vectorization_mode="vector_entry_point", config=GRID)
    with pytest.raises(ValueError, match="light engine only"):
        gym.make_vec("narl-grid-v0", num_envs=2, vectorization_mode="vector_entry_point",
                     config=dict(GRID, backend="sumo"))
    with pytest.raises(ValueError, match="one int or a list|list of 2"):
        venv.reset(seed=[1, 2, 3])


def test_spaces_describe_one_row():
    venv = _make(dict(GRID, duration=60.0), 2)
    obs, info = venv.reset(seed=1)
    F = venv.single_observation_space.shape[0]
    assert obs.dtype == np.float32 and obs.shape[1] == F
    assert all(venv.single_observation_space.contains(row) for row in obs)
    assert venv.single_action_space == gym.spaces.Discrete(2)
    assert venv.observation_space.contains(obs)
    assert info["env_index"].dtype == np.int64 and info["rv_ids"].dtype == np.int64
    assert np.all(np.diff(info["env_index"] * 10**9 + info["rv_ids"]) > 0)  # ordered by (env, RV)


@pytest.mark.parametrize("env_id", sorted(ENV_ENTRY_POINTS))
def test_make_vec_gives_the_batched_env_for_every_id(env_id, cross):
    config = {"duration": 20.0, "warmup": 0.0}
    if env_id == "narl-single-v0":
        config["scenario"] = cross
    elif env_id == "narl-grid-v0":
        config["grid"] = {"rows": 2, "cols": 2}
    try:
        venv = gym.make_vec(env_id, num_envs=2, vectorization_mode="vector_entry_point", config=config)
    except FileNotFoundError as exc:
        pytest.skip(f"{env_id}: scenario data not built: {exc}")
    assert isinstance(venv, NarlVectorEnv) and venv.num_envs == 2
    obs, info = venv.reset(seed=0)
    assert obs.shape[1] == venv.single_observation_space.shape[0]


def test_single_env_transitions_have_env_index_zero():
    env = gym.make("narl-grid-v0", config=dict(GRID, duration=60.0)).unwrapped
    obs, info = env.reset(seed=0)
    assert info["transitions"].env_index.dtype == np.int64
    seen = 0
    while True:
        obs, r, term, trunc, info = env.step(np.ones(env.max_rvs, np.int64))
        tr = info["transitions"]
        assert tr.env_index.dtype == np.int64 and not tr.env_index.any()
        seen += tr.n
        if trunc:
            break
    assert seen > 0


def test_bench_simulation_table():
    from narl_highway.envs.bench_vector import bench_simulation, format_table

    rows = bench_simulation("grid-2x2", (1, 2), duration=40.0, warmup=10.0, actions="go")
    assert [r["B"] for r in rows] == [1, 2] and rows[0]["decision_steps_ratio"] == 1.0
    assert all(r["steps"] > 0 and r["transitions"] > 0 and r["cpu_seconds"] > 0 for r in rows)
    table = format_table(rows)
    assert "decision steps/s" in table and "RV transitions/s" in table and len(table.splitlines()) == 4
    with pytest.raises(ValueError, match="actions"):
        bench_simulation("grid-2x2", (1,), duration=40.0, actions="stop")
    with pytest.raises(ValueError, match="batch sizes"):
        bench_simulation("grid-2x2", (0,), duration=40.0)


def test_action_shield_in_the_batched_env():
    """action_shield='fcfs' in the batched vector env too: an all-Go answer is carried out
    as Stop where FCFS would not grant it, and the transitions record that."""
    stops = {}
    for shield in (None, "fcfs"):
        v = gym.make_vec("narl-grid-v0", num_envs=2, vectorization_mode="vector_entry_point",
                         config={"scenario": "grid-1x1", "duration": 200.0, "warmup": 20.0, "action_shield": shield,
                                 "demand_scale": 2.0})
        obs, info = v.reset(seed=0)
        stops[shield] = 0
        for _ in range(150):
            obs, r, te, tr, info = v.step(np.ones(obs.shape[0], np.int64))
            stops[shield] += int((info["transitions"].action == 0).sum())
    assert stops[None] == 0 and stops["fcfs"] > 100, stops
