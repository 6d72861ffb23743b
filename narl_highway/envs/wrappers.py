"""A single-agent view of the batched environment.

:class:`SingleAgentEnv` is one centralized agent whose action is the joint Stop/Go vector
of every row: ``action_space = MultiDiscrete([2] * max_rvs)``, the batched env's own space
(which also passes ``check_env`` itself); actions in rows that hold no awaiting RV are
ignored (replaced by -1 before the batched env sees them). The
observation, reward (the sum over closed per-RV transitions), termination, truncation
and info are those of the batched env.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .base import NO_ACTION, NarlEnv


class SingleAgentEnv(gym.Env):
    def __init__(self, env: gym.Env | None = None, config: dict | None = None, render_mode: str | None = None,
                 env_id: str | None = None):
        super().__init__()
        if env is None:
            env = gym.make(env_id, config=config, render_mode=render_mode) if env_id else NarlEnv(config, render_mode)
        self.env = env
        inner = env.unwrapped
        if not isinstance(inner, NarlEnv):
            raise TypeError(f"SingleAgentEnv wraps a NarlEnv, got {type(inner).__name__}")
        self.inner = inner
        self.metadata = inner.metadata
        self.spec = getattr(env, "spec", None)  # lets check_env run its spec-based determinism and render checks
        self.render_mode = inner.render_mode
        self.observation_space = inner.observation_space
        self.action_space = spaces.MultiDiscrete(np.full(inner.max_rvs, 2))
        self._mask = np.zeros(inner.max_rvs, bool)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, info = self.env.reset(seed=seed, options=options)
        self._mask = info["action_mask"]
        return obs, info

    def step(self, action):
        a = np.asarray(action).astype(np.int64).reshape(-1)
        if a.shape != self._mask.shape:
            raise ValueError(f"actions must have shape {self._mask.shape}, got {np.asarray(action).shape}")
        obs, reward, terminated, truncated, info = self.env.step(np.where(self._mask, a, NO_ACTION))
        self._mask = info["action_mask"]
        return obs, reward, terminated, truncated, info

    def render(self):
        return self.env.render()

    def close(self):
        self.env.close()
