"""The gymnasium contract of the raw env (every action of the space accepted, padding rows
ignored, out-of-space actions rejected) and PettingZoo's contract at the end of an episode."""
from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import narl_highway.envs  # noqa: F401  (registers the ids)
from narl_highway.envs import ENV_ENTRY_POINTS, NO_ACTION, ConfigError, NarlEnv, NarlParallelEnv
from narl_highway.semantics import GO, STOP

# small configs, one per registered id, so that check_env stays quick
SMALL = {
    "narl-single-v0": {"duration": 60.0, "warmup": 10.0},
    "narl-grid-v0": {"grid": {"rows": 2, "cols": 2}, "duration": 60.0, "warmup": 10.0},
    "narl-colorado-v0": {"duration": 30.0, "warmup": 5.0},
}


def test_every_registered_id_has_a_small_config():
    assert set(SMALL) == set(ENV_ENTRY_POINTS)


@pytest.mark.parametrize("env_id", sorted(SMALL))
def test_check_env_passes_on_the_raw_env(env_id):
    env = gym.make(env_id, config=SMALL[env_id]).unwrapped
    assert isinstance(env, NarlEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # check_env's warnings are failures too
        check_env(env)
    env.close()


def short(cross, **over):
    cfg = {"scenario": cross, "duration": 120.0, "warmup": 20.0}
    cfg.update(over)
    return cfg


def test_every_sampled_action_is_accepted(cross):
    env = NarlEnv(short(cross))
    assert env.action_space == gym.spaces.MultiDiscrete(np.full(env.max_rvs, 2))
    env.action_space.seed(0)
    obs, info = env.reset(seed=0)
    while True:
        a = env.action_space.sample()
        assert env.action_space.contains(a)
        obs, r, term, trunc, info = env.step(a)
        assert env.observation_space.contains(obs)
        if trunc:
            break


def test_padding_rows_are_ignored(cross):
    """Same decisions for the awaiting rows, anything (in the space, or -1) in the others:
    the same rollout."""

    def rollout(pad):
        env = NarlEnv(short(cross))
        rng, pad_rng = np.random.default_rng(3), np.random.default_rng(4)
        obs, info = env.reset(seed=1)
        out = [obs.copy()]
        while True:
            m = info["action_mask"]
            decide = rng.integers(0, 2, env.max_rvs)
            fill = {"zeros": np.zeros(env.max_rvs, np.int64), "ones": np.ones(env.max_rvs, np.int64),
                    "random": pad_rng.integers(0, 2, env.max_rvs), "no_action": np.full(env.max_rvs, NO_ACTION)}[pad]
            obs, r, term, trunc, info = env.step(np.where(m, decide, fill))
            tr = info["transitions"]
            out += [obs.copy(), np.float64(r), info["rv_ids"].copy(), tr.rv_id.copy(), tr.action.copy(), tr.reward.copy()]
            if trunc:
                break
        return out

    ref = rollout("no_action")
    for pad in ("zeros", "ones", "random"):
        got = rollout(pad)
        assert len(got) == len(ref) and all(np.array_equal(x, y) for x, y in zip(got, ref)), pad


def test_actions_outside_the_space_are_clear_errors(cross):
    env = NarlEnv(short(cross))
    obs, info = env.reset(seed=0)
    m = info["action_mask"]
    n = int(m.sum())
    assert 0 < n < env.max_rvs
    good = np.where(m, GO, STOP)
    cases = [
        (good[:-1], "shape"),
        (good.reshape(1, -1), "shape"),
        (good + 0.5, "integers"),
        (np.where(m, GO, np.nan), "integers"),
        (good.astype(str), "integers"),
    ]
    for row, value, match in [(n, 2, "outside the action space"), (n, -2, "outside the action space"),
                              (0, NO_ACTION, "awaiting RV needs 0"), (0, 2, "awaiting RV needs 0"),
                              (n, 2**40, "outside the action space")]:
        bad = good.copy()
        bad[row] = value
        cases.append((bad, match))
    # a value that would wrap onto 0/1/-1 if cast first
    cases.append((np.where(m, GO, np.uint64(2**64 - 1)).astype(np.uint64), "outside the action space"))
    cases.append((np.where(m, GO, 2.0**64), "outside the action space"))
    for action, match in cases:
        with pytest.raises(ValueError, match=match):
            env.step(action)
    env.step(good)  # the env is still usable after rejected actions
    env.step(np.where(info["action_mask"], GO, STOP).astype(np.float32))  # integral floats are accepted


def test_parallel_api_test_passes_without_warnings(cross):
    from pettingzoo.test.parallel_test import parallel_api_test

    env = NarlParallelEnv(config=short(cross, duration=150.0))
    with warnings.catch_warnings():
        # among them "No agents present but not all possible_agents are terminated or truncated"
        warnings.simplefilter("error", UserWarning)
        parallel_api_test(env, num_cycles=1000)


def test_parallel_every_possible_agent_finishes(cross):
    """At the end of an episode, possible_agents are exactly the agents that were live, each
    of them terminated or truncated once."""
    env = NarlParallelEnv(config=short(cross))
    rng = np.random.default_rng(0)
    env.reset(seed=4)
    at_reset = set(env.possible_agents)
    seen, finished = set(env.agents), set()
    while env.agents:
        obs, rew, term, trunc, infos = env.step({a: int(rng.integers(0, 2)) for a in env.agents})
        done = {a for a in term if term[a] or trunc[a]}
        assert not done & finished
        finished |= done
        seen |= set(env.agents)
        assert set(env.agents) <= set(env.possible_agents)
    assert set(env.possible_agents) == seen == finished
    assert seen < at_reset  # some RVs were still upstream of a crossing at the time limit
    env.reset(seed=4)
    assert set(env.possible_agents) == at_reset


def test_parallel_needs_skip_idle(cross):
    with pytest.raises(ConfigError, match="skip_idle"):
        NarlParallelEnv(config=short(cross, skip_idle=False))
