"""Factorized Gaussian NoisyLinear layer (Fortunato et al. 2018, "Noisy Networks for
Exploration", section 3.2).

    y = (mu_w + sigma_w * eps_w) x + (mu_b + sigma_b * eps_b)
    eps_w = f(eps_out) f(eps_in)^T,  eps_b = f(eps_out),  f(x) = sign(x) sqrt(|x|)

The noise lives in buffers and only changes in ``reset_noise()``: between two resets
the layer is a deterministic function of its input. In ``eval()`` mode the layer uses
the mean weights (mu) only.
"""

from __future__ import annotations

import math

import torch
from torch import nn
from torch.nn import functional as F


class NoisyLinear(nn.Module):
    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        self.in_features = int(in_features)
        self.out_features = int(out_features)
        self.sigma0 = float(sigma0)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features))
        self.weight_sigma = nn.Parameter(torch.empty(out_features, in_features))
        self.bias_mu = nn.Parameter(torch.empty(out_features))
        self.bias_sigma = nn.Parameter(torch.empty(out_features))
        # factorized noise vectors; eps_w = outer(eps_out, eps_in) is formed on the fly
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        bound = 1.0 / math.sqrt(self.in_features)
        nn.init.uniform_(self.weight_mu, -bound, bound)
        nn.init.uniform_(self.bias_mu, -bound, bound)
        nn.init.constant_(self.weight_sigma, self.sigma0 * bound)
        nn.init.constant_(self.bias_sigma, self.sigma0 * bound)

    @staticmethod
    def _scaled_noise(n: int, generator: torch.Generator | None, device: torch.device) -> torch.Tensor:
        if generator is not None:
            x = torch.randn(n, generator=generator, device=generator.device)
        else:
            x = torch.randn(n, device=device)
        return x.sign() * x.abs().sqrt()

    @torch.no_grad()
    def reset_noise(self, generator: torch.Generator | None = None) -> None:
        """Draw new factorized noise (from ``generator`` when given, for reproducibility)."""
        dev = self.eps_in.device
        self.eps_in.copy_(self._scaled_noise(self.in_features, generator, dev))
        self.eps_out.copy_(self._scaled_noise(self.out_features, generator, dev))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return F.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * torch.outer(self.eps_out, self.eps_in)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        return F.linear(x, weight, bias)

    def extra_repr(self) -> str:
        return f"in_features={self.in_features}, out_features={self.out_features}, sigma0={self.sigma0}"


def reset_noise(module: nn.Module, generator: torch.Generator | None = None) -> None:
    """Reset the noise of every NoisyLinear inside ``module``."""
    for m in module.modules():
        if isinstance(m, NoisyLinear):
            m.reset_noise(generator)


__all__ = ["NoisyLinear", "reset_noise"]
