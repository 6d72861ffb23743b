"""Proportional prioritized experience replay (Schaul et al. 2016) with preallocated
numpy storage.

Each stored transition is an n-step sample (see ``nstep.py``):

    obs        float32 [cap, obs_dim]   observation at the decision
    action     int64   [cap]
    reward     float32 [cap]            n-step return  sum_i gamma^i r_{t+i}
    next_obs   float32 [cap, obs_dim]   observation k <= n decisions later
    discount   float32 [cap]            gamma^k actually used, 0 if the episode terminated
    done       bool    [cap]            terminated inside the window (diagnostics)
    next_action_mask bool [cap, n_actions]  (optional) legal actions at next_obs

Sampling: P(i) = p_i^alpha / sum_j p_j^alpha, drawn *stratified* (the batch splits
[0, total) into ``batch_size`` equal segments and draws one prefix sum uniformly in
each; the expected count of every index is still batch_size * P(i)). Importance
weights are w_i = (N P(i))^-beta / max_j (N P(j))^-beta = (P(i) / P_min)^-beta.
New transitions get the largest priority seen so far.
"""

from __future__ import annotations

import numpy as np

from .segment_tree import MinSegmentTree, SumSegmentTree


def linear_beta(progress: float, beta0: float = 0.4, beta_final: float = 1.0) -> float:
    """PER importance exponent annealed linearly from ``beta0`` (progress 0) to
    ``beta_final`` (progress >= 1); ``progress`` is the fraction of training done."""
    p = min(max(float(progress), 0.0), 1.0)
    return float(beta0 + p * (beta_final - beta0))


def beta_by_step(step: int, total_steps: int, beta0: float = 0.4, beta_final: float = 1.0) -> float:
    """``linear_beta`` for ``step`` of ``total_steps`` (e.g. env steps of the run)."""
    return linear_beta(step / max(int(total_steps), 1), beta0, beta_final)


