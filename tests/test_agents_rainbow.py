import math
import os

import numpy as np
import pytest
import torch

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.rainbow import (
    CheckpointCorruptError,
    CheckpointMismatchError,
    RainbowAgent,
    resolve_device,
)
from narl_highway.agents.replay import PrioritizedReplayBuffer


pytestmark = pytest.mark.usefixtures("one_torch_thread")

SMALL = RainbowConfig(
    hidden_sizes=(64, 64),
    num_atoms=21,
    v_min=-2.0,
    v_max=2.0,
    lr=1e-3,
    batch_size=64,
    buffer_capacity=4096,
    target_update_period=50,
    device="cpu",
    seed=3,
)


def _random_batch(rng, n, obs_dim=4, n_actions=2, mask=False):
    b = {
        "obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "actions": rng.integers(0, n_actions, n),
        "rewards": rng.normal(size=n).astype(np.float32),
        "next_obs": rng.normal(size=(n, obs_dim)).astype(np.float32),
        "discounts": np.where(rng.random(n) < 0.3, 0.0, 0.99**3).astype(np.float32),
        "weights": rng.uniform(0.2, 1.0, n).astype(np.float32),
    }
    if mask:
        m = rng.random((n, n_actions)) < 0.6
        m[np.arange(n), rng.integers(0, n_actions, n)] = True
        b["next_action_mask"] = m
    return b


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="unknown device"):
        resolve_device("tpu")
    if not torch.cuda.is_available():
        with pytest.raises(RuntimeError, match="no CUDA GPU"):
            resolve_device("cuda")
        with pytest.raises(RuntimeError, match="cuda:1"):
            RainbowAgent(4, 2, SMALL.replace(device="cuda:1"))


def test_seeded_construction_and_global_rng_untouched():
    state = torch.random.get_rng_state()
    a, b = RainbowAgent(4, 2, SMALL), RainbowAgent(4, 2, SMALL)
    assert torch.equal(torch.random.get_rng_state(), state)
    for pa, pb in zip(a.online.state_dict().values(), b.online.state_dict().values()):
        assert torch.equal(pa, pb)
    c = RainbowAgent(4, 2, SMALL, seed=99)
    assert not torch.equal(a.online.trunk[0].weight, c.online.trunk[0].weight)


def test_masked_actions_never_selected():
    agent = RainbowAgent(4, 3, SMALL)
    rng = np.random.default_rng(0)
    obs = rng.normal(size=(500, 4)).astype(np.float32)
    greedy = agent.act(obs)
    # forbid exactly the action the network prefers, plus random extra bans
    mask = rng.random((500, 3)) < 0.5
    mask[np.arange(500), greedy] = False
    mask[np.arange(500), (greedy + 1 + rng.integers(0, 2, 500)) % 3] = True
    for deterministic in (False, True):
        a = agent.act(obs, action_mask=mask, deterministic=deterministic)
        assert a.dtype == np.int64 and a.shape == (500,)
        assert mask[np.arange(500), a].all()
    one_hot = np.zeros((500, 3), dtype=bool)
    one_hot[:, 2] = True
    assert (agent.act(obs, one_hot) == 2).all()
    assert agent.act(np.zeros((0, 4))).shape == (0,)
    bad = mask.copy()
    bad[7] = False
    with pytest.raises(ValueError, match="no legal action"):
        agent.act(obs, bad)


def test_learn_returns_metrics_and_priorities_and_syncs_target():
    agent = RainbowAgent(4, 2, SMALL.replace(target_update_period=3))
    rng = np.random.default_rng(1)
    for k in range(1, 7):
        metrics, pr = agent.learn(_random_batch(rng, 32, mask=True))
        assert set(metrics) >= {"loss", "mean_q", "grad_norm"}
        assert all(math.isfinite(v) for v in metrics.values())
        assert pr.shape == (32,) and (pr >= 0).all() and np.isfinite(pr).all()
        same = all(torch.equal(p, q) for p, q in zip(agent.online.parameters(), agent.target.parameters()))
        assert same == (k % 3 == 0), k
        assert metrics["target_synced"] == float(k % 3 == 0)
    assert agent.num_updates == 6


def test_learns_two_action_bandit():
    """Single-step episodes: action 1 pays +1, action 0 pays 0, obs is noise."""
    cfg = SMALL.replace(target_update_period=100)
    agent = RainbowAgent(4, 2, cfg)
    rng = np.random.default_rng(0)
    buf = PrioritizedReplayBuffer(4096, 4, alpha=cfg.per_alpha, seed=0)
    n = 2000
    obs = rng.normal(size=(n, 4)).astype(np.float32)
    actions = rng.integers(0, 2, n)
    buf.add_batch(obs, actions, actions.astype(np.float32), obs, np.zeros(n), np.ones(n, bool))
    for i in range(300):
        agent.train_step(buf, beta=0.4 + 0.6 * i / 300)
    test_obs = rng.normal(size=(256, 4)).astype(np.float32)
    q = agent.q_values(test_obs, deterministic=True).numpy()
    assert np.all(q[:, 1] - q[:, 0] > 0.5), q[:5]
    np.testing.assert_allclose(q[:, 1].mean(), 1.0, atol=0.15)
    np.testing.assert_allclose(q[:, 0].mean(), 0.0, atol=0.15)
    assert (agent.act(test_obs, deterministic=True) == 1).all()
    assert (agent.act(test_obs) == 1).mean() > 0.95


