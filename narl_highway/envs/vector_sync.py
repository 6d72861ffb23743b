"""SyncNarlVectorEnv: the ragged vector-env contract by B single NarlEnvs in lockstep.

The reference implementation of the vector env contract (the batched engine's vector env,
:mod:`narl_highway.envs.vector`, is tested against it) and the fallback for settings the
batched engine does not cover (the SUMO backend, a scenario object per copy). B copies
of one scenario run in this process one after the other; nothing is shared but the
compiled scenario.

    venv = SyncNarlVectorEnv(env_id, num_envs=B, config={...}, demand_scales=None, rv_rates=None)
    obs, info = venv.reset(seed=s)          # copy i gets seed s + i (or seed=[s0, s1, ...])
    # obs float32 [M, F]: one row per awaiting RV over all copies, ordered by (env_index, rv_id)
    # info["env_index"], info["rv_ids"]: int64 [M]
    obs, rewards, terminations, truncations, info = venv.step(actions)   # actions int [M]
    # rewards float32 [B]; terminations, truncations bool [B]
    # info["transitions"]: Transitions over all copies sorted by (env_index, rv_id)

**Lockstep.** One vector step is one decision step of every copy. With B > 1 the copies
are built with ``skip_idle`` off and the vector env skips idle time itself, one decision
interval at a time for all copies, only while no copy has an awaiting RV (transitions
closed during the skipped intervals are reported with the step's). With B = 1 the copy
skips its own idle time, so B = 1 is the single env, step for step.

**Autoreset** (SAME_STEP): every copy has the same duration, so all end at the same step.
There ``info["metrics"]`` is the list of the B episodes' summaries, ``info["transitions"]``
holds the ended episodes' last transitions, and the returned obs are the first decision
step of the next episodes. Seeds continue the sequence of ``reset(seed=s)``: the k-th
episode (k = 0 at reset) of copy i has seed ``s + k * B + i``, so B = 1 has the single
trainer's ``s + episodes``.
"""
from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .base import NO_ACTION, Transitions


def concat_transitions(parts: list[Transitions], obs_dim: int) -> Transitions:
    """One Transitions of several (field by field); empty parts are skipped."""
    parts = [p for p in parts if p.n]
    if not parts:
        return Transitions.empty(obs_dim)
    if len(parts) == 1:
        return parts[0]
    return Transitions(*(np.concatenate(fields) for fields in zip(*parts)))


