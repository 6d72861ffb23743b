"""DeviceReplayBuffer (the GPU learner's replay), exercised on the CPU device."""
import numpy as np
import torch

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.rainbow import RainbowAgent
from narl_highway.agents.replay_device import DeviceReplayBuffer


def _fill(buf, n, f=3, seed=0):
    rng = np.random.default_rng(seed)
    buf.add_batch(rng.normal(size=(n, f)).astype(np.float32), rng.integers(0, 2, n), rng.normal(size=n),
                  rng.normal(size=(n, f)).astype(np.float32), np.full(n, 0.9), np.zeros(n, bool))


def test_samples_in_proportion_to_priority_with_is_weights():
    buf = DeviceReplayBuffer(4, 3, alpha=1.0, eps=1e-9, seed=0)
    _fill(buf, 6)  # more than the capacity: the ring keeps the newest 4
    assert len(buf) == 4
    buf.update_priorities(torch.arange(4), torch.tensor([1.0, 1.0, 1.0, 5.0]))
    counts = np.bincount(np.concatenate([buf.sample(64)["indices"].numpy() for _ in range(200)]), minlength=4)
    np.testing.assert_allclose(counts / counts.sum(), [0.125, 0.125, 0.125, 0.625], atol=0.02)
    b = buf.sample(8, beta=1.0)
    w = b["weights"].numpy()
    np.testing.assert_allclose(w[b["indices"].numpy() == 3], 0.2, rtol=1e-5)  # (P_i / P_min) ** -1
    assert abs(float(buf.max_priority) - 5.0) < 1e-6  # raw priority + eps, as the CPU buffer keeps it


def test_the_agent_learns_from_it_without_leaving_the_device():
    cfg = RainbowConfig(hidden_sizes=(16, 16), batch_size=8, buffer_capacity=100, device="cpu")
    agent = RainbowAgent(3, 2, cfg, seed=0)
    buf = DeviceReplayBuffer(100, 3, seed=1)
    _fill(buf, 50)
    before = buf.priority.clone()
    m = agent.train_steps(buf, 0.4, 3)
    assert agent.num_updates == 3 and np.isfinite(m["loss"])
    assert not torch.equal(before, buf.priority)  # priorities written back
