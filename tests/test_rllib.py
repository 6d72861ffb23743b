"""The RLlib MultiAgentEnv adapter: RLlib's env checker, rewards equal to the batched env's,
RLlib's episode bookkeeping over a whole episode, one tiny training iteration."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("ray.rllib")

from narl_highway.envs import NO_ACTION, NarlEnv  # noqa: E402
from narl_highway.envs.config import ConfigError  # noqa: E402
from narl_highway.envs.rllib import NarlRLlibEnv, agent_name, parse_agent  # noqa: E402

CFG = {"scenario": "grid-1x1", "duration": 300.0, "warmup": 50.0}


def policy(agent: str, step: int) -> int:
    """Deterministic Stop/Go from the agent's name and the step: both envs can replay it."""
    rv, k = parse_agent(agent)
    return int((7 * rv + k + step) % 3 != 0)


def test_rllib_env_checker_passes():
    from ray.rllib.utils.pre_checks.env import check_multiagent_environments

    env = NarlRLlibEnv(CFG)
    check_multiagent_environments(env)
    obs, _ = env.reset(seed=1)
    assert obs and all(env.observation_spaces[a].contains(o) for a, o in obs.items())
    assert all(env.get_action_space(a).n == 2 for a in obs)


def test_rewards_sum_to_the_batched_envs_total_and_reach_their_agents():
    env = NarlRLlibEnv(CFG)
    obs, _ = env.reset(seed=3)
    per_agent, step, deferred = {}, 0, 0
    while True:
        obs, rew, term, trunc, _ = env.step({a: policy(a, step) for a in obs})
        step += 1
        deferred += len(env._held)
        assert set(rew) == set(obs) <= set(env.agents)
        for a, r in rew.items():
            per_agent[a] = per_agent.get(a, 0.0) + r
        if trunc["__all__"]:
            break
        obs = {a: o for a, o in obs.items() if not term[a]}
    assert deferred > 0  # the case RLlib would end the episode on happened

    single = NarlEnv(CFG)
    _, info = single.reset(seed=3)
    expected, total, s = {}, 0.0, 0
    while True:
        n = int(info["action_mask"].sum())
        batch = np.full(single.max_rvs, NO_ACTION)
        for j in range(n):
            batch[j] = policy(agent_name(info["rv_ids"][j], single._slot_rows["passage"][j]), s)
        _, r, _, trunc, info = single.step(batch)
        s += 1
        total += r
        tr = info["transitions"]
        for v, k, x in zip(tr.rv_id.tolist(), tr.passage.tolist(), tr.reward.tolist()):
            expected[agent_name(v, k)] = expected.get(agent_name(v, k), 0.0) + x
        if trunc:
            break
    assert s == step
    assert sum(per_agent.values()) == pytest.approx(total, abs=1e-5)
    decided = {a for a in per_agent if a in expected}
    assert decided == set(expected)  # agents that never decided (new at the time limit) get nothing
    for a in expected:
        assert per_agent[a] == pytest.approx(expected[a], abs=1e-6), a


@pytest.mark.parametrize("seed", [3, 4])
def test_rllib_episode_runs_to_the_time_limit(seed):
    """Fed to RLlib's own MultiAgentEpisode (cut into chunks as an env runner does), the
    episode is not done before the time limit, agents cut off by it are truncated (not
    terminated), and the chunks' returns sum to the episode's rewards."""
    from ray.rllib.env.multi_agent_episode import MultiAgentEpisode

    env = NarlRLlibEnv(CFG)
    obs, infos = env.reset(seed=seed)
    ep = MultiAgentEpisode(observation_space=env.observation_spaces, action_space=env.action_spaces)
    ep.add_env_reset(observations=obs, infos=infos)
    chunks, total, step = [], 0.0, 0
    while True:
        acts = {a: policy(a, step) for a in ep.get_agents_to_act()}
        assert set(acts) == set(obs)
        obs, rew, term, trunc, infos = env.step(acts)
        step += 1
        total += sum(rew.values())
        ep.add_env_step(observations=obs, actions=acts, rewards=rew, infos=infos, terminateds=term, truncateds=trunc)
        if trunc["__all__"]:
            break
        assert not ep.is_done, f"RLlib ended the episode at step {step}"
        obs = {a: o for a, o in obs.items() if not term[a]}
        if step % 25 == 0:
            chunks.append(ep)
            ep = ep.cut()
    chunks.append(ep)
    assert sum(c.get_return() for c in chunks) == pytest.approx(total, abs=1e-5)
    cut_off = [sa for a, sa in ep.agent_episodes.items() if a in obs and not term.get(a)]
    assert all(sa.is_truncated and not sa.is_terminated for sa in cut_off)
    if seed == 4:
        assert cut_off  # this seed ends with agents mid-decision


def test_bad_actions_and_config_are_clear_errors():
    env = NarlRLlibEnv(CFG)
    obs, _ = env.reset(seed=0)
    a = next(iter(obs))
    with pytest.raises(ValueError, match="got no action"):
        env.step({})
    with pytest.raises(ValueError, match="await no decision"):
        env.step({**{b: 1 for b in obs}, "rv99999_0": 1})
    env.step({b: 0 for b in obs})  # still usable
    with pytest.raises(ConfigError, match="skip_idle"):
        NarlRLlibEnv({**CFG, "skip_idle": False})
    assert parse_agent(agent_name(17, 2)) == (17, 2) and a.startswith("rv")


def test_one_tiny_rllib_training_iteration_through_the_example(capsys):
    """examples/rllib_train.py: one PPO iteration on grid-1x1 (in this process), then the
    greedy evaluation and the fair-accounting table."""
    path = Path(__file__).resolve().parents[1] / "examples" / "rllib_train.py"
    spec = importlib.util.spec_from_file_location("rllib_train", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["grid-1x1", "--iterations", "1", "--duration", "120", "--warmup", "20", "--batch", "64",
                    "--hidden", "16"])
    (row,) = out["history"]
    assert row["env_steps"] >= 64 and math.isfinite(row["loss"]) and math.isfinite(row["episode_return"])
    assert out["trained"]["passages"] > 0 and out["always_go"]["passages"] > 0
    text = capsys.readouterr().out
    for label in ("mean waiting per passage", "passages in window", "arrived", "queued for insertion",
                  "total time spent", "conflicts (controlled)", "hard collisions"):
        assert label in text
