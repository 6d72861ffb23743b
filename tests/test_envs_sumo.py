"""The environment API on the libsumo backend (a shorter subset of the env tests)."""
from __future__ import annotations

import gymnasium as gym
import numpy as np

import narl_highway  # noqa: F401  (registers the ids)
import nets


def test_env_runs_on_sumo_backend_with_same_api(tmp_path):
    sc = nets.cross_scenario(tmp_path)
    cfg = {"scenario": sc, "backend": "sumo", "duration": 200.0, "warmup": 50.0, "rv_rate": 0.6}
    env = gym.make("narl-single-v0", config=cfg).unwrapped
    try:
        obs, info = env.reset(seed=1)
        assert obs.shape == (env.max_rvs, env.obs_dim) and obs.dtype == np.float32
        steps, closed = 0, 0
        done = False
        while not done:
            mask = info["action_mask"]
            assert set(np.flatnonzero(mask)) == set(range(int(mask.sum())))
            actions = np.full(env.max_rvs, -1)
            actions[: mask.sum()] = 1
            obs, reward, terminated, truncated, info = env.step(actions)
            closed += info["transitions"].n
            steps += 1
            done = terminated or truncated
        m = info["metrics"]
        assert m["backend"] in ("libsumo", "traci") and m["sumo_version"]
        assert m["passages"] > 0 and closed > 0
        # a second episode in the same process (libsumo closed and restarted)
        env.reset(seed=2)
    finally:
        env.close()
