"""The vector trainer: B = 1 is today's trainer, the replay ratio, actor/learner, resume."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.learner import UpdateSchedule
from narl_highway.agents.policy import PolicyController
from narl_highway.agents.train import TrainArgs, make_env, train

TINY = dict(hidden_sizes=(32, 32, 32), buffer_capacity=5000, learning_starts=64, batch_size=16,
            env_steps_per_iteration=40, target_update_period=50)


def _args(tmp_path, name="run", iterations=2, rainbow=None, **kw):
    cfg = RainbowConfig(**{**TINY, **(rainbow or {})})
    return TrainArgs(scenario="grid-1x1", policy="narl", iterations=iterations, run_dir=str(tmp_path / name),
                     duration=60.0, checkpoint_every=1, env={"warmup": 20.0}, rainbow=cfg, **kw)


def _online(path):
    return torch.load(path, map_location="cpu", weights_only=True)["online"]


def _reference_single_env_training(args: TrainArgs):
    """Today's trainer (before the vector env), its loop as it was: one env, the per-RV
    accumulator, one update per decision step."""
    from narl_highway.agents.nstep import NStepAccumulator
    from narl_highway.agents.rainbow import RainbowAgent
    from narl_highway.agents.replay import PrioritizedReplayBuffer, linear_beta

    cfg = args.rainbow.replace(device=args.device, seed=args.seed)
    env = make_env(args)
    agent = RainbowAgent(env.obs_dim, 2, cfg, seed=args.seed)
    buffer = PrioritizedReplayBuffer(cfg.buffer_capacity, env.obs_dim, alpha=cfg.per_alpha, eps=cfg.per_eps,
                                     seed=args.seed + 1)
    nstep = NStepAccumulator(cfg.n_step, cfg.gamma, env.obs_dim)
    total = args.iterations * cfg.env_steps_per_iteration

    def store(b):
        if len(b):
            buffer.add_batch(**b.replay_kwargs())

    episodes, step = 0, 0
    obs, info = env.reset(seed=args.seed)
    for _ in range(total):
        n = int(info["action_mask"].sum())
        actions = np.full(env.max_rvs, -1, np.int64)
        if n:
            actions[:n] = agent.act(obs[:n])
        obs, _, terminated, truncated, info = env.step(actions)
        step += 1
        tr = info["transitions"]
        if tr.n:
            keep = ~tr.truncated
            store(nstep.add(tr.rv_id[keep].tolist(), tr.obs[keep], tr.action[keep], tr.reward[keep],
                            tr.next_obs[keep], tr.terminated[keep]))
            if (~keep).any():
                store(nstep.add(tr.rv_id[~keep].tolist(), tr.obs[~keep], tr.action[~keep], tr.reward[~keep],
                                tr.next_obs[~keep], np.zeros(int((~keep).sum()), bool)))
        if len(buffer) >= cfg.learning_starts and step % cfg.train_frequency == 0:
            agent.train_step(buffer, linear_beta(min(1.0, step / total), cfg.per_beta0, cfg.per_beta_final))
        if terminated or truncated:
            store(nstep.drop_all())
            nstep.clear()
            episodes += 1
            obs, info = env.reset(seed=args.seed + episodes)
    return agent, episodes


def test_one_copy_one_update_per_step_is_todays_trainer_to_the_bit(tmp_path, one_torch_thread):
    args = _args(tmp_path, iterations=3, rainbow={"replay_ratio": None})
    r = train(args, progress=False)
    ref, episodes = _reference_single_env_training(_args(tmp_path, iterations=3, rainbow={"replay_ratio": None}))
    assert episodes >= 1 and r["episodes"] == episodes  # an episode boundary (autoreset) is inside the run
    assert r["updates"] == ref.num_updates > 0
    got = _online(tmp_path / "run" / "checkpoint.pt")
    for name, t in ref.online.state_dict().items():
        assert torch.equal(got[name], t), name


def test_update_schedule_counts_samples_per_transition():
    cfg = RainbowConfig(**{**TINY, "replay_ratio": 4.0})  # 4 samples per transition, batch 16: one update per 4
    s = UpdateSchedule(cfg)
    assert s.due(1, 100, 10) == 0  # before learning_starts nothing is due, nor owed later
    assert [s.due(2 + i, 3, 100) for i in range(8)] == [0, 1, 1, 1, 0, 1, 1, 1]  # 0.75 a step: 24 transitions, 6 updates
    legacy = UpdateSchedule(RainbowConfig(**{**TINY, "replay_ratio": None, "train_frequency": 2}))
    assert [legacy.due(i, 50, 100) for i in (1, 2, 3, 4)] == [0, 1, 0, 1]


def _ratio_bounds(r, ratio, bs=16, starts=64):
    """Updates for a run's stored transitions at a replay ratio (the first learning_starts
    earn none; one step's worth may still be owed at the end)."""
    lo = (r["transitions"] - starts - 60) * ratio / bs - 1
    hi = r["transitions"] * ratio / bs
    return lo <= r["updates"] <= hi


