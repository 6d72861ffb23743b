"""SyncNarlVectorEnv, the reference of the vector-env contract."""
import numpy as np
import pytest

import gymnasium as gym

from narl_highway.envs.vector_sync import SyncNarlVectorEnv

CFG = {"scenario": "grid-1x1", "duration": 60.0, "warmup": 20.0, "rv_rate": 0.6}


def test_one_copy_is_the_single_env_step_for_step():
    single = gym.make("narl-grid-v0", config=CFG).unwrapped
    venv = SyncNarlVectorEnv("narl-grid-v0", 1, config=CFG)
    o1, i1 = single.reset(seed=3)
    o2, i2 = venv.reset(seed=3)
    rng = np.random.default_rng(0)
    while True:
        n = int(i1["action_mask"].sum())
        np.testing.assert_array_equal(o1[:n], o2)
        np.testing.assert_array_equal(i1["rv_ids"][:n], i2["rv_ids"])
        a = rng.integers(0, 2, n)
        full = np.full(single.max_rvs, -1)
        full[:n] = a
        o1, r1, _, t1, i1 = single.step(full)
        o2, r2, _, t2, i2 = venv.step(a)
        for f1, f2 in zip(i1["transitions"], i2["transitions"]):
            np.testing.assert_array_equal(f1, f2)
        assert r2.shape == (1,) and np.isclose(r1, r2[0])
        if t1:
            assert t2.all() and i2["metrics"][0]["passages"] == i1["metrics"]["passages"]
            break


def test_copies_in_lockstep_ragged_rows_autoreset_and_seeds():
    venv = SyncNarlVectorEnv("narl-grid-v0", 3, config=CFG, demand_scales=[1.0, 0.5, 1.5])
    obs, info = venv.reset(seed=5)
    assert [e.episode_seed for e in venv.envs] == [5, 6, 7]
    rng = np.random.default_rng(1)
    seen = set()
    while True:
        assert obs.shape == (len(info["env_index"]), venv.obs_dim)
        keys = list(zip(info["env_index"].tolist(), info["rv_ids"].tolist()))
        assert keys == sorted(keys)  # rows ordered by (env_index, rv_id)
        obs, rewards, term, trunc, info = venv.step(rng.integers(0, 2, len(obs)))
        tr = info["transitions"]
        seen.update(tr.env_index.tolist())
        assert list(zip(tr.env_index.tolist(), tr.rv_id.tolist())) == sorted(zip(tr.env_index.tolist(), tr.rv_id.tolist()))
        assert rewards.shape == (3,) and not term.any()
        if trunc.any():
            assert trunc.all() and len(info["metrics"]) == 3
            break
    assert seen == {0, 1, 2}
    assert [e.episode_seed for e in venv.envs] == [8, 9, 10]  # the next episodes, reset in the same step
    with pytest.raises(ValueError, match="actions must have shape"):
        venv.step(np.zeros(len(obs) + 1, int))
    with pytest.raises(ValueError, match="demand_scales has 2 entries but num_envs is 3"):
        SyncNarlVectorEnv("narl-grid-v0", 3, config=CFG, demand_scales=[1.0, 2.0])
