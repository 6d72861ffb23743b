"""n-step windows of many RVs in many env copies, keyed by (env_index, rv_id), in arrays.

The same transitions, in the same order and to the bit, as :class:`NStepAccumulator`
fed one copy at a time with the RV id as key (a test holds it): see that module for the
semantics (full window: k = n, bootstrapped; termination: every pending start flushed,
discount 0; ``drop_all``: pending windows flushed with bootstrapping; ``clear``: forgotten).

Storage: a pool of windows (obs, action, reward, next_obs for up to n steps), a table
(env_index, rv_id) -> pool slot grown on demand, and a creation counter that gives
``drop_all`` the accumulator's order (the order in which the windows were opened). Every
operation is whole-array numpy over the rows of one vector step: no Python loop per
transition (only over the n positions of a window).
"""
from __future__ import annotations

import numpy as np

from .nstep import TransitionBatch


class VectorNStep:
    def __init__(self, n_step: int, gamma: float, obs_dim: int, num_envs: int) -> None:
        if int(n_step) < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        self.n_step, self.gamma, self.obs_dim, self.num_envs = int(n_step), float(gamma), int(obs_dim), int(num_envs)
        g = [1.0]
        for _ in range(self.n_step):
            g.append(g[-1] * self.gamma)  # the accumulator's repeated product, not gamma ** i
        self._gpow = np.asarray(g, np.float64)
        self._boot = np.asarray([self.gamma ** k for k in range(self.n_step + 1)], np.float64)  # its gamma ** k
        self._table = np.full((self.num_envs, 0), -1, np.int64)
        self._grow_pool(64)
        self._counter = 0

    def _grow_pool(self, cap: int) -> None:
        n, f = self.n_step, self.obs_dim
        old = getattr(self, "_len", None)
        new = {"_obs": np.zeros((cap, n, f), np.float32), "_act": np.zeros((cap, n), np.int64),
               "_rew": np.zeros((cap, n), np.float64), "_nobs": np.zeros((cap, n, f), np.float32),
               "_len": np.zeros(cap, np.int64), "_key": np.full((cap, 2), -1, np.int64),
               "_created": np.zeros(cap, np.int64)}
        for name, arr in new.items():
            if old is not None:
                prev = getattr(self, name)
                arr[: len(prev)] = prev
            setattr(self, name, arr)
        self._used = np.zeros(cap, bool) if old is None else np.concatenate([self._used, np.zeros(cap - len(old), bool)])

    def __len__(self) -> int:
        return int(self._len[self._used].sum())

    # ------------------------------------------------------------------------------------
    def _slots(self, env_index: np.ndarray, rv_id: np.ndarray) -> np.ndarray:
        if len(rv_id) and rv_id.max() >= self._table.shape[1]:
            width = max(int(rv_id.max()) + 1, 2 * self._table.shape[1])
            table = np.full((self.num_envs, width), -1, np.int64)
            table[:, : self._table.shape[1]] = self._table
            self._table = table
        slot = self._table[env_index, rv_id]
        new = slot < 0
        if new.any():
            k = int(new.sum())
            free = np.flatnonzero(~self._used)
            if len(free) < k:
                self._grow_pool(max(2 * len(self._used), len(self._used) + k))
                free = np.flatnonzero(~self._used)
            s = free[:k]
            slot[new] = s
            self._used[s] = True
            self._len[s] = 0
            self._key[s] = np.stack([env_index[new], rv_id[new]], 1)
            self._created[s] = self._counter + np.arange(k)
            self._counter += k
            self._table[env_index[new], rv_id[new]] = s
        return slot

    def _release(self, slots: np.ndarray) -> None:
        key = self._key[slots]
        self._table[key[:, 0], key[:, 1]] = -1
        self._used[slots] = False
        self._len[slots] = 0

    def _windows(self, slots: np.ndarray, starts: np.ndarray, ends: np.ndarray, bootstrap: np.ndarray) -> dict:
        """Transitions of the windows [start, end) of the given pool slots."""
        m = len(slots)
        ret = np.zeros(m, np.float64)
        for k in range(self.n_step):  # sequential sum, as the accumulator's loop adds
            pos = starts + k
            ok = pos < ends
            ret[ok] = ret[ok] + self._gpow[k] * self._rew[slots[ok], pos[ok]]
        length = ends - starts
        return {"agent_ids": [tuple(k) for k in self._key[slots].tolist()], "obs": self._obs[slots, starts],
                "actions": self._act[slots, starts].copy(), "rewards": ret.astype(np.float32),
                "next_obs": self._nobs[slots, ends - 1], "discounts": np.where(bootstrap, self._boot[length], 0.0).astype(np.float32),
                "dones": ~bootstrap, "n_steps": length}

    @staticmethod
    def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(row, start) pairs: row j repeated counts[j] times, start 0 .. counts[j] - 1."""
        rows = np.repeat(np.arange(len(counts)), counts)
        first = np.cumsum(counts) - counts
        return rows, np.arange(len(rows)) - first[rows]

    def _batch(self, parts: dict) -> TransitionBatch:
        return TransitionBatch(**parts)

    # ------------------------------------------------------------------------------------
    def add(self, env_index, rv_id, obs, actions, rewards, next_obs, terminated) -> TransitionBatch:
        """One vector step's closed per-RV transitions (keys unique within the call)."""
        env_index = np.asarray(env_index, np.int64).ravel()
        rv_id = np.asarray(rv_id, np.int64).ravel()
        m = len(rv_id)
        if m == 0:
            return self._empty()
        terminated = np.asarray(terminated, bool).reshape(m)
        slot = self._slots(env_index, rv_id)
        pos = self._len[slot]
        self._obs[slot, pos] = np.asarray(obs, np.float32).reshape(m, self.obs_dim)
        self._act[slot, pos] = np.asarray(actions, np.int64).reshape(m)
        self._rew[slot, pos] = np.asarray(rewards, np.float64).reshape(m)
        self._nobs[slot, pos] = np.asarray(next_obs, np.float32).reshape(m, self.obs_dim)
        length = pos + 1
        self._len[slot] = length
        full = ~terminated & (length == self.n_step)
        counts = np.where(terminated, length, full.astype(np.int64))
        rows, starts = self._expand(counts)
        out = self._windows(slot[rows], starts, length[rows], ~terminated[rows])
        if full.any():  # drop each full window's oldest step
            s = slot[full]
            self._obs[s, :-1] = self._obs[s, 1:]
            self._act[s, :-1] = self._act[s, 1:]
            self._rew[s, :-1] = self._rew[s, 1:]
            self._nobs[s, :-1] = self._nobs[s, 1:]
            self._len[s] = self.n_step - 1
        if terminated.any():
            self._release(slot[terminated])
        return self._batch(out)

    def drop_all(self) -> TransitionBatch:
        """Flush every pending window with bootstrapping (a time limit), oldest window first."""
        slots = np.flatnonzero(self._used)
        slots = slots[np.argsort(self._created[slots], kind="stable")]
        counts = self._len[slots]
        rows, starts = self._expand(counts)
        out = self._windows(slots[rows], starts, counts[rows], np.ones(len(rows), bool))
        self._release(slots)
        return self._batch(out)

    def clear(self) -> int:
        """Forget every pending window (an env reset); returns the pending steps discarded."""
        n = len(self)
        self._release(np.flatnonzero(self._used))
        return n

    def _empty(self) -> TransitionBatch:
        z = np.zeros(0, np.int64)
        return self._batch(self._windows(z, z, z + 1, np.zeros(0, bool)))


__all__ = ["VectorNStep"]