class PrioritizedReplayBuffer:
    """Ring buffer of n-step transitions with proportional prioritized sampling."""

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        n_actions: int | None = None,
        *,
        store_next_action_mask: bool = False,
        alpha: float = 0.5,
        eps: float = 1e-6,
        seed: int | None = 0,
        rng: np.random.Generator | None = None,
    ) -> None:
        if int(capacity) < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if int(obs_dim) < 1:
            raise ValueError(f"obs_dim must be >= 1, got {obs_dim}")
        if store_next_action_mask and (n_actions is None or int(n_actions) < 1):
            raise ValueError("store_next_action_mask=True needs n_actions >= 1")
        if alpha < 0:
            raise ValueError(f"alpha must be >= 0, got {alpha}")
        if eps <= 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.capacity = int(capacity)
        self.obs_dim = int(obs_dim)
        self.n_actions = None if n_actions is None else int(n_actions)
        self.alpha = float(alpha)
        self.eps = float(eps)
        self.rng = rng if rng is not None else np.random.default_rng(seed)

        cap = self.capacity
        self.obs = np.zeros((cap, self.obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((cap, self.obs_dim), dtype=np.float32)
        self.actions = np.zeros(cap, dtype=np.int64)
        self.rewards = np.zeros(cap, dtype=np.float32)
        self.discounts = np.zeros(cap, dtype=np.float32)
        self.dones = np.zeros(cap, dtype=bool)
        self.next_action_mask = (
            np.ones((cap, self.n_actions), dtype=bool) if store_next_action_mask else None
        )

        self._sum = SumSegmentTree(cap)
        self._min = MinSegmentTree(cap)
        self._ptr = 0  # next slot to write
        self._size = 0
        self.max_priority = 1.0  # raw priority (before ** alpha) given to new samples

    def __len__(self) -> int:
        return self._size

    # ----------------------------------------------------------------------------------
    def add_batch(
        self,
        obs,
        actions,
        rewards,
        next_obs,
        discounts,
        dones,
        next_action_mask=None,
    ) -> np.ndarray:
        """Append m transitions (arrays with leading dimension m); returns their slots.

        If m exceeds the capacity only the last ``capacity`` are kept."""
        obs = np.asarray(obs, dtype=np.float32).reshape(-1, self.obs_dim)
        m = obs.shape[0]
        next_obs = np.asarray(next_obs, dtype=np.float32).reshape(m, self.obs_dim)
        actions = np.asarray(actions, dtype=np.int64).reshape(m)
        rewards = np.asarray(rewards, dtype=np.float32).reshape(m)
        discounts = np.asarray(discounts, dtype=np.float32).reshape(m)
        dones = np.asarray(dones, dtype=bool).reshape(m)
        if self.next_action_mask is not None:
            if next_action_mask is None:
                mask = np.ones((m, self.n_actions), dtype=bool)
            else:
                mask = np.asarray(next_action_mask, dtype=bool).reshape(m, self.n_actions)
        elif next_action_mask is not None:
            raise ValueError("buffer was built with store_next_action_mask=False")
        if m == 0:
            return np.zeros(0, dtype=np.int64)
        if self.n_actions is not None and (actions.min() < 0 or actions.max() >= self.n_actions):
            raise ValueError(f"actions must be in [0, {self.n_actions})")
        if m > self.capacity:  # keep the newest
            sl = slice(m - self.capacity, m)
            obs, next_obs, actions, rewards = obs[sl], next_obs[sl], actions[sl], rewards[sl]
            discounts, dones = discounts[sl], dones[sl]
            if self.next_action_mask is not None:
                mask = mask[sl]
            m = self.capacity

        idx = (self._ptr + np.arange(m)) % self.capacity
        self.obs[idx] = obs
        self.next_obs[idx] = next_obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.discounts[idx] = discounts
        self.dones[idx] = dones
        if self.next_action_mask is not None:
            self.next_action_mask[idx] = mask
        p = self.max_priority ** self.alpha
        self._sum.update(idx, p)
        self._min.update(idx, p)
        self._ptr = int((self._ptr + m) % self.capacity)
        self._size = min(self._size + m, self.capacity)
        return idx

    # ----------------------------------------------------------------------------------
    def probabilities(self, indices) -> np.ndarray:
        """Sampling probabilities P(i) of stored slots."""
        return np.asarray(self._sum[np.asarray(indices)]) / self._sum.sum()

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """Stratified proportional draw of ``batch_size`` slots (with replacement)."""
        if self._size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        total = self._sum.sum()
        edges = np.arange(batch_size, dtype=np.float64) * (total / batch_size)
        u = edges + self.rng.random(batch_size) * (total / batch_size)
        idx = self._sum.find_prefixsum_idx(u)
        return np.minimum(idx, self._size - 1)

    def sample(self, batch_size: int, beta: float = 0.4) -> dict[str, np.ndarray]:
        """Prioritized batch: dict with obs, actions, rewards, next_obs, discounts,
        dones, (next_action_mask), indices, sampling ``probabilities`` P(i) and
        importance ``weights`` (max-normalized, float32)."""
        if beta < 0:
            raise ValueError(f"beta must be >= 0, got {beta}")
        idx = self.sample_indices(int(batch_size))
        total = self._sum.sum()
        p = self._sum[idx] / total
        p_min = self._min.min() / total
        # (N P_i)^-beta / (N P_min)^-beta, computed as a ratio for numerical stability
        weights = (p / p_min) ** (-beta)
        batch = {
            "obs": self.obs[idx],
            "actions": self.actions[idx],
            "rewards": self.rewards[idx],
            "next_obs": self.next_obs[idx],
            "discounts": self.discounts[idx],
            "dones": self.dones[idx],
            "indices": idx,
            "weights": weights.astype(np.float32),
            "probabilities": p,
        }
        if self.next_action_mask is not None:
            batch["next_action_mask"] = self.next_action_mask[idx]
        return batch

    def update_priorities(self, indices, priorities) -> None:
        """Set raw priorities (e.g. the per-sample C51 cross-entropy) of sampled slots;
        the trees store (priority + eps) ** alpha."""
        idx = np.asarray(indices, dtype=np.int64).ravel()
        pr = np.asarray(priorities, dtype=np.float64).ravel()
        if idx.shape != pr.shape:
            raise ValueError(f"indices {idx.shape} and priorities {pr.shape} differ in shape")
        if idx.size == 0:
            return
        if not np.all(np.isfinite(pr)) or pr.min() < 0:
            raise ValueError("priorities must be finite and >= 0")
        if idx.min() < 0 or idx.max() >= self._size:
            raise IndexError(f"indices out of the filled range [0, {self._size})")
        pr = pr + self.eps
        p_alpha = pr ** self.alpha
        self._sum.update(idx, p_alpha)
        self._min.update(idx, p_alpha)
        self.max_priority = max(self.max_priority, float(pr.max()))


__all__ = ["PrioritizedReplayBuffer", "linear_beta", "beta_by_step"]
