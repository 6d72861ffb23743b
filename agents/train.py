"""Train one Rainbow DQN policy shared by all RVs (NARL or Local-RL), CleanRL style.

Read top to bottom: make the env and the agent, then loop over iterations; each
iteration runs ``env_steps_per_iteration`` decision steps. At every decision step one
forward pass answers every RV awaiting a decision; the env reports the per-RV
transitions it closed (``info["transitions"]``), which feed per-RV n-step accumulators
and one prioritized replay buffer. At an episode's time limit the open n-step windows
are emitted with bootstrapping (truncation, not termination); on reset nothing partial
crosses over, so no transition straddles two episodes.

Checkpoints (agent, optimizer, noise generator, config, observation layout, scenario)
and a JSON state file are written atomically every ``checkpoint_every`` iterations and
at the end; ``resume=True`` continues from the last one. At the end ``policy.pt`` holds
the online network alone in float16, the small file to ship and evaluate. The replay buffer is not saved
(it can be GBs): a resumed run refills it for ``learning_starts`` transitions before
learning again.
"""
from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..fileio import atomic_write_text
from .config import RainbowConfig

POLICIES = ("narl", "local")


@dataclass
class TrainArgs:
    scenario: str = "colorado_springs"
    """scenario name (``colorado_springs``, ``grid-RxC``) or folder"""
    backend: str = "light"
    """simulation backend: ``light`` (the engine) or ``sumo``"""
    policy: str = "narl"
    """``narl`` (neighbor-aware observation and reward) or ``local`` (Local-RL, Wang et al.)"""
    rv_rate: float = 0.6
    """share of RVs among departures"""
    iterations: int = 1000
    """training iterations (the paper's 1,000); one = ``rainbow.env_steps_per_iteration`` decision steps"""
    seed: int = 0
    """seeds the agent, the replay sampling and the env's departures"""
    device: str = "auto"
    """``auto`` | ``cpu`` | ``cuda``"""
    run_dir: str = "runs/train"
    """where checkpoints, state and TensorBoard scalars go"""
    duration: float = 1500.0
    """simulated seconds per training episode"""
    checkpoint_every: int = 50
    """iterations between checkpoints"""
    resume: bool = False
    """continue from ``run_dir``'s last checkpoint"""
    env: dict[str, Any] = field(default_factory=dict)
    """further env config overrides (nested dicts merge with the env defaults)"""
    rainbow: RainbowConfig = field(default_factory=RainbowConfig)
    """the agent's hyperparameters"""

    def validate(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if not (0.0 <= float(self.rv_rate) <= 1.0):
            raise ValueError(f"rv_rate must be in [0, 1], got {self.rv_rate!r}")
        if int(self.iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations!r}")
        if int(self.checkpoint_every) < 1:
            raise ValueError(f"checkpoint_every must be >= 1, got {self.checkpoint_every!r}")
        self.rainbow.validate()


def env_id_and_config(scenario: str, policy: str, rv_rate: float, backend: str, duration: float, seed: int,
                      extra: dict | None = None) -> tuple[str, dict]:
    """The registered env id and config that train and evaluate use for a scenario."""
    config = {"backend": backend, "rv_rate": rv_rate, "duration": duration, "seed": seed, "junction_mode": "rv",
              "observation": {"type": "NARL" if policy == "narl" else "LocalRL"}}
    if scenario == "colorado_springs":
        env_id = "narl-colorado-v0"
    elif scenario.startswith("grid-"):
        env_id = "narl-grid-v0"
        config["scenario"] = scenario
    else:
        env_id = "narl-single-v0"
        config["scenario"] = scenario
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(config.get(key), dict):
            config[key] = {**config[key], **value}
        else:
            config[key] = value
    return env_id, config


def make_env(args: TrainArgs):
    import gymnasium as gym

    from ..envs.registration import register_envs

    register_envs()
    env_id, config = env_id_and_config(args.scenario, args.policy, args.rv_rate, args.backend, args.duration,
                                       args.seed, args.env)
    return gym.make(env_id, config=config).unwrapped


def checkpoint_metadata(env, args: TrainArgs) -> dict:
    """What a checkpoint must match to be evaluated on an env: scenario and observation layout."""
    return {"scenario": env.scenario.name, "policy": args.policy, "obs_type": env.config["observation"]["type"],
            "obs_dim": int(env.obs_dim), "controlled": list(env.inter.ids), "max_directions": int(env.inter.max_directions)}


def train(args: TrainArgs, progress: bool = True) -> dict:
    import torch
    from tqdm import tqdm

    from ..extras import require

    require("tensorboard", "training (its TensorBoard scalars)")
    from torch.utils.tensorboard import SummaryWriter

    from .nstep import NStepAccumulator
    from .rainbow import RainbowAgent, resolve_device
    from .replay import PrioritizedReplayBuffer, linear_beta

    args.validate()
    cfg = args.rainbow.replace(device=args.device, seed=args.seed)
    device = resolve_device(cfg.device)  # clear error for cuda without a GPU, before any work
    if device.type == "cpu":
        torch.set_num_threads(1)  # small networks: threads only add overhead (measured 40x on 2 cores)
    run_dir = Path(args.run_dir)
    ckpt_path, state_path = run_dir / "checkpoint.pt", run_dir / "state.json"

    env = make_env(args)
    meta = checkpoint_metadata(env, args)
    start_iter, global_step, episodes = 0, 0, 0
    if args.resume and ckpt_path.exists():
        agent = RainbowAgent.load(ckpt_path, expected_obs_dim=env.obs_dim, expected_metadata=meta, device=args.device)
        state = json.loads(state_path.read_text())
        _check_resume_args(state.get("args", {}), _jsonable(args), run_dir)
        start_iter, global_step, episodes = state["iteration"], state["global_step"], state["episodes"]
    else:
        agent = RainbowAgent(env.obs_dim, 2, cfg, seed=args.seed)
    buffer = PrioritizedReplayBuffer(cfg.buffer_capacity, env.obs_dim, alpha=cfg.per_alpha, eps=cfg.per_eps,
                                     seed=args.seed + 1)
    nstep = NStepAccumulator(cfg.n_step, cfg.gamma, env.obs_dim)
    writer = SummaryWriter(str(run_dir / "tb"))
    total_steps = args.iterations * cfg.env_steps_per_iteration

    def store(batch) -> None:
        if len(batch):
            buffer.add_batch(**batch.replay_kwargs())

    obs, info = env.reset(seed=args.seed + episodes)
    t0, steps0, updates0 = time.perf_counter(), global_step, agent.num_updates
    last = {}
    bar = tqdm(range(start_iter, args.iterations), desc=f"train {args.policy} on {meta['scenario']}",
               disable=not progress, initial=start_iter, total=args.iterations)
    for iteration in bar:
        for _ in range(cfg.env_steps_per_iteration):
            # one forward pass for every RV awaiting a decision (they are the first n rows)
            n = int(info["action_mask"].sum())
            actions = np.full(env.max_rvs, -1, np.int64)
            if n:
                actions[:n] = agent.act(obs[:n])
            obs, _, terminated, truncated, info = env.step(actions)
            global_step += 1
            tr = info["transitions"]
            if tr.n:
                keep = ~tr.truncated
                store(nstep.add(tr.rv_id[keep].tolist(), tr.obs[keep], tr.action[keep], tr.reward[keep],
                                tr.next_obs[keep], tr.terminated[keep]))
                if (~keep).any():  # time limit: bootstrap the open windows, do not treat as terminal
                    store(nstep.add(tr.rv_id[~keep].tolist(), tr.obs[~keep], tr.action[~keep], tr.reward[~keep],
                                    tr.next_obs[~keep], np.zeros(int((~keep).sum()), bool)))
            if len(buffer) >= cfg.learning_starts and global_step % cfg.train_frequency == 0:
                beta = linear_beta(min(1.0, global_step / total_steps), cfg.per_beta0, cfg.per_beta_final)
                last = agent.train_step(buffer, beta)
            if terminated or truncated:
                store(nstep.drop_all())
                nstep.clear()
                m = info.get("metrics", {})
                episodes += 1
                for key in ("mean_waiting", "queue_waiting", "conflicts_controlled", "passages", "arrived",
                            "total_time_spent_h", "forced_commits", "max_rv_hold"):
                    if key in m:
                        writer.add_scalar(f"charts/episode_{key}", float(m[key]), global_step)
                obs, info = env.reset(seed=args.seed + episodes)
        dt = max(time.perf_counter() - t0, 1e-9)
        sps, ups = (global_step - steps0) / dt, (agent.num_updates - updates0) / dt
        writer.add_scalar("charts/env_steps_per_s", sps, global_step)
        writer.add_scalar("charts/updates_per_s", ups, global_step)
        writer.add_scalar("charts/buffer_size", len(buffer), global_step)
        if last:
            writer.add_scalar("losses/loss", last["loss"], global_step)
            writer.add_scalar("losses/mean_q", last["mean_q"], global_step)
        bar.set_postfix(steps=global_step, sps=f"{sps:.0f}", ups=f"{ups:.1f}", loss=f"{last.get('loss', float('nan')):.3f}")
        if (iteration + 1) % args.checkpoint_every == 0 or iteration + 1 == args.iterations:
            agent.save(ckpt_path, metadata=meta)
            atomic_write_text(state_path, json.dumps({"iteration": iteration + 1, "global_step": global_step,
                                                      "episodes": episodes, "args": _jsonable(args)}, indent=1))
    writer.close()
    # the shippable policy: online network only, float16 (a few MB; cannot resume training)
    agent.save(run_dir / "policy.pt", metadata=meta, policy_only=True, half=True)
    wall = time.perf_counter() - t0
    return {"checkpoint": str(ckpt_path), "policy": str(run_dir / "policy.pt"), "global_step": global_step, "updates": agent.num_updates,
            "episodes": episodes, "wall_s": wall, "env_steps_per_s": (global_step - steps0) / max(wall, 1e-9),
            "updates_per_s": (agent.num_updates - updates0) / max(wall, 1e-9), "device": str(device)}


_RESUME_KEYS = ("scenario", "backend", "policy", "rv_rate", "seed", "duration", "env")


def _pruned(value):
    """``value`` without None entries and empty dicts (an unset option equals an absent one)."""
    if isinstance(value, dict):
        out = {k: _pruned(v) for k, v in value.items() if v is not None}
        return {k: v for k, v in out.items() if v != {}}
    return value


def _check_resume_args(saved: dict, now: dict, run_dir: Path) -> None:
    """Resuming under other settings would continue a different experiment: refuse it."""
    diff = [k for k in _RESUME_KEYS if k in saved and _pruned(saved[k]) != _pruned(now[k])]
    if diff:
        detail = ", ".join(f"{k}: {_pruned(saved[k])!r} in the run, {_pruned(now[k])!r} now" for k in diff)
        raise ValueError(f"cannot resume {run_dir} with other settings ({detail}); use another --run-dir")


def _jsonable(args: TrainArgs) -> dict:
    d = asdict(args)
    d["rainbow"] = args.rainbow.to_dict()
    return d
