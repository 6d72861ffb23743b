import pytest
import torch
from torch.nn import functional as F

from narl_highway.agents.noisy import NoisyLinear, reset_noise


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _layer(seed=0):
    torch.manual_seed(seed)
    layer = NoisyLinear(6, 4, sigma0=0.5)
    return layer


def test_deterministic_between_resets_and_changes_after():
    layer = _layer()
    g = torch.Generator().manual_seed(1)
    layer.reset_noise(g)
    x = torch.randn(5, 6, generator=torch.Generator().manual_seed(2))
    y1 = layer(x)
    y2 = layer(x)
    assert torch.equal(y1, y2)  # no reset: bit-identical
    layer.reset_noise(g)
    y3 = layer(x)
    assert not torch.allclose(y1, y3)
    assert torch.equal(y3, layer(x))


def test_eval_mode_uses_mean_weights():
    layer = _layer()
    layer.reset_noise(torch.Generator().manual_seed(3))
    x = torch.randn(3, 6)
    layer.eval()
    ref = F.linear(x, layer.weight_mu, layer.bias_mu)
    assert torch.equal(layer(x), ref)
    layer.reset_noise(torch.Generator().manual_seed(4))
    assert torch.equal(layer(x), ref)  # noise is irrelevant in eval mode
    layer.train()
    assert not torch.allclose(layer(x), ref)


def test_factorized_noise_and_init():
    layer = _layer()
    layer.reset_noise(torch.Generator().manual_seed(5))
    f_in, f_out = layer.eps_in, layer.eps_out
    # weight noise is the outer product of the two f()-scaled vectors
    x = torch.eye(6)
    w_eff = layer(x).T - (layer.bias_mu + layer.bias_sigma * f_out).unsqueeze(1)
    assert torch.allclose(w_eff, layer.weight_mu + layer.weight_sigma * torch.outer(f_out, f_in), atol=1e-6)
    bound = 1 / 6**0.5
    assert torch.allclose(layer.weight_sigma, torch.full_like(layer.weight_sigma, 0.5 * bound))
    assert layer.weight_mu.abs().max() <= bound


def test_seeded_generator_is_reproducible_and_helper_resets_all():
    a, b = _layer(), _layer()
    a.reset_noise(torch.Generator().manual_seed(7))
    b.reset_noise(torch.Generator().manual_seed(7))
    assert torch.equal(a.eps_in, b.eps_in) and torch.equal(a.eps_out, b.eps_out)
    seq = torch.nn.Sequential(_layer(), torch.nn.ReLU(), NoisyLinear(4, 2))
    before = [m.eps_out.clone() for m in seq if isinstance(m, NoisyLinear)]
    reset_noise(seq, torch.Generator().manual_seed(8))
    after = [m.eps_out for m in seq if isinstance(m, NoisyLinear)]
    assert all(not torch.equal(x, y) for x, y in zip(before, after))
