import pytest
import torch

from narl_highway.agents.distributional import make_support, project_distribution

# 5 atoms on [-2, 2]: z = [-2, -1, 0, 1, 2], dz = 1, so b = Tz + 2.
SUPPORT = make_support(-2.0, 2.0, 5)


pytestmark = pytest.mark.usefixtures("one_torch_thread")
P = torch.tensor([0.1, 0.2, 0.3, 0.2, 0.2])


def _proj(r, d, p=P):
    return project_distribution(p.unsqueeze(0), torch.tensor([r]), torch.tensor([d]), SUPPORT)[0]


def test_support():
    assert SUPPORT.tolist() == [-2.0, -1.0, 0.0, 1.0, 2.0]
    with pytest.raises(ValueError):
        make_support(1.0, 1.0, 5)


def test_hand_computed_mixed_exact_and_split():
    # r = 0.5, d = 0.5: Tz = [-0.5, 0, 0.5, 1, 1.5], b = [1.5, 2, 2.5, 3, 3.5]
    #   atom0 (0.1) b=1.5 -> 0.05 to 1, 0.05 to 2
    #   atom1 (0.2) b=2   -> exactly atom 2: 0.2 to 2
    #   atom2 (0.3) b=2.5 -> 0.15 to 2, 0.15 to 3
    #   atom3 (0.2) b=3   -> exactly atom 3: 0.2 to 3
    #   atom4 (0.2) b=3.5 -> 0.1 to 3, 0.1 to 4
    expected = torch.tensor([0.0, 0.05, 0.40, 0.45, 0.10])
    torch.testing.assert_close(_proj(0.5, 0.5), expected)


def test_terminal_discount_zero():
    # d = 0: every atom maps to Tz = r = 0.3, b = 2.3 -> 0.7 to atom 2, 0.3 to atom 3
    torch.testing.assert_close(_proj(0.3, 0.0), torch.tensor([0.0, 0.0, 0.7, 0.3, 0.0]))
    # terminal with r exactly on an atom (l == u): all mass on that atom
    torch.testing.assert_close(_proj(1.0, 0.0), torch.tensor([0.0, 0.0, 0.0, 1.0, 0.0]))
    torch.testing.assert_close(_proj(-2.0, 0.0), torch.tensor([1.0, 0.0, 0.0, 0.0, 0.0]))


def test_identity_and_clipping():
    torch.testing.assert_close(_proj(0.0, 1.0), P)  # every b is exactly an atom
    # beyond v_max: clipped onto the top atom
    torch.testing.assert_close(_proj(5.0, 0.9), torch.tensor([0.0, 0.0, 0.0, 0.0, 1.0]))
    # r = -3, d = 1: Tz = [-5, -4, -3, -2, -1] -> clipped [-2, -2, -2, -2, -1]
    torch.testing.assert_close(_proj(-3.0, 1.0), torch.tensor([0.8, 0.2, 0.0, 0.0, 0.0]))


def _reference(next_probs, rewards, discounts, support):
    """Loop version of algorithm 1 (Bellemare et al. 2017)."""
    n = support.shape[0]
    v_min, v_max = float(support[0]), float(support[-1])
    dz = (v_max - v_min) / (n - 1)
    out = torch.zeros_like(next_probs, dtype=torch.float64)
    for i in range(next_probs.shape[0]):
        for j in range(n):
            tz = min(max(float(rewards[i]) + float(discounts[i]) * float(support[j]), v_min), v_max)
            b = (tz - v_min) / dz
            lo, hi = int(b // 1), int(-(-b // 1))
            p = float(next_probs[i, j])
            if lo == hi:
                out[i, lo] += p
            else:
                out[i, lo] += p * (hi - b)
                out[i, hi] += p * (b - lo)
    return out


def test_batched_matches_loop_reference_and_conserves_mass():
    g = torch.Generator().manual_seed(0)
    support = make_support(-10.0, 10.0, 51)
    probs = torch.softmax(torch.randn(64, 51, generator=g), dim=-1)
    rewards = torch.randn(64, generator=g) * 4
    discounts = torch.where(torch.rand(64, generator=g) < 0.25, 0.0, 0.99**3)
    rewards[:4] = torch.tensor([0.4, -10.0, 10.0, 3.0])  # atoms exactly / edges
    discounts[:4] = 0.0
    got = project_distribution(probs, rewards, discounts, support)
    ref = _reference(probs.double(), rewards.double(), discounts.double(), support.double())
    torch.testing.assert_close(got.double(), ref, atol=1e-5, rtol=0)
    torch.testing.assert_close(got.sum(-1), torch.ones(64))
    assert (got >= 0).all()
