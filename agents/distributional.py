"""C51 categorical return distributions (Bellemare et al. 2017).

The return distribution is a categorical over ``num_atoms`` fixed atoms
z_j = v_min + j dz. The distributional Bellman target r + d z (d: discount, 0 at a
terminal) is projected back onto the support: each atom's probability mass is split
between the two neighbouring atoms l = floor(b), u = ceil(b), b = (Tz - v_min) / dz,
in proportion to the distance (algorithm 1 of the paper). When b lands exactly on an
atom (l == u) the whole mass goes to that atom.
"""

from __future__ import annotations

import torch


def make_support(v_min: float, v_max: float, num_atoms: int, device=None, dtype=torch.float32) -> torch.Tensor:
    """Atoms z_0 .. z_{N-1}, evenly spaced from v_min to v_max."""
    if num_atoms < 2 or not v_min < v_max:
        raise ValueError(f"need num_atoms >= 2 and v_min < v_max, got {num_atoms}, {v_min}, {v_max}")
    return torch.linspace(v_min, v_max, num_atoms, device=device, dtype=dtype)


def project_distribution(
    next_probs: torch.Tensor,
    rewards: torch.Tensor,
    discounts: torch.Tensor,
    support: torch.Tensor,
) -> torch.Tensor:
    """Project r + d * z (z ~ next_probs) onto ``support``.

    next_probs [B, N] (rows sum to 1), rewards [B], discounts [B] (gamma^k, 0 if
    terminal), support [N] evenly spaced. Returns target probabilities [B, N].
    Vectorized: one scatter_add over the batch, no Python loop."""
    n = support.shape[0]
    v_min, v_max = support[0], support[-1]
    dz = (v_max - v_min) / (n - 1)
    tz = (rewards.unsqueeze(-1) + discounts.unsqueeze(-1) * support.unsqueeze(0)).clamp(v_min, v_max)
    b = ((tz - v_min) / dz).clamp(0, n - 1)  # [B, N], fractional atom index
    lower = b.floor().long()
    upper = b.ceil().long()
    # l == u: b is exactly an atom; (u + 1 - b) = 1 sends all the mass to l (= u)
    exact = (lower == upper).to(next_probs.dtype)
    mass_lower = next_probs * (upper.to(b.dtype) + exact - b)
    mass_upper = next_probs * (b - lower.to(b.dtype))
    target = torch.zeros_like(next_probs)
    target.scatter_add_(-1, lower, mass_lower)
    target.scatter_add_(-1, upper, mass_upper)
    return target


__all__ = ["make_support", "project_distribution"]
