"""Train Stable-Baselines3 PPO on the single-agent view (one joint Stop/Go vector for every
awaiting RV), then run it deterministically for one episode beside always-Go (same seed)
and print the fair-accounting table.

    pip install -e ".[sb3]"
    python examples/sb3_ppo.py grid-1x1 --timesteps 20000

SB3's DQN takes only a Discrete action space; the single-agent view's action is a
``MultiDiscrete([2] * max_rvs)`` (rows without an awaiting RV are ignored), which SB3's
PPO and A2C take. For per-RV agents use the RLlib example (examples/rllib_train.py).
"""
from __future__ import annotations

import argparse

import numpy as np

from narl_highway.envs import NarlEnv, SingleAgentEnv


def evaluate(env: SingleAgentEnv, model, seed: int) -> dict:
    """One episode with the model's deterministic action (None: always Go); the env's metrics."""
    obs, _ = env.reset(seed=seed)
    while True:
        act = model.predict(obs, deterministic=True)[0] if model is not None else np.ones(env.action_space.shape, int)
        obs, _, term, trunc, info = env.step(act)
        if term or trunc:
            return info["metrics"]


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("scenario", nargs="?", default="grid-1x1")
    p.add_argument("--timesteps", type=int, default=20_000, help="decision steps to train on")
    p.add_argument("--duration", type=float, default=600.0, help="s per episode")
    p.add_argument("--warmup", type=float, default=100.0, help="s: start of the measurement window")
    p.add_argument("--n-steps", type=int, default=512, help="decision steps per PPO rollout")
    p.add_argument("--hidden", default="64,64", help="hidden layer sizes")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    if a.timesteps < 1 or a.n_steps < 2:
        p.error("--timesteps must be at least 1 and --n-steps at least 2")
    from rich.console import Console
    from stable_baselines3 import PPO

    from narl_highway.tables import metrics_table

    config = {"scenario": a.scenario, "duration": a.duration, "warmup": a.warmup, "seed": a.seed}
    hidden = [int(h) for h in a.hidden.split(",") if h]
    model = PPO("MlpPolicy", SingleAgentEnv(NarlEnv(config)), n_steps=a.n_steps, batch_size=max(2, a.n_steps // 4),
                policy_kwargs={"net_arch": hidden}, seed=a.seed, device="cpu", verbose=0)
    model.learn(total_timesteps=a.timesteps)
    env = SingleAgentEnv(NarlEnv(config))
    seed = 10_000 + a.seed  # an episode the training did not see
    trained, always_go = evaluate(env, model, seed), evaluate(env, None, seed)
    Console().print(metrics_table([("SB3 PPO", trained), ("always Go", always_go)],
                                   f"{a.scenario}, {a.duration:.0f} s, seed {seed}, {model.num_timesteps} steps trained"))
    print(f"{a.scenario}: mean waiting {trained['mean_waiting']:.2f} s over {trained['passages']} passages "
          f"(always Go: {always_go['mean_waiting']:.2f} s over {always_go['passages']})")
    return {"timesteps": int(model.num_timesteps), "trained": trained, "always_go": always_go}


if __name__ == "__main__":
    main()
