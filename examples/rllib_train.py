"""Train the shared Stop/Go policy with RLlib PPO on the multi-agent adapter, then run it
greedily for one episode beside always-Go (same seed) and print the fair-accounting table.

    pip install -e ".[rllib]"
    python examples/rllib_train.py grid-1x1 --iterations 20
    python examples/rllib_train.py grid-2x2 --env-runners 2
    python examples/rllib_train.py colorado_springs --address auto --env-runners 16   # on a Ray cluster

Agents are per-RV decision episodes (narl_highway/envs/rllib.py); every agent uses one
policy. ``--env-runners 0`` samples in this process.
"""
from __future__ import annotations

import argparse
import math

import numpy as np

from narl_highway.envs.rllib import POLICY_ID, NarlRLlibEnv, shared_policy


def algo_config(env_config: dict, env_runners: int, batch: int, hidden: list[int], seed: int):
    # PPO: RLlib 2.61's DQN replay buffer (MultiAgentEpisodeReplayBuffer) fails concatenating
    # episode chunks of agents that skip env steps (KeyError in _copy_hanging), as ours do
    from ray.rllib.algorithms.ppo import PPOConfig

    cfg = (PPOConfig().training(train_batch_size_per_learner=batch, minibatch_size=max(1, batch // 2), num_epochs=2)
           .environment(NarlRLlibEnv, env_config=env_config)
           .env_runners(num_env_runners=env_runners, rollout_fragment_length=batch)
           .rl_module(model_config={"fcnet_hiddens": hidden})
           .debugging(seed=seed))  # one seed per env runner and copy (else all replay one episode)
    return shared_policy(cfg)


def greedy_episode(env: NarlRLlibEnv, module, seed: int) -> dict:
    """One episode with the module's greedy Stop/Go (module None: always Go); the env's metrics."""
    import torch

    obs, _ = env.reset(seed=seed)
    while True:
        act = {}
        if obs and module is not None:
            names = list(obs)
            with torch.no_grad():
                out = module.forward_inference({"obs": torch.as_tensor(np.stack([obs[a] for a in names]))})
            a = out["actions"] if "actions" in out else out["action_dist_inputs"].argmax(-1)
            act = dict(zip(names, np.asarray(a).astype(int).tolist()))
        elif obs:
            act = {a: 1 for a in obs}
        obs, _, term, trunc, _ = env.step(act)
        if trunc["__all__"]:
            return env.metrics
        obs = {a: o for a, o in obs.items() if not term.get(a)}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default="grid-1x1")
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--duration", type=float, default=600.0, help="s per episode")
    p.add_argument("--warmup", type=float, default=100.0, help="s: start of the measurement window")
    p.add_argument("--batch", type=int, default=512, help="env steps per training batch")
    p.add_argument("--hidden", default="64,64", help="hidden layer sizes")
    p.add_argument("--env-runners", type=int, default=0, help="Ray actors that sample (0: this process)")
    p.add_argument("--address", default=None, help="Ray cluster address ('auto' joins a running one); default: local, one CPU per env runner")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if a.iterations < 1 or a.batch < 1 or a.env_runners < 0:
        p.error("--iterations and --batch must be at least 1, --env-runners at least 0")
    import ray
    from rich.console import Console

    from narl_highway.tables import metrics_table

    env_config = {"scenario": a.scenario, "duration": a.duration, "warmup": a.warmup}
    hidden = [int(h) for h in a.hidden.split(",") if h]
    if a.address:
        ray.init(address=a.address)
    else:
        ray.init(num_cpus=max(1, a.env_runners), include_dashboard=False, log_to_driver=False)
    try:
        algo = algo_config(env_config, a.env_runners, a.batch, hidden, a.seed).build_algo()
        history = []
        for i in range(a.iterations):
            r = algo.train()
            er, learn = r["env_runners"], r["learners"][POLICY_ID]
            row = {"iteration": i + 1, "env_steps": int(r["num_env_steps_sampled_lifetime"]),
                   "episode_return": float(er.get("episode_return_mean", math.nan)),
                   "loss": float(learn.get("total_loss", math.nan))}
            history.append(row)
            print(f"iteration {row['iteration']}: {row['env_steps']} env steps, episode return "
                  f"{row['episode_return']:.3f}, loss {row['loss']:.4f}")
        module = algo.get_module(POLICY_ID)
        env = NarlRLlibEnv(env_config)
        trained = greedy_episode(env, module, seed=10_000 + a.seed)  # a seed the training did not see
        always_go = greedy_episode(env, None, seed=10_000 + a.seed)
        algo.stop()
    finally:
        ray.shutdown()
    Console().print(metrics_table([("RLlib PPO", trained), ("always Go", always_go)],
                                   f"{a.scenario}, {a.duration:.0f} s, seed {10_000 + a.seed}"))
    print(f"{a.scenario}: mean waiting {trained['mean_waiting']:.2f} s over {trained['passages']} passages "
          f"(always Go: {always_go['mean_waiting']:.2f} s over {always_go['passages']})")
    return {"history": history, "trained": trained, "always_go": always_go}


if __name__ == "__main__":
    main()