def test_checkpoint_round_trip_resumes_identically(tmp_path):
    agent = RainbowAgent(4, 2, SMALL)
    rng = np.random.default_rng(2)
    for _ in range(3):
        agent.learn(_random_batch(rng, 32))
    meta = {"scenario": "narl-grid-3x3-v0", "observation_layout": ["q", "w", "o"] * 4, "alpha": 0.5}
    path = agent.save(tmp_path / "ckpt" / "agent.pt", metadata=meta)
    assert sorted(os.listdir(path.parent)) == ["agent.pt"]  # no temp file left behind
    agent.save(path, metadata=meta)  # overwrite in place
    assert sorted(os.listdir(path.parent)) == ["agent.pt"]

    loaded = RainbowAgent.load(path, expected_obs_dim=4, expected_metadata={"scenario": "narl-grid-3x3-v0"},
                               device="cpu")
    assert loaded.metadata == meta and loaded.num_updates == 3 and loaded.cfg == SMALL.replace(device="cpu")
    obs = rng.normal(size=(16, 4)).astype(np.float32)
    torch.testing.assert_close(loaded.q_values(obs), agent.q_values(obs), rtol=0, atol=0)
    torch.testing.assert_close(loaded.q_values(obs, True), agent.q_values(obs, True), rtol=0, atol=0)
    batch = _random_batch(rng, 32)
    m1, p1 = agent.learn(batch)
    m2, p2 = loaded.learn(batch)  # same optimizer state and noise stream
    assert m1["loss"] == m2["loss"]
    np.testing.assert_array_equal(p1, p2)
    torch.testing.assert_close(loaded.q_values(obs), agent.q_values(obs), rtol=0, atol=0)


def test_checkpoint_mismatch_errors(tmp_path):
    agent = RainbowAgent(4, 2, SMALL)
    path = agent.save(tmp_path / "a.pt", metadata={"scenario": "narl-colorado-v0"})
    with pytest.raises(CheckpointMismatchError, match="obs_dim=4.*obs_dim=5"):
        RainbowAgent.load(path, expected_obs_dim=5, device="cpu")
    with pytest.raises(ValueError, match="'scenario' is 'narl-colorado-v0' but expected 'narl-grid-v0'"):
        RainbowAgent.load(path, expected_metadata={"scenario": "narl-grid-v0"}, device="cpu")
    with pytest.raises(CheckpointMismatchError, match="no 'observation_layout'"):
        RainbowAgent.load(path, expected_metadata={"observation_layout": ["q"]}, device="cpu")
    with pytest.raises(CheckpointMismatchError, match="n_actions"):
        RainbowAgent.load(path, expected_n_actions=3, device="cpu")
    with pytest.raises(TypeError):
        agent.save(tmp_path / "b.pt", metadata={"bad": object()})
    assert not (tmp_path / "b.pt").exists()


def test_checkpoint_corrupt_errors(tmp_path):
    agent = RainbowAgent(4, 2, SMALL)
    path = agent.save(tmp_path / "a.pt")
    data = path.read_bytes()
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointCorruptError, match="truncated or corrupt"):
        RainbowAgent.load(truncated, device="cpu")
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    with pytest.raises(ValueError, match="not a readable"):
        RainbowAgent.load(garbage, device="cpu")
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(CheckpointCorruptError, match="format"):
        RainbowAgent.load(other, device="cpu")
    with pytest.raises(FileNotFoundError):
        RainbowAgent.load(tmp_path / "missing.pt", device="cpu")


def test_learn_matches_direct_double_q_c51_computation():
    """Loss and priorities of one update against the formula written out by hand:
    online net picks a* among legal next actions, target net evaluates it, C51
    projection, IS-weighted cross-entropy; priorities are the per-sample KL."""
    import copy

    from narl_highway.agents.distributional import project_distribution

    agent = RainbowAgent(4, 3, SMALL)
    rng = np.random.default_rng(4)
    batch = _random_batch(rng, 48, n_actions=3, mask=True)
    online, target = copy.deepcopy(agent.online), copy.deepcopy(agent.target)
    g = torch.Generator()
    g.set_state(agent.noise_generator.get_state())
    target.reset_noise(g)  # learn() resamples the target noise first
    t = {k: torch.as_tensor(v) for k, v in batch.items()}
    rows = torch.arange(48)
    with torch.no_grad():
        q_next = online.q_values(t["next_obs"].float())
        q_next[~t["next_action_mask"]] = -float("inf")
        a_star = q_next.argmax(1)
        p_next = target(t["next_obs"].float(), log=False)[rows, a_star]
        tgt = project_distribution(p_next, t["rewards"], t["discounts"], agent.support)
        logp = online(t["obs"].float())[rows, t["actions"]]
        ce = -(tgt * logp).sum(-1)
        loss = (t["weights"] * ce).mean()
        kl = (tgt * (torch.log(tgt.clamp_min(1e-30)) - logp)).sum(-1)
        # the mask matters for this batch: without it some a* would differ
        assert (online.q_values(t["next_obs"].float()).argmax(1) != a_star).any()
    metrics, pr = agent.learn(batch)
    assert metrics["loss"] == pytest.approx(float(loss), rel=1e-5)
    np.testing.assert_allclose(pr, kl.clamp_min(0).numpy(), rtol=1e-4, atol=1e-6)


def test_policy_only_half_checkpoint_acts_like_the_full_one(tmp_path, one_torch_thread):
    agent = RainbowAgent(6, 2, SMALL, seed=3)
    obs = torch.rand(32, 6).numpy()
    full = agent.save(tmp_path / "full.pt", {"scenario": "x"})
    slim = agent.save(tmp_path / "slim.pt", {"scenario": "x"}, policy_only=True, half=True)
    assert slim.stat().st_size < full.stat().st_size / 3
    a = RainbowAgent.load(full).act(obs, deterministic=True)
    b = RainbowAgent.load(slim, expected_metadata={"scenario": "x"}).act(obs, deterministic=True)
    assert (a == b).mean() > 0.95  # float16 weights may flip a near-tie
