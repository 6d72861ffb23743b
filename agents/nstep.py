"""Per-agent n-step return accumulators for many RVs stepping in one environment.

Every RV keeps its own window of its last (<= n) decisions, keyed by a *stable* agent
id (any hashable: int or str). ``add`` takes one batched step of many agents and emits
the transitions that became complete:

    (obs_t, a_t, R = sum_{i<k} gamma^i r_{t+i}, obs_{t+k}, discount, done)

* an agent with n pending steps emits its oldest: k = n, discount = gamma^n;
* an agent that *terminates* (an RV's episode ends when it enters the junction)
  flushes every pending start t with the shorter k, discount = 0, done = True; a later
  step of the same id starts a fresh window (the RV's next intersection);
* ``drop(ids)``: an agent vanished without terminating (left the network, episode
  truncated, ...). Choice: this is *truncation*, not termination, so the shorter
  windows are emitted **with bootstrapping** (discount = gamma^k, done = False): the
  value of the last observation is still the right continuation estimate;
* ``clear()`` (call it on environment reset) drops every partial window *without*
  emitting, so a transition that straddles a reset is never stored.

Discounting counts an agent's decisions (one per ``add`` in which it appears), not
simulated seconds.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Hashable, Iterable

import numpy as np


@dataclass
class TransitionBatch:
    """m emitted n-step transitions (numpy arrays with leading dimension m)."""

    agent_ids: list
    obs: np.ndarray  # float32 [m, obs_dim]
    actions: np.ndarray  # int64 [m]
    rewards: np.ndarray  # float32 [m]  n-step return
    next_obs: np.ndarray  # float32 [m, obs_dim]
    discounts: np.ndarray  # float32 [m]  gamma^k, 0 if terminated
    dones: np.ndarray  # bool [m]
    n_steps: np.ndarray  # int64 [m]  k, the number of rewards summed
    next_action_mask: np.ndarray | None = None  # bool [m, n_actions]

    def __len__(self) -> int:
        return int(self.actions.shape[0])

    def replay_kwargs(self) -> dict:
        """Keyword arguments of ``PrioritizedReplayBuffer.add_batch``."""
        kw = dict(
            obs=self.obs,
            actions=self.actions,
            rewards=self.rewards,
            next_obs=self.next_obs,
            discounts=self.discounts,
            dones=self.dones,
        )
        if self.next_action_mask is not None:
            kw["next_action_mask"] = self.next_action_mask
        return kw


class NStepAccumulator:
    def __init__(self, n_step: int, gamma: float, obs_dim: int, n_actions: int | None = None) -> None:
        """``n_actions`` given: also carry the action mask of each step's next
        observation (emitted as ``next_action_mask`` of the window's last step)."""
        if int(n_step) < 1:
            raise ValueError(f"n_step must be >= 1, got {n_step}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        self.n_step = int(n_step)
        self.gamma = float(gamma)
        self.obs_dim = int(obs_dim)
        self.n_actions = None if n_actions is None else int(n_actions)
        # agent id -> deque of (obs, action, reward, next_obs, next_mask)
        self._windows: dict[Hashable, deque] = {}
        self._out: list[tuple] = []

    # ----------------------------------------------------------------------------------
    @property
    def active_ids(self) -> list:
        """Ids with pending (not yet emitted) steps."""
        return list(self._windows)

    def pending(self, agent_id: Hashable) -> int:
        """Number of pending steps of ``agent_id`` (0 if unknown)."""
        w = self._windows.get(agent_id)
        return 0 if w is None else len(w)

    def __len__(self) -> int:
        return sum(len(w) for w in self._windows.values())

    # ----------------------------------------------------------------------------------
    def _emit(self, aid: Hashable, steps: list, bootstrap: bool) -> None:
        """Queue the transition starting at steps[0] and ending after steps[-1]."""
        ret = 0.0
        g = 1.0
        for s in steps:
            ret += g * float(s[2])
            g *= self.gamma
        k = len(steps)
        first, last = steps[0], steps[-1]
        discount = self.gamma**k if bootstrap else 0.0
        self._out.append((aid, first[0], first[1], ret, last[3], discount, not bootstrap, k, last[4]))

    def _flush(self, aid: Hashable, bootstrap: bool) -> None:
        steps = list(self._windows.pop(aid))
        for start in range(len(steps)):
            self._emit(aid, steps[start:], bootstrap)

    def _collect(self) -> TransitionBatch:
        out, self._out = self._out, []
        m = len(out)
        mask = None
        if self.n_actions is not None:
            mask = np.ones((m, self.n_actions), dtype=bool)
            for j, t in enumerate(out):
                mask[j] = t[8]
        return TransitionBatch(
            agent_ids=[t[0] for t in out],
            obs=np.asarray([t[1] for t in out], dtype=np.float32).reshape(m, self.obs_dim),
            actions=np.asarray([t[2] for t in out], dtype=np.int64).reshape(m),
            rewards=np.asarray([t[3] for t in out], dtype=np.float32).reshape(m),
            next_obs=np.asarray([t[4] for t in out], dtype=np.float32).reshape(m, self.obs_dim),
            discounts=np.asarray([t[5] for t in out], dtype=np.float32).reshape(m),
            dones=np.asarray([t[6] for t in out], dtype=bool).reshape(m),
            n_steps=np.asarray([t[7] for t in out], dtype=np.int64).reshape(m),
            next_action_mask=mask,
        )

    # ----------------------------------------------------------------------------------
    def add(
        self,
        agent_ids,
        obs,
        actions,
        rewards,
        next_obs,
        terminated,
        next_action_mask=None,
    ) -> TransitionBatch:
        """One step of m agents (ids unique within the call); returns the completed
        transitions (possibly empty)."""
        ids = list(agent_ids)
        m = len(ids)
        if len(set(ids)) != m:
            raise ValueError("agent_ids must be unique within one add() call")
        obs = np.asarray(obs, dtype=np.float32).reshape(m, self.obs_dim)
        next_obs = np.asarray(next_obs, dtype=np.float32).reshape(m, self.obs_dim)
        actions = np.asarray(actions, dtype=np.int64).reshape(m)
        rewards = np.asarray(rewards, dtype=np.float64).reshape(m)
        terminated = np.asarray(terminated, dtype=bool).reshape(m)
        if self.n_actions is None:
            if next_action_mask is not None:
                raise ValueError("next_action_mask given but the accumulator has no n_actions")
            masks = None
        else:
            masks = (
                np.ones((m, self.n_actions), dtype=bool)
                if next_action_mask is None
                else np.asarray(next_action_mask, dtype=bool).reshape(m, self.n_actions)
            )
        for j, aid in enumerate(ids):
            window = self._windows.setdefault(aid, deque())
            window.append((obs[j].copy(), int(actions[j]), float(rewards[j]), next_obs[j].copy(),
                           None if masks is None else masks[j].copy()))
            if terminated[j]:
                self._flush(aid, bootstrap=False)
            elif len(window) == self.n_step:
                self._emit(aid, list(window), bootstrap=True)
                window.popleft()
        return self._collect()

    def drop(self, agent_ids: Hashable | Iterable[Hashable]) -> TransitionBatch:
        """Agents that vanished without terminating: emit their pending windows with
        bootstrapping (truncation). Unknown ids are ignored. A single id (int or str)
        or an iterable of ids."""
        if isinstance(agent_ids, (str, bytes, int, np.integer)) or not isinstance(agent_ids, Iterable):
            agent_ids = [agent_ids]
        for aid in agent_ids:
            if aid in self._windows:
                self._flush(aid, bootstrap=True)
        return self._collect()

    def drop_all(self) -> TransitionBatch:
        """``drop`` every active agent (e.g. at a time-limit truncation when the
        truncated windows should be kept)."""
        return self.drop(list(self._windows))

    def clear(self) -> int:
        """Forget every partial window without emitting (call on env reset); returns the
        number of pending steps discarded."""
        n = len(self)
        self._windows.clear()
        self._out.clear()
        return n


__all__ = ["NStepAccumulator", "TransitionBatch"]
