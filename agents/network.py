"""Rainbow Q-network for vector observations: MLP trunk, dueling noisy streams, C51.

    obs -> [Linear -> ReLU] x (len(hidden_sizes) - 1)          plain trunk
        -> value stream:     Noisy(h, h_last) -> ReLU -> Noisy(h_last, atoms)
        -> advantage stream: Noisy(h, h_last) -> ReLU -> Noisy(h_last, A * atoms)
    logits[b, a, j] = V[b, j] + A[b, a, j] - mean_a' A[b, a', j]    (dueling, per atom)
    p[b, a, :] = softmax_j logits[b, a, :]                           (C51)

With the paper's hidden_sizes = (512, 512, 512) every path from the input to an output
has three hidden layers of 512 (two trunk layers + the stream's noisy hidden layer),
and the noisy layers are exactly where Rainbow puts them (the dueling heads).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

from .config import RainbowConfig
from .distributional import make_support
from .noisy import NoisyLinear
from .noisy import reset_noise as _reset_noise


class RainbowNetwork(nn.Module):
    def __init__(self, obs_dim: int, n_actions: int, cfg: RainbowConfig | None = None) -> None:
        super().__init__()
        cfg = cfg if cfg is not None else RainbowConfig()
        if int(obs_dim) < 1 or int(n_actions) < 1:
            raise ValueError(f"obs_dim and n_actions must be >= 1, got {obs_dim}, {n_actions}")
        self.obs_dim = int(obs_dim)
        self.n_actions = int(n_actions)
        self.num_atoms = int(cfg.num_atoms)
        hidden = list(cfg.hidden_sizes)

        layers: list[nn.Module] = []
        width = self.obs_dim
        for h in hidden[:-1]:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.trunk = nn.Sequential(*layers)
        s0, h_last = cfg.noisy_sigma0, hidden[-1]
        self.value = nn.Sequential(
            NoisyLinear(width, h_last, s0), nn.ReLU(), NoisyLinear(h_last, self.num_atoms, s0)
        )
        self.advantage = nn.Sequential(
            NoisyLinear(width, h_last, s0), nn.ReLU(), NoisyLinear(h_last, self.n_actions * self.num_atoms, s0)
        )
        self.register_buffer("support", make_support(cfg.v_min, cfg.v_max, cfg.num_atoms))

    # ----------------------------------------------------------------------------------
    def streams(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw dueling streams: V [B, 1, atoms] and A [B, n_actions, atoms]."""
        x = self.trunk(obs)
        v = self.value(x).view(-1, 1, self.num_atoms)
        a = self.advantage(x).view(-1, self.n_actions, self.num_atoms)
        return v, a

    def logits(self, obs: torch.Tensor) -> torch.Tensor:
        """Dueling-aggregated logits [B, n_actions, atoms]: V + A - mean_a(A), per atom."""
        v, a = self.streams(obs)
        return v + a - a.mean(dim=1, keepdim=True)

    def forward(self, obs: torch.Tensor, log: bool = True) -> torch.Tensor:
        """Log-probabilities (``log=True``) or probabilities [B, n_actions, atoms]."""
        logits = self.logits(obs)
        return F.log_softmax(logits, dim=-1) if log else F.softmax(logits, dim=-1)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Expected returns [B, n_actions] = sum_j p_j z_j."""
        return (self.forward(obs, log=False) * self.support).sum(-1)

    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        _reset_noise(self, generator)


__all__ = ["RainbowNetwork"]