class SyncNarlVectorEnv(gym.vector.VectorEnv):
    """B single NarlEnvs stepped in lockstep (the module doc is the contract)."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, env_id: str, num_envs: int, config: dict | None = None, demand_scales=None, rv_rates=None):
        from .registration import register_envs

        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs!r}")
        register_envs()
        self.num_envs = int(num_envs)
        config = dict(config or {})
        demand_scales = self._per_copy("demand_scales", demand_scales)
        rv_rates = self._per_copy("rv_rates", rv_rates)
        self.envs = []
        for i in range(self.num_envs):
            c = dict(config)
            if demand_scales is not None:
                c["demand_scale"] = float(demand_scales[i])
            if rv_rates is not None:
                c["rv_rate"] = float(rv_rates[i])
            if self.num_envs > 1:
                c["skip_idle"] = False  # the vector env skips idle time for all copies at once
            self.envs.append(gym.make(env_id, config=c).unwrapped)
        first = self.envs[0]
        self._skip = bool(merged_skip_idle(first, config)) and self.num_envs > 1
        self.obs_dim = int(first.obs_dim)
        self.single_observation_space = spaces.Box(-np.inf, np.inf, (self.obs_dim,), np.float32)  # one row
        self.single_action_space = spaces.Discrete(2)
        self.observation_space = self.single_observation_space  # ragged: [M, F] rows, M varies
        self.action_space = self.single_action_space
        self._seed0: int | list[int] | None = None
        self._episode = 0
        self._rows: list[np.ndarray] = [np.zeros(0, np.int64)] * self.num_envs  # per copy: awaiting RV ids

    def _per_copy(self, name: str, values):
        if values is None:
            return None
        values = list(values)
        if len(values) != self.num_envs:
            raise ValueError(f"{name} has {len(values)} entries but num_envs is {self.num_envs}")
        return values

    # ------------------------------------------------------------------------------------
    @property
    def template(self):
        """One copy's env (the config, scenario and observation layout every copy shares),
        as :class:`~narl_highway.envs.vector.NarlVectorEnv` has it."""
        return self.envs[0]

    def _seeds(self) -> list[int]:
        k, b = self._episode, self.num_envs
        if isinstance(self._seed0, list):
            return [s + k * b for s in self._seed0]
        return [int(self._seed0) + k * b + i for i in range(b)]

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            if isinstance(seed, (list, tuple, np.ndarray)):
                seed = [int(s) for s in self._per_copy("seed", seed)]
            self._seed0, self._episode = seed, 0
        elif self._seed0 is None:
            self._seed0, self._episode = int(self.envs[0].config["seed"]), 0
        else:
            self._episode += 1  # no seed: the next episodes of the sequence
        return self._reset_all(options)

    def _reset_all(self, options=None):
        for env, s in zip(self.envs, self._seeds()):
            env.reset(seed=s, options=options)
        self._read_rows()
        self._skip_idle([], np.zeros(self.num_envs, np.float64))  # no decision is open: nothing closes
        return self._gather(Transitions.empty(self.obs_dim))

    def step(self, actions):
        actions = np.asarray(actions)
        m = sum(len(r) for r in self._rows)
        if actions.shape != (m,):
            raise ValueError(f"actions must have shape ({m},), one per observation row of the last step, "
                             f"got {actions.shape}")
        parts: list[Transitions] = []
        reward = np.zeros(self.num_envs, np.float64)
        start = 0
        truncated = False
        metrics = []
        for i, env in enumerate(self.envs):
            n = len(self._rows[i])
            a = np.full(env.max_rvs, NO_ACTION, np.int64)
            a[:n] = actions[start:start + n]
            start += n
            truncated = self._step_copy(i, a, parts, reward, metrics) or truncated
        if not truncated:
            truncated = self._skip_idle(parts, reward, metrics)
        closed = concat_transitions(parts, self.obs_dim)
        if truncated:
            self._episode += 1
            obs, info = self._reset_all()
            info["metrics"] = metrics
        else:
            obs, info = self._gather(closed)
        info["transitions"] = closed
        info["rv_terminated"] = closed.select(closed.terminated)
        trunc = np.full(self.num_envs, truncated)
        return obs, reward.astype(np.float32), np.zeros(self.num_envs, bool), trunc, info

    def _step_copy(self, i: int, action, parts, reward, metrics=None) -> bool:
        obs, r, _, truncated, info = self.envs[i].step(action)
        tr = info["transitions"]
        if tr.n:
            parts.append(tr._replace(env_index=np.full(tr.n, i, np.int64)))
        reward[i] += r
        self._rows[i] = info["rv_ids"][: int(info["action_mask"].sum())].copy()
        if truncated and metrics is not None:
            metrics.append(info["metrics"])
        return bool(truncated)

    def _read_rows(self) -> None:
        for i, env in enumerate(self.envs):
            self._rows[i] = env._slot_rv[: env._n_slots].copy()

    def _skip_idle(self, parts, reward, metrics=None) -> bool:
        """B > 1: step every copy one decision interval at a time while no copy has an awaiting RV."""
        truncated = False
        while self._skip and not truncated and sum(len(r) for r in self._rows) == 0 and self._has_rvs():
            for i, env in enumerate(self.envs):
                truncated = self._step_copy(i, np.full(env.max_rvs, NO_ACTION, np.int64), parts, reward,
                                            metrics) or truncated
        return truncated

    def _has_rvs(self) -> bool:
        return any(env._has_rvs and env._rv_mode for env in self.envs)

    def _gather(self, closed: Transitions):
        self._read_rows()
        rows, env_index = [], []
        for i, env in enumerate(self.envs):  # each copy's rows are in increasing RV id already
            rows.append(env._slot_rows["obs"][: env._n_slots])
            env_index.append(np.full(env._n_slots, i, np.int64))
        rv_ids = list(self._rows)
        obs = np.concatenate(rows).astype(np.float32, copy=False).reshape(-1, self.obs_dim)
        info = {"env_index": np.concatenate(env_index), "rv_ids": np.concatenate(rv_ids).astype(np.int64),
                "transitions": closed, "rv_terminated": closed.select(closed.terminated)}
        return obs, info

    def close(self, **kwargs) -> None:
        for env in getattr(self, "envs", ()):  # () when __init__ failed before making them
            env.close()


def merged_skip_idle(env, config: dict) -> bool:
    """The skip_idle the caller asked for (the copies of B > 1 run with it off)."""
    return bool(config.get("skip_idle", type(env).default_config()["skip_idle"]))


__all__ = ["SyncNarlVectorEnv", "concat_transitions"]