def test_vector_training_keeps_the_replay_ratio_is_deterministic_and_resumes(tmp_path, one_torch_thread):
    a = train(_args(tmp_path, "a", num_envs=3, rainbow={"replay_ratio": 2.0}), progress=False)
    b = train(_args(tmp_path, "b", num_envs=3, rainbow={"replay_ratio": 2.0}), progress=False)
    assert a["episodes"] % 3 == 0 and a["episodes"] >= 3 and a["updates"] > 0
    assert _ratio_bounds(a, 2.0)
    wa, wb = _online(tmp_path / "a" / "checkpoint.pt"), _online(tmp_path / "b" / "checkpoint.pt")
    assert all(torch.equal(wa[k], wb[k]) for k in wa)  # same seed, same result
    r = train(_args(tmp_path, "a", iterations=3, num_envs=3, rainbow={"replay_ratio": 2.0}, resume=True), progress=False)
    assert r["global_step"] == 120 and r["start_iteration"] == 2
    with pytest.raises(ValueError, match=r"num_envs \(--num-envs\): 3 in the run, 2 now"):
        train(_args(tmp_path, "a", iterations=4, num_envs=2, rainbow={"replay_ratio": 2.0}, resume=True), progress=False)


def test_actor_learner_trains_a_few_hundred_steps_without_nan_and_resumes(tmp_path, one_torch_thread):
    args = _args(tmp_path, iterations=3, num_envs=2, actor_learner=True,
                 rainbow={"replay_ratio": 4.0, "env_steps_per_iteration": 100})
    r = train(args, progress=False)
    assert r["global_step"] == 300 and r["updates"] > 0
    assert _ratio_bounds(r, 4.0)  # the actor waits for the learner at the end: every due update ran
    weights = _online(tmp_path / "run" / "checkpoint.pt")
    assert all(bool(torch.isfinite(t).all()) for t in weights.values() if t.is_floating_point())
    assert all(math.isfinite(v) for v in r.values() if isinstance(v, float))
    args.iterations, args.resume = 4, True
    r2 = train(args, progress=False)
    assert r2["global_step"] == 400 and r2["updates"] > r["updates"]


def test_cli_refuses_a_bad_actor_learner_value_and_a_negative_ratio(tmp_path):
    from typer.testing import CliRunner

    from narl_highway.cli import app

    for opt, want in ((["--actor-learner", "maybe"], "--actor-learner takes on or off"),
                      (["--replay-ratio", "-1"], "--replay-ratio must be a finite number >= 0"),
                      (["--threads", "0"], "threads must be an integer >= 1, got 0"),
                      (["--conflict-penalty", "-1"], "reward.conflict_penalty")):
        r = CliRunner().invoke(app, ["train", "--scenario", "grid-1x1", "--run-dir", str(tmp_path / "r"), *opt])
        assert r.exit_code == 2 and want in r.output, r.output
        assert not (tmp_path / "r").exists()


def test_cli_trains_with_the_defaults_and_with_a_shield_and_a_conflict_cost(tmp_path):
    """Unset reward options are the env's defaults; set ones reach the checkpoint."""
    from typer.testing import CliRunner

    from narl_highway.cli import app

    tiny = ["--scenario", "grid-1x1", "--policy", "local", "--iterations", "1", "--steps-per-iteration", "30",
            "--duration", "60", "--warmup", "10", "--learning-starts", "10", "--batch-size", "8", "--hidden", "8,8",
            "--buffer-capacity", "500", "--device", "cpu"]
    r = CliRunner().invoke(app, ["train", *tiny, "--run-dir", str(tmp_path / "plain")])
    assert r.exit_code == 0, r.output
    r = CliRunner().invoke(app, ["train", *tiny, "--run-dir", str(tmp_path / "shield"), "--action-shield", "fcfs",
                                 "--conflict-penalty", "5"])
    assert r.exit_code == 0, r.output
    state = json.loads((tmp_path / "shield" / "state.json").read_text())
    assert state["args"]["env"]["reward"]["conflict_penalty"] == 5.0
    assert PolicyController(tmp_path / "shield" / "policy.pt").metadata["action_shield"] == "fcfs"
    assert PolicyController(tmp_path / "plain" / "policy.pt").metadata["action_shield"] is None
    r = CliRunner().invoke(app, ["train", *tiny, "--run-dir", str(tmp_path / "bad"), "--action-shield", "psychic"])
    assert r.exit_code == 2 and "action_shield" in r.output and not (tmp_path / "bad").exists()


def test_several_copies_on_sumo_are_refused_before_any_work(tmp_path):
    with pytest.raises(ValueError, match="libsumo runs one simulation per process"):
        train(_args(tmp_path, backend="sumo", num_envs=2), progress=False)
    assert not (tmp_path / "run").exists()
