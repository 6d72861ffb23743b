"""Train one Rainbow DQN policy shared by all RVs (NARL or Local-RL), CleanRL style.

Read top to bottom: make the vector env (``num_envs`` copies of the scenario in
lockstep, :func:`make_vector_env`) and the agent, then loop over iterations; each
iteration runs ``env_steps_per_iteration`` decision steps. At every decision step one
forward pass answers every RV awaiting a decision in every copy; the env reports the
per-RV transitions it closed (``info["transitions"]``), which feed n-step windows keyed
by (copy, RV) (:mod:`.nstep_vector`) and one prioritized replay buffer. The updates due
follow the replay ratio, gradient samples per stored transition (:mod:`.learner`); they
run in this process (``actor_learner=False``: same seed, same result; ``num_envs=1`` with
``replay_ratio=None`` is the trainer before the vector env, to the bit) or in a learner
process while this one steps the envs (``actor_learner=True``: two cores, not
bit-reproducible). At an episode's time limit (all copies end together) the open n-step
windows are emitted with bootstrapping (truncation, not termination); on reset nothing
partial crosses over, so no transition straddles two episodes.

A checkpoint (agent, optimizer, noise generator, config, observation layout, scenario,
and the loop's state: iteration, step and episode counters, arguments) is one file
written atomically every ``checkpoint_every`` iterations and at the end, so weights and
iteration can never be out of step; ``state.json`` beside it repeats the loop's state
for reading (resume reads the checkpoint; runs from before it held the state read
``state.json``). ``resume=True`` continues from the last checkpoint and purges the
TensorBoard scalars that the interrupted run logged after it; a run dir that holds a
run is never written over unless ``overwrite=True`` (which removes that run's files
first). At the end ``policy.pt`` holds the online network alone in float16, the small
file to ship and evaluate. The replay buffer is not saved (it can be GBs): a resumed run
refills it for ``learning_starts`` transitions before learning again.
"""
from __future__ import annotations

