import numpy as np
import pytest

from narl_highway.agents.nstep import NStepAccumulator

G = 0.5


def obs(t, k=0.0):
    return np.array([t, k], dtype=np.float32)


def step(acc, ids, t, rewards, terminated, tag=0.0):
    """One env step t for agents ``ids``: obs = (t, tag), next_obs = (t + 1, tag)."""
    m = len(ids)
    return acc.add(
        ids,
        np.stack([obs(t, tag)] * m),
        np.arange(m) % 2,
        rewards,
        np.stack([obs(t + 1, tag)] * m),
        terminated,
    )


def test_full_windows_then_termination_flush():
    acc = NStepAccumulator(3, G, obs_dim=2)
    assert len(step(acc, ["a"], 0, [1.0], [False])) == 0
    assert len(step(acc, ["a"], 1, [2.0], [False])) == 0
    out = step(acc, ["a"], 2, [4.0], [False])
    assert len(out) == 1
    np.testing.assert_allclose(out.rewards, [1 + G * 2 + G**2 * 4])  # = 3
    np.testing.assert_array_equal(out.obs[0], obs(0))
    np.testing.assert_array_equal(out.next_obs[0], obs(3))
    np.testing.assert_allclose(out.discounts, [G**3])
    assert out.dones.tolist() == [False] and out.n_steps.tolist() == [3] and out.agent_ids == ["a"]
    out = step(acc, ["a"], 3, [8.0], [False])
    np.testing.assert_allclose(out.rewards, [2 + G * 4 + G**2 * 8])  # = 6
    np.testing.assert_array_equal(out.obs[0], obs(1))
    # terminates at t = 4 (enters the junction): flush the 3 remaining starts, no bootstrap
    out = step(acc, ["a"], 4, [16.0], [True])
    assert len(out) == 3
    np.testing.assert_allclose(out.rewards, [4 + G * 8 + G**2 * 16, 8 + G * 16, 16])
    np.testing.assert_array_equal(out.obs[:, 0], [2, 3, 4])
    np.testing.assert_array_equal(out.next_obs[:, 0], [5, 5, 5])
    np.testing.assert_array_equal(out.discounts, [0, 0, 0])
    assert out.dones.all() and out.n_steps.tolist() == [3, 2, 1]
    assert acc.active_ids == []


def test_termination_inside_window_and_restart_with_same_id():
    acc = NStepAccumulator(3, G, obs_dim=2)
    step(acc, [7], 0, [1.0], [False])
    out = step(acc, [7], 1, [2.0], [True])  # terminated after 2 < n steps
    np.testing.assert_allclose(out.rewards, [1 + G * 2, 2])
    np.testing.assert_array_equal(out.discounts, [0, 0])
    assert out.dones.all() and out.n_steps.tolist() == [2, 1]
    # same RV reaches its next intersection: a fresh window, nothing from before leaks in
    step(acc, [7], 10, [1.0], [False])
    step(acc, [7], 11, [1.0], [False])
    out = step(acc, [7], 12, [1.0], [False])
    np.testing.assert_array_equal(out.obs[:, 0], [10])


def test_many_agents_in_one_batch_mixed_ids():
    acc = NStepAccumulator(2, G, obs_dim=2)
    ids = [1, "rv_2", 3]
    out = step(acc, ids, 0, [1.0, 1.0, 1.0], [False, True, False])
    assert out.agent_ids == ["rv_2"] and out.discounts.tolist() == [0.0]
    out = step(acc, [3, 1], 1, [2.0, 4.0], [False, False])
    assert sorted(out.agent_ids) == [1, 3]
    r = dict(zip(out.agent_ids, out.rewards))
    assert r[3] == pytest.approx(1 + G * 2) and r[1] == pytest.approx(1 + G * 4)
    np.testing.assert_allclose(out.discounts, [G**2, G**2])
    with pytest.raises(ValueError):
        step(acc, [1, 1], 2, [0.0, 0.0], [False, False])


def test_clear_drops_windows_straddling_a_reset():
    acc = NStepAccumulator(3, G, obs_dim=2)
    step(acc, ["a", "b"], 0, [1.0, 1.0], [False, False], tag=1.0)
    step(acc, ["a", "b"], 1, [1.0, 1.0], [False, False], tag=1.0)
    assert acc.clear() == 4
    assert len(acc) == 0 and acc.active_ids == []
    emitted = []
    for t in range(3):  # episode 2, tagged 2
        emitted.append(step(acc, ["a", "b"], t, [1.0, 1.0], [False, False], tag=2.0))
    assert [len(e) for e in emitted] == [0, 0, 2]
    for e in emitted:
        assert np.all(e.obs[:, 1] == 2.0) and np.all(e.next_obs[:, 1] == 2.0)
    # even a termination right after reset emits nothing from before it
    acc.clear()
    out = step(acc, ["a"], 0, [5.0], [True], tag=3.0)
    assert len(out) == 1 and out.obs[0, 1] == 3.0 and out.rewards[0] == 5.0


def test_drop_truncates_with_bootstrapping():
    acc = NStepAccumulator(3, G, obs_dim=2)
    step(acc, ["a", "b"], 0, [1.0, 1.0], [False, False])
    step(acc, ["a"], 1, [2.0], [False])
    out = acc.drop("a")
    np.testing.assert_allclose(out.rewards, [1 + G * 2, 2])
    np.testing.assert_allclose(out.discounts, [G**2, G])
    assert not out.dones.any()
    np.testing.assert_array_equal(out.next_obs[:, 0], [2, 2])
    assert acc.active_ids == ["b"]
    assert len(acc.drop(["unknown"])) == 0
    out = acc.drop_all()
    assert out.agent_ids == ["b"] and out.discounts.tolist() == [G]


def test_n1_and_replay_kwargs_and_masks():
    acc = NStepAccumulator(1, 0.9, obs_dim=2, n_actions=2)
    out = acc.add([0, 1], np.zeros((2, 2)), [0, 1], [1.0, 2.0], np.ones((2, 2)), [False, True],
                  next_action_mask=[[True, False], [False, True]])
    np.testing.assert_allclose(out.discounts, [0.9, 0.0])
    np.testing.assert_array_equal(out.next_action_mask, [[True, False], [False, True]])
    kw = out.replay_kwargs()
    assert set(kw) == {"obs", "actions", "rewards", "next_obs", "discounts", "dones", "next_action_mask"}
    with pytest.raises(ValueError):
        NStepAccumulator(2, 0.9, obs_dim=2).add([0], np.zeros((1, 2)), [0], [0.0], np.zeros((1, 2)), [False],
                                                next_action_mask=[[True, True]])
