import pytest
import torch
from torch import nn

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.network import RainbowNetwork
from narl_highway.agents.noisy import NoisyLinear


pytestmark = pytest.mark.usefixtures("one_torch_thread")

CFG = RainbowConfig(hidden_sizes=(32, 32, 16), num_atoms=11, v_min=-5.0, v_max=5.0)


def _net():
    torch.manual_seed(0)
    net = RainbowNetwork(7, 3, CFG)
    net.reset_noise(torch.Generator().manual_seed(1))
    return net


def test_shapes_and_normalization():
    net = _net()
    x = torch.randn(4, 7)
    logp = net(x)
    assert logp.shape == (4, 3, 11)
    p = net(x, log=False)
    torch.testing.assert_close(p.sum(-1), torch.ones(4, 3))
    torch.testing.assert_close(logp.exp(), p)
    torch.testing.assert_close(net.q_values(x), (p * torch.linspace(-5, 5, 11)).sum(-1))


def test_dueling_aggregation_advantage_mean_zero():
    net = _net()
    x = torch.randn(6, 7)
    v, a = net.streams(x)
    logits = net.logits(x)
    centered = logits - v  # = A - mean_a A
    torch.testing.assert_close(centered.mean(dim=1), torch.zeros(6, 11), atol=1e-6, rtol=0)
    torch.testing.assert_close(centered, a - a.mean(dim=1, keepdim=True))
    # mean over actions of the logits recovers V, per atom
    torch.testing.assert_close(logits.mean(dim=1), v.squeeze(1), atol=1e-6, rtol=0)


def test_noise_resets_change_outputs_only_when_reset():
    net = _net()
    x = torch.randn(5, 7)
    q1, q2 = net.q_values(x), net.q_values(x)
    assert torch.equal(q1, q2)
    net.reset_noise(torch.Generator().manual_seed(2))
    assert not torch.allclose(q1, net.q_values(x))
    net.eval()
    q_eval = net.q_values(x)
    net.reset_noise(torch.Generator().manual_seed(3))
    assert torch.equal(q_eval, net.q_values(x))


def test_default_architecture_three_hidden_layers_of_512():
    net = RainbowNetwork(21, 2, RainbowConfig())
    linears = [m for m in net.trunk if isinstance(m, nn.Linear)]
    assert [m.out_features for m in linears] == [512, 512]
    for stream, out in ((net.value, 51), (net.advantage, 2 * 51)):
        noisy = [m for m in stream if isinstance(m, NoisyLinear)]
        assert [(m.in_features, m.out_features) for m in noisy] == [(512, 512), (512, out)]
    assert net.support.shape == (51,)