import json
import shutil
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
    overwrite: bool = False
    """replace the run already in ``run_dir`` (its checkpoint, state, policy and TensorBoard logs)"""
    num_envs: int = 1
    """copies of the scenario stepped in lockstep (seeds seed + i); one forward pass serves all their RVs"""
    actor_learner: bool = False
    """True: a learner process runs the updates while this process steps the envs (two cores,
    not bit-reproducible); False: one process, same seed same result"""
    threads: int = 1
    """torch threads for the updates on CPU: 1 suits small batches (extra threads only add
    overhead there); 2 pays from batch 512 on (1.6x the updates/s at 512 on 2 cores, measured)"""
    env: dict[str, Any] = field(default_factory=dict)
    """further env config overrides (nested dicts merge with the env defaults)"""
    rainbow: RainbowConfig = field(default_factory=RainbowConfig)
    """the agent's hyperparameters"""

    def validate(self) -> None:
        if self.policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {self.policy!r}")
        if not (0.0 <= float(self.rv_rate) <= 1.0):
            raise ValueError(f"rv_rate must be in [0, 1], got {self.rv_rate!r}")
        if float(self.rv_rate) == 0.0:
            raise ValueError("rv_rate 0 gives no RVs: there is no policy to train (give --rv-rate a share above 0)")
        if self.resume and self.overwrite:
            raise ValueError("--resume and --overwrite both given: continue the run in run_dir or replace it, not both")
        if int(self.iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got {self.iterations!r}")
        if isinstance(self.num_envs, bool) or not isinstance(self.num_envs, int) or self.num_envs < 1:
            raise ValueError(f"num_envs must be an integer >= 1, got {self.num_envs!r}")
        if self.backend == "sumo" and self.num_envs > 1:
            raise ValueError("--num-envs above 1 needs the light backend: libsumo runs one simulation per process")
        if isinstance(self.threads, bool) or not isinstance(self.threads, int) or self.threads < 1:
            raise ValueError(f"threads must be an integer >= 1, got {self.threads!r}")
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


def make_vector_env(args: TrainArgs):
    """The vector env the trainer steps (the one place that picks the implementation):
    ``num_envs`` copies in lockstep, ragged rows ordered by (env_index, rv_id). Several
    copies on the light engine run as one batched engine state (``NarlVectorEnv``, the
    gymnasium vector entry point); one copy, or the SUMO backend, runs as single envs in
    lockstep (``SyncNarlVectorEnv``: with one copy, exactly the single env, step for step)."""
    import gymnasium as gym

    from ..envs.registration import register_envs
    from ..envs.vector_sync import SyncNarlVectorEnv

    env_id, config = env_id_and_config(args.scenario, args.policy, args.rv_rate, args.backend, args.duration,
                                       args.seed, args.env)
    if int(args.num_envs) > 1 and args.backend == "light":
        register_envs()
        return gym.make_vec(env_id, num_envs=int(args.num_envs), vectorization_mode="vector_entry_point",
                            config=config)
    return SyncNarlVectorEnv(env_id, num_envs=int(args.num_envs), config=config)


def checkpoint_metadata(env, args: TrainArgs) -> dict:
    """What a checkpoint must match to be evaluated on an env: scenario and observation layout."""
    return {"scenario": env.scenario.name, "policy": args.policy, "obs_type": env.config["observation"]["type"],
            "obs_dim": int(env.obs_dim), "controlled": list(env.inter.ids), "max_directions": int(env.inter.max_directions),
            # what PolicyController needs to build the same rows from the engine
            "observation": dict(env.config["observation"]),
            # a policy trained behind a shield is run behind it (PolicyController)
            "action_shield": env.config["action_shield"]}


def training_seeds(seed: int, episodes: int, num_envs: int) -> list[int]:
    """The first and last episode seed a training has run so far, the running episodes
    included: episodes are seeded ``seed, seed + 1, ...`` in turn (copy ``i`` of a batch
    ``seed + episodes + i``). A checkpoint records it so that an evaluation can say when
    its seeds are not held out (:func:`narl_highway.agents.evaluate.training_seed_notes`)."""
    return [int(seed), int(seed + episodes + num_envs - 1)]


def train(args: TrainArgs, progress: bool = True) -> dict:
    import torch
    from tqdm import tqdm

    from ..extras import require

    require("tensorboard", "training (its TensorBoard scalars)")
    from torch.utils.tensorboard import SummaryWriter

    from .learner import AsyncLearner, SyncLearner, UpdateSchedule
    from .nstep_vector import VectorNStep
    from .rainbow import RainbowAgent, resolve_device
    from .replay import linear_beta

    args.validate()
    cfg = args.rainbow.replace(device=args.device, seed=args.seed)
    device = resolve_device(cfg.device)  # clear error for cuda without a GPU, before any work
    if device.type == "cpu":
        torch.set_num_threads(args.threads)  # 1 by default: at small batches threads only add overhead
    run_dir = Path(args.run_dir)
    ckpt_path, state_path = run_dir / "checkpoint.pt", run_dir / "state.json"
    # the env first (it validates the env config: a bad reward weight is refused with
    # nothing written), then the run dir, before any training work
    venv = make_vector_env(args)
    try:
        _check_run_dir(args)  # nothing in run_dir is touched if it fails
    except ValueError:
        venv.close()  # a SUMO env holds this process's one libsumo
        raise
    env = venv.template  # one copy: the layout and metadata every copy shares
    meta = checkpoint_metadata(env, args)
    start_iter, global_step, episodes, transitions = 0, 0, 0, 0
    if args.resume:
        agent = RainbowAgent.load(ckpt_path, device=args.device)
        state = agent.train_state
        if state is None:  # a run from before the state went into the checkpoint
            if not state_path.is_file():
                raise ValueError(f"cannot resume {run_dir}: {ckpt_path.name} holds no training state and there is "
                                 f"no {state_path.name} beside it")
            state = json.loads(state_path.read_text())
        _check_resume_args(state.get("args", {}), _jsonable(args), run_dir)
        _check_fits(agent, ckpt_path, env.obs_dim, meta)
        start_iter, global_step, episodes = state["iteration"], state["global_step"], state["episodes"]
        transitions = state.get("transitions", 0)
    else:
        agent = RainbowAgent(env.obs_dim, 2, cfg, seed=args.seed)
        if args.overwrite:
            _remove_run(run_dir)  # only now: every check above passed, the new run starts
    if args.actor_learner:
        learner = AsyncLearner(agent, agent.cfg, env.obs_dim, args.seed, resume_path=ckpt_path if args.resume else None)
    else:
        learner = SyncLearner(agent, agent.cfg, env.obs_dim, args.seed + 1)
    schedule = UpdateSchedule(agent.cfg)
    nstep = VectorNStep(cfg.n_step, cfg.gamma, env.obs_dim, venv.num_envs)
    # on resume, hide what the interrupted run logged after its checkpoint (the discarded
    # timeline): TensorBoard drops every earlier event at a step >= purge_step; the
    # checkpoint's own step was logged before it was written, so it is kept
    writer = SummaryWriter(str(run_dir / "tb"), purge_step=global_step + 1 if args.resume else None)
    total_steps = args.iterations * cfg.env_steps_per_iteration

    def add(tr, terminated) -> int:
        return learner.add(nstep.add(tr.env_index, tr.rv_id, tr.obs, tr.action, tr.reward, tr.next_obs, terminated))

    obs, info = venv.reset(seed=args.seed + episodes)  # copy i: seed + episodes + i
    t0, steps0, updates0, trans0 = time.perf_counter(), global_step, learner.num_updates, transitions
    carry = 0
    bar = tqdm(range(start_iter, args.iterations), desc=f"train {args.policy} on {meta['scenario']} x{venv.num_envs}",
               disable=not progress, initial=start_iter, total=args.iterations)
    try:
        for iteration in bar:
            for _ in range(cfg.env_steps_per_iteration):
                # one forward pass for every RV awaiting a decision in every copy
                actions = learner.policy.act(obs) if len(obs) else np.zeros(0, np.int64)
                obs, _, _, truncated, info = venv.step(actions)
                global_step += 1
                tr = info["transitions"]
                stored = 0
                if tr.n:
                    keep = ~tr.truncated
                    stored += add(tr.select(keep), tr.terminated[keep])
                    if (~keep).any():  # time limit: bootstrap the open windows, do not treat as terminal
                        stored += add(tr.select(~keep), np.zeros(int((~keep).sum()), bool))
                transitions += stored
                beta = linear_beta(min(1.0, global_step / total_steps), cfg.per_beta0, cfg.per_beta_final)
                learner.update(schedule.due(global_step, stored + carry, len(learner)), beta)
                carry = 0
                if truncated.any():  # every copy ended; the vector env has reset them (same step)
                    carry = learner.add(nstep.drop_all())  # their updates fall due at the next step
                    transitions += carry
                    nstep.clear()
                    episodes += venv.num_envs
                    _log_episodes(writer, info.get("metrics", []), global_step, transitions)
            _log_iteration(writer, learner, global_step, transitions, time.perf_counter() - t0, global_step - steps0,
                           learner.num_updates - updates0, bar)
            if (iteration + 1) % args.checkpoint_every == 0 or iteration + 1 == args.iterations:
                state = {"iteration": iteration + 1, "global_step": global_step, "episodes": episodes,
                         "transitions": transitions, "args": _jsonable(args)}
                meta["training_seeds"] = training_seeds(args.seed, episodes, venv.num_envs)
                writer.flush()  # the scalars up to the checkpoint are on disk with it (later ones a resume purges)
                learner.save(ckpt_path, metadata=meta, train_state=state)  # weights and loop state: one file
                atomic_write_text(state_path, json.dumps(state, indent=1))  # the same, for reading
        # the shippable policy: online network only, float16 (a few MB; cannot resume training)
        learner.save(run_dir / "policy.pt", metadata=meta, policy_only=True, half=True)
    finally:
        writer.close()
        updates = learner.num_updates
        learner.close()
        venv.close()
    wall = time.perf_counter() - t0
    return {"checkpoint": str(ckpt_path), "policy": str(run_dir / "policy.pt"), "global_step": global_step,
            "updates": updates, "episodes": episodes, "transitions": transitions, "wall_s": wall,
            "env_steps_per_s": (global_step - steps0) / max(wall, 1e-9),
            "transitions_per_s": (transitions - trans0) / max(wall, 1e-9),
            "updates_per_s": (updates - updates0) / max(wall, 1e-9), "device": str(device),
            "start_iteration": start_iter, "num_envs": venv.num_envs}


_EPISODE_KEYS = ("mean_waiting", "queue_waiting", "conflicts_controlled", "passages", "arrived", "total_time_spent_h",
                 "forced_commits", "max_rv_hold")


def _log_episodes(writer, metrics: list, global_step: int, transitions: int) -> None:
    """The copies' episode summaries, averaged over the copies (one point per vector episode),
    against decision steps and against stored transitions (to compare runs of another B)."""
    for key in _EPISODE_KEYS:
        values = [float(m[key]) for m in metrics if key in m]
        if values:
            writer.add_scalar(f"charts/episode_{key}", float(np.mean(values)), global_step)
            writer.add_scalar(f"by_transitions/episode_{key}", float(np.mean(values)), transitions)


def _log_iteration(writer, learner, global_step, transitions, dt, steps, updates, bar) -> None:
    dt = max(dt, 1e-9)
    sps, ups = steps / dt, updates / dt
    writer.add_scalar("charts/env_steps_per_s", sps, global_step)
    writer.add_scalar("charts/updates_per_s", ups, global_step)
    writer.add_scalar("charts/buffer_size", len(learner), global_step)
    writer.add_scalar("charts/transitions", transitions, global_step)
    last = learner.last
    if last:
        writer.add_scalar("losses/loss", last["loss"], global_step)
        writer.add_scalar("losses/mean_q", last["mean_q"], global_step)
    bar.set_postfix(steps=global_step, sps=f"{sps:.0f}", ups=f"{ups:.1f}", loss=f"{last.get('loss', float('nan')):.3f}")


_RUN_FILES = ("checkpoint.pt", "state.json", "policy.pt", "tb")  # what a run writes in its run dir


def _run_files(run_dir: Path) -> list[str]:
    """The run files present in ``run_dir`` (an empty ``tb`` folder is no run)."""
    present = []
    for name in _RUN_FILES:
        p = run_dir / name
        if p.is_symlink() or (p.exists() and not (p.is_dir() and not any(p.iterdir()))):
            present.append(name)
    return present


def _check_run_dir(args: TrainArgs) -> None:
    """Refuse a run dir that cannot hold a run, a run that would be written over, and a
    resume with nothing to resume; then make the folder."""
    run_dir = Path(args.run_dir)
    for p in (run_dir, *run_dir.parents):  # the nearest existing one must be a folder
        if p.exists():
            if not p.is_dir():
                where = "" if p == run_dir else f": {p} is a file"
                raise ValueError(f"run dir {run_dir} is not a folder{where}; give --run-dir a folder")
            break
    present = _run_files(run_dir)
    if args.resume:
        if not (run_dir / "checkpoint.pt").is_file():
            what = "does not exist" if not run_dir.exists() else "has no checkpoint.pt"
            hint = ("start with --overwrite to replace what is there" if present else "start without --resume")
            raise ValueError(f"nothing to resume: run dir {run_dir} {what}; {hint}")
    elif present and not args.overwrite:
        raise ValueError(f"run dir {run_dir} already holds a run ({', '.join(present)}): pass --resume to continue it, "
                         f"--overwrite to replace it, or give another --run-dir")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ValueError(f"cannot make run dir {run_dir}: {exc.strerror}") from None


def _remove_run(run_dir: Path) -> None:
    """Remove the run files of ``run_dir`` and nothing else; the checkpoint goes first, so
    an interrupted removal never leaves a resumable mix of two runs."""
    for name in _RUN_FILES:
        p = run_dir / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.is_symlink() or p.exists():
            p.unlink()


def _check_fits(agent, path: Path, obs_dim: int, meta: dict) -> None:
    """The resumed checkpoint was made for this env (observation size, scenario, layout)."""
    from .rainbow import CheckpointMismatchError

    if agent.obs_dim != int(obs_dim):
        raise CheckpointMismatchError(f"{path}: checkpoint observation size obs_dim={agent.obs_dim} but the "
                                      f"environment gives obs_dim={int(obs_dim)}")
    for key, want in meta.items():
        if agent.metadata.get(key) != want:
            raise CheckpointMismatchError(f"{path}: checkpoint metadata {key!r} is {agent.metadata.get(key)!r} "
                                          f"but expected {want!r}")


_RESUME_KEYS = ("scenario", "backend", "policy", "rv_rate", "seed", "duration", "num_envs", "env", "rainbow")
_RESUME_FREE = ("rainbow.device", "rainbow.seed", "rainbow.iterations")  # may change on resume (seed: see "seed")
# the command-line option of a setting, where its name is not the setting's
_OPTION = {"rainbow.hidden_sizes": "--hidden", "rainbow.env_steps_per_iteration": "--steps-per-iteration",
           "rainbow.target_update_period": "--target-update", "env.reward.alpha": "--neighbor-weight",
           "env.reward.local_waiting": "--local-waiting", "env.reward.conflict_penalty": "--conflict-penalty",
           "env.action_shield": "--action-shield",
           "env.warmup": "--warmup", "env.demand_scale": "--demand-scale",
           "rainbow.replay_ratio": "--replay-ratio", "num_envs": "--num-envs"}
_SAME_NAME = ("scenario", "backend", "policy", "rv_rate", "seed", "duration", "rainbow.learning_starts",
              "rainbow.buffer_capacity", "rainbow.batch_size", "rainbow.train_frequency", "rainbow.gamma")


def _pruned(value):
    """``value`` without None entries and empty dicts (an unset option equals an absent one)."""
    if isinstance(value, dict):
        out = {k: _pruned(v) for k, v in value.items() if v is not None}
        return {k: v for k, v in out.items() if v != {}}
    return value


def _flat(value, prefix: str = "") -> dict:
    """Nested dicts as {"a.b": leaf}."""
    if isinstance(value, dict):
        return {k2: v2 for k, v in value.items() for k2, v2 in _flat(v, f"{prefix}{k}.").items()}
    return {prefix[:-1]: value}


def _check_resume_args(saved: dict, now: dict, run_dir: Path) -> None:
    """Resuming under other settings would continue a different experiment: refuse it,
    naming each setting (and its option) with the run's value and the one given now."""
    old = _flat({k: _pruned(saved[k]) for k in _RESUME_KEYS if k in saved})
    new = _flat({k: _pruned(now[k]) for k in _RESUME_KEYS if k in saved})
    diff = [k for k in sorted(set(old) | set(new)) if k not in _RESUME_FREE and old.get(k) != new.get(k)]
    if diff:
        def name(k):
            option = _OPTION.get(k) or ("--" + k.split(".")[-1].replace("_", "-") if k in _SAME_NAME else None)
            return f"{k} ({option})" if option else k

        detail = "; ".join(f"{name(k)}: {old.get(k, 'unset')!r} in the run, {new.get(k, 'unset')!r} now" for k in diff)
        raise ValueError(f"cannot resume {run_dir} with other settings ({detail}); resume with the run's settings or "
                         f"use another --run-dir")


def _jsonable(args: TrainArgs) -> dict:
    """The arguments as plain JSON data (tuples as lists), the same read back from the
    checkpoint or from state.json."""
    d = asdict(args)
    d["rainbow"] = args.rainbow.to_dict()
    return json.loads(json.dumps(d))
