import numpy as np
import pytest
from scipy import stats

from narl_highway.agents.replay import PrioritizedReplayBuffer, beta_by_step, linear_beta


def _fill(buf, m, start=0, obs_dim=3):
    i = np.arange(start, start + m, dtype=np.float32)
    return buf.add_batch(
        obs=np.repeat(i[:, None], obs_dim, 1),
        actions=(np.arange(m) % 2),
        rewards=i,
        next_obs=np.repeat(i[:, None] + 0.5, obs_dim, 1),
        discounts=np.full(m, 0.97),
        dones=(np.arange(m) % 5 == 0),
    )


def test_storage_dtypes_and_ring_wraparound():
    buf = PrioritizedReplayBuffer(5, 3, n_actions=2, seed=0)
    assert buf.obs.dtype == np.float32 and buf.obs.shape == (5, 3)
    assert buf.actions.dtype == np.int64 and buf.rewards.dtype == np.float32
    assert buf.discounts.dtype == np.float32 and buf.dones.dtype == bool
    idx = _fill(buf, 3)
    assert idx.tolist() == [0, 1, 2] and len(buf) == 3
    idx = _fill(buf, 4, start=3)
    assert idx.tolist() == [3, 4, 0, 1] and len(buf) == 5
    assert buf.rewards.tolist() == [5, 6, 2, 3, 4]
    np.testing.assert_array_equal(buf.next_obs[0], [5.5] * 3)
    idx = _fill(buf, 12, start=100)  # more than capacity: newest 5 kept
    assert sorted(buf.rewards.tolist()) == [107, 108, 109, 110, 111]


def test_sampling_frequencies_proportional_to_priority():
    alpha = 0.5
    buf = PrioritizedReplayBuffer(16, 3, alpha=alpha, eps=1e-6, seed=123)
    _fill(buf, 10)
    pr = np.array([1.0, 4.0, 9.0, 0.25, 16.0, 2.0, 0.0, 3.0, 1.0, 6.0])
    buf.update_priorities(np.arange(10), pr)
    expected = (pr + 1e-6) ** alpha
    expected /= expected.sum()
    np.testing.assert_allclose(buf.probabilities(np.arange(10)), expected)
    counts = np.zeros(10)
    n_batches = 80  # 80 * 256 = 20,480 samples
    for _ in range(n_batches):
        b = buf.sample(256, beta=0.4)
        assert b["indices"].max() < 10
        counts += np.bincount(b["indices"], minlength=10)
    freq = counts / counts.sum()
    np.testing.assert_allclose(freq, expected, atol=0.01)
    assert counts[6] <= 6  # priority 0 -> eps ** alpha: P ~ 6e-5, about 1 draw expected
    keep = expected > 1e-3
    chi = stats.chisquare(counts[keep], expected[keep] / expected[keep].sum() * counts[keep].sum())
    assert chi.pvalue > 1e-3


def test_importance_weights_match_direct_formula():
    alpha, beta = 0.6, 0.5
    buf = PrioritizedReplayBuffer(32, 3, alpha=alpha, eps=1e-6, seed=1)
    _fill(buf, 20)
    rng = np.random.default_rng(0)
    pr = rng.uniform(0.1, 5.0, 20)
    buf.update_priorities(np.arange(20), pr)
    b = buf.sample(64, beta=beta)
    p_all = (pr + 1e-6) ** alpha
    P = p_all / p_all.sum()
    n = 20
    w = (n * P[b["indices"]]) ** (-beta)
    w_max = (n * P.min()) ** (-beta)
    np.testing.assert_allclose(b["weights"], w / w_max, rtol=1e-5)
    assert b["weights"].dtype == np.float32 and b["weights"].max() <= 1.0 + 1e-6
    # batch content is gathered from the sampled slots
    np.testing.assert_array_equal(b["rewards"], buf.rewards[b["indices"]])
    np.testing.assert_array_equal(b["obs"], buf.obs[b["indices"]])
    # beta = 0: no correction
    np.testing.assert_allclose(buf.sample(8, beta=0.0)["weights"], 1.0)


def test_new_transitions_get_max_priority():
    buf = PrioritizedReplayBuffer(8, 3, alpha=0.5, eps=1e-6, seed=0)
    _fill(buf, 2)
    np.testing.assert_allclose(buf._sum[np.arange(2)], 1.0)  # initial max priority 1
    buf.update_priorities([0, 1], [5.0, 0.5])
    idx = _fill(buf, 2, start=2)
    np.testing.assert_allclose(buf._sum[idx], (5.0 + 1e-6) ** 0.5)
    buf.update_priorities([0], [0.1])  # the max seen so far is kept
    idx = _fill(buf, 1, start=4)
    np.testing.assert_allclose(buf._sum[idx], (5.0 + 1e-6) ** 0.5)


def test_next_action_mask_and_errors():
    buf = PrioritizedReplayBuffer(4, 2, n_actions=3, store_next_action_mask=True, seed=0)
    with pytest.raises(ValueError):
        buf.sample(2)
    buf.add_batch(np.zeros((2, 2)), [0, 2], [0, 0], np.zeros((2, 2)), [1, 0], [False, True],
                  next_action_mask=[[True, False, True], [False, False, False]])
    b = buf.sample(16)
    np.testing.assert_array_equal(b["next_action_mask"], buf.next_action_mask[b["indices"]])
    with pytest.raises(ValueError):
        buf.update_priorities([0], [np.nan])
    with pytest.raises(IndexError):
        buf.update_priorities([3], [1.0])
    with pytest.raises(ValueError):
        buf.add_batch(np.zeros((1, 2)), [3], [0], np.zeros((1, 2)), [1], [False])
    with pytest.raises(ValueError):
        PrioritizedReplayBuffer(4, 2).add_batch(np.zeros((1, 2)), [0], [0], np.zeros((1, 2)), [1], [False],
                                                next_action_mask=[[True]])


def test_seeded_sampling_is_reproducible():
    a = PrioritizedReplayBuffer(64, 3, seed=5)
    b = PrioritizedReplayBuffer(64, 3, seed=5)
    for buf in (a, b):
        _fill(buf, 50)
    np.testing.assert_array_equal(a.sample(32)["indices"], b.sample(32)["indices"])


def test_beta_annealing():
    assert linear_beta(0.0) == pytest.approx(0.4)
    assert linear_beta(0.5) == pytest.approx(0.7)
    assert linear_beta(1.0) == pytest.approx(1.0)
    assert linear_beta(3.0) == pytest.approx(1.0)
    assert beta_by_step(250, 1000, beta0=0.4) == pytest.approx(0.55)
