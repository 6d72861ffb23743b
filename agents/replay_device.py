"""Prioritized replay held on the torch device (the GPU learner's buffer).

The interface of :class:`PrioritizedReplayBuffer` (``add_batch``, ``sample``,
``update_priorities``, ``len``) with every array a tensor on ``device``, so a batch is
drawn, learned and its priorities written back without a copy to the host. Sampling is
the same stratified proportional draw (one uniform per stratum of the priority mass),
done by ``searchsorted`` on the cumulative sum of the priorities: O(capacity) per batch
instead of the sum tree's O(batch log capacity), which a GPU does in microseconds for a
million slots and which removes the tree's per-level Python loop. Same distribution as
the CPU buffer, not the same draws (another generator).
"""
from __future__ import annotations

import numpy as np
import torch


class DeviceReplayBuffer:
    on_device = True

    def __init__(self, capacity: int, obs_dim: int, alpha: float = 0.5, eps: float = 1e-6, seed: int = 0,
                 device: str | torch.device = "cpu") -> None:
        if int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity, self.obs_dim, self.alpha, self.eps = int(capacity), int(obs_dim), float(alpha), float(eps)
        self.device = torch.device(device)
        d, c = self.device, self.capacity
        self.obs = torch.zeros(c, obs_dim, device=d)
        self.next_obs = torch.zeros(c, obs_dim, device=d)
        self.actions = torch.zeros(c, dtype=torch.int64, device=d)
        self.rewards = torch.zeros(c, device=d)
        self.discounts = torch.zeros(c, device=d)
        self.dones = torch.zeros(c, dtype=torch.bool, device=d)
        self.priority = torch.zeros(c, dtype=torch.float64, device=d)  # (p + eps) ** alpha; 0 = empty
        self.max_priority = torch.ones((), dtype=torch.float64, device=d)  # raw priority of new samples
        self.generator = torch.Generator(device=d)
        self.generator.manual_seed(int(seed))
        self._ptr = 0
        self._size = 0

    def __len__(self) -> int:
        return self._size

    def _t(self, x, dtype) -> torch.Tensor:
        if isinstance(x, torch.Tensor):
            return x.to(self.device, dtype)
        return torch.as_tensor(np.asarray(x), dtype=dtype, device=self.device)

    def add_batch(self, obs, actions, rewards, next_obs, discounts, dones, next_action_mask=None) -> torch.Tensor:
        if next_action_mask is not None:
            raise ValueError("DeviceReplayBuffer does not store next-action masks")
        obs = self._t(obs, torch.float32).reshape(-1, self.obs_dim)
        m = obs.shape[0]
        if m == 0:
            return torch.zeros(0, dtype=torch.int64, device=self.device)
        keep = slice(max(0, m - self.capacity), m)  # more than the capacity: keep the newest
        obs = obs[keep]
        m = obs.shape[0]
        idx = (self._ptr + torch.arange(m, device=self.device)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = self._t(next_obs, torch.float32).reshape(-1, self.obs_dim)[keep]
        self.actions[idx] = self._t(actions, torch.int64).reshape(-1)[keep]
        self.rewards[idx] = self._t(rewards, torch.float32).reshape(-1)[keep]
        self.discounts[idx] = self._t(discounts, torch.float32).reshape(-1)[keep]
        self.dones[idx] = self._t(dones, torch.bool).reshape(-1)[keep]
        self.priority[idx] = self.max_priority ** self.alpha
        self._ptr = (self._ptr + m) % self.capacity
        self._size = min(self._size + m, self.capacity)
        return idx

    def sample(self, batch_size: int, beta: float = 0.4) -> dict[str, torch.Tensor]:
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        p = self.priority[: self._size]
        cum = torch.cumsum(p, 0)
        total = cum[-1]
        u = (torch.arange(batch_size, device=self.device, dtype=torch.float64)
             + torch.rand(batch_size, generator=self.generator, device=self.device, dtype=torch.float64))
        idx = torch.searchsorted(cum, u * (total / batch_size), right=True).clamp_max(self._size - 1)
        prob = p[idx] / total
        p_min = p.min() / total
        weights = (prob / p_min) ** (-beta)
        return {"obs": self.obs[idx], "actions": self.actions[idx], "rewards": self.rewards[idx],
                "next_obs": self.next_obs[idx], "discounts": self.discounts[idx], "dones": self.dones[idx],
                "indices": idx, "weights": weights.float(), "probabilities": prob}

    def update_priorities(self, indices, priorities) -> None:
        idx = self._t(indices, torch.int64).reshape(-1)
        pr = self._t(priorities, torch.float64).reshape(-1) + self.eps
        self.priority[idx] = pr ** self.alpha
        self.max_priority = torch.maximum(self.max_priority, pr.max())


__all__ = ["DeviceReplayBuffer"]
