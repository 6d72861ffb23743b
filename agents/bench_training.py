"""``narl bench --training``: the learning half of the training benchmark.

Two tables, printed by the CLI:

* ``loop_rows``: the training loop (``train``) for B copies of a scenario, learning off
  (no update ever falls due) and on (the replay ratio, in one process or with the
  actor/learner split), plus today's trainer (B = 1, one update per decision step) as the
  baseline: decision steps/s, RV transitions/s, updates/s, samples learned/s and their
  ratios against the baseline measured in the same run;
* ``learner_rows``: the learner alone (random transitions in the replay, ``train_steps``)
  on a device at a batch size: updates/s and samples learned/s, the GPU figure at batch
  512 against the CPU's at 128, and a short training on that device.

Every figure is a rate over the loop's wall time after the env and agent are built
(their start-up is not timed); short runs on shared cores are noisy, so read the ratios.
"""
from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, replace

import numpy as np


@dataclass
class LoopCase:
    scenario: str
    num_envs: int
    learning: bool
    actor_learner: bool = False
    legacy: bool = False  # today's trainer: one update per decision step (replay_ratio None)
    label: str = ""
    batch_size: int | None = None  # None: the run's batch size
    threads: int = 1  # torch threads for the updates


def run_loop(case: LoopCase, steps: int, hidden=(512, 512, 512), batch_size: int = 256, replay_ratio: float = 4.0,
             device: str = "cpu", duration: float = 1500.0, seed: int = 0, warmup: float = 300.0,
             learning_starts: int = 64) -> dict:
    """One training run of ``steps`` decision steps after ``warmup`` s under FCFS (so the
    timed steps see a loaded network, not the empty one at t = 0); its rates."""
    from .config import RainbowConfig
    from .train import TrainArgs, train

    batch_size = case.batch_size or batch_size
    starts = learning_starts if case.learning else 10**9  # learning off: no update ever falls due
    cfg = RainbowConfig(hidden_sizes=tuple(hidden), batch_size=batch_size, learning_starts=starts,
                        buffer_capacity=200_000, env_steps_per_iteration=int(steps), iterations=1,
                        replay_ratio=None if case.legacy else replay_ratio)
    with tempfile.TemporaryDirectory() as tmp:
        args = TrainArgs(scenario=case.scenario, iterations=1, seed=seed, device=device, run_dir=tmp,
                         duration=duration, num_envs=case.num_envs, actor_learner=case.actor_learner, threads=case.threads,
                         env={"warmup": min(warmup, duration / 2), "warmup_controller": "fcfs"}, rainbow=cfg)
        r = train(args, progress=False)
    wall = max(r["wall_s"], 1e-9)
    return {"scenario": case.scenario, "B": case.num_envs, "mode": case.label, "steps_per_s": r["global_step"] / wall,
            "copy_steps_per_s": r["global_step"] * case.num_envs / wall, "transitions_per_s": r["transitions"] / wall,
            "updates_per_s": r["updates"] / wall, "samples_per_s": r["updates"] * batch_size / wall,
            "transitions": r["transitions"], "updates": r["updates"], "wall_s": wall, "batch": batch_size}


def default_cases(grid_envs=(1, 16, 64), colorado_envs=(1, 8, 16)) -> list[LoopCase]:
    cases = []
    for scenario, envs in (("grid-2x2", grid_envs), ("colorado_springs", colorado_envs)):
        cases.append(LoopCase(scenario, 1, True, legacy=True, label="today (1 update/step)"))
        for b in envs:
            cases.append(LoopCase(scenario, b, False, label="learning off"))
        for b in envs:
            cases.append(LoopCase(scenario, b, True, label="on, 1 process"))
            cases.append(LoopCase(scenario, b, True, actor_learner=True, label="on, actor/learner"))
        # fewer, larger updates on both cores: the same samples per transition at a lower cost per sample
        for batch in (512, 1024):
            cases.append(LoopCase(scenario, envs[-1], True, batch_size=batch, threads=2, label=f"on, batch {batch}, 2 threads"))
    return cases


def loop_rows(cases, steps: int = 100, replay_ratio: float | None = None, **kw) -> list[dict]:
    """Each case for ``steps`` decision steps (B > 1 with learning: ``steps // B``, at least 2:
    about the same transitions). Learning on runs at ``replay_ratio``, or where None at
    the ratio today's trainer had in this run on the same scenario (its updates x batch /
    its transitions): the same samples learned per transition, so transitions/s compare."""
    rows, today_ratio = [], {}
    for c in sorted(cases, key=lambda c: not c.legacy):  # today's trainer first: its ratio is the others'
        n = steps if (c.num_envs == 1 or not c.learning) else max(2, steps // c.num_envs)
        ratio = replay_ratio if replay_ratio is not None else today_ratio.get(c.scenario, 4.0)
        row = run_loop(c, n, replay_ratio=ratio, **kw)
        if c.legacy:
            today_ratio[c.scenario] = max(row["updates"], 1) * row["batch"] / max(row["transitions"], 1)
        row["replay_ratio"] = today_ratio.get(c.scenario, ratio) if c.legacy else (ratio if c.learning else 0.0)
        rows.append(row)
    for row in rows:  # ratios against B = 1 of the same scenario: learning off vs off, on vs today's trainer
        same = [r for r in rows if r["scenario"] == row["scenario"]]
        off = next((r for r in same if r["B"] == 1 and r["mode"] == "learning off"), None)
        today = next((r for r in same if r["mode"].startswith("today")), None)
        base = off if row["mode"] == "learning off" else today
        row["vs_B1"] = row["copy_steps_per_s"] / base["copy_steps_per_s"] if base else float("nan")
        row["transitions_vs_today"] = row["transitions_per_s"] / today["transitions_per_s"] if today else float("nan")
    return rows


# --------------------------------------------------------------------------------------
def learner_speed(device: str = "cpu", batch_size: int = 128, updates: int = 50, obs_dim: int = 40,
                  hidden=(512, 512, 512), capacity: int = 100_000, seed: int = 0) -> dict:
    """Updates/s of the learner alone: random transitions in the replay of that device."""
    import torch

    from .config import RainbowConfig
    from .learner import make_replay
    from .rainbow import RainbowAgent, resolve_device

    dev = resolve_device(device)
    if dev.type == "cpu":
        torch.set_num_threads(1)
    cfg = RainbowConfig(hidden_sizes=tuple(hidden), batch_size=batch_size, buffer_capacity=capacity, device=str(dev))
    agent = RainbowAgent(obs_dim, 2, cfg, seed=seed)
    buf = make_replay(cfg, obs_dim, seed, dev)
    rng = np.random.default_rng(seed)
    n = min(capacity, 20 * batch_size)
    buf.add_batch(rng.normal(size=(n, obs_dim)).astype(np.float32), rng.integers(0, 2, n),
                  rng.normal(size=n).astype(np.float32), rng.normal(size=(n, obs_dim)).astype(np.float32),
                  np.full(n, 0.99**3, np.float32), rng.random(n) < 0.1)
    agent.train_steps(buf, 0.4, 3)  # warm-up (allocations, kernels)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    agent.train_steps(buf, 0.4, updates)  # ends with a sync (the last metrics)
    if dev.type == "cuda":
        torch.cuda.synchronize()
    wall = max(time.perf_counter() - t0, 1e-9)
    return {"device": str(dev), "batch": batch_size, "updates_per_s": updates / wall,
            "samples_per_s": updates * batch_size / wall, "replay": type(buf).__name__}


def learner_rows(device: str, updates: int = 50, hidden=(512, 512, 512)) -> list[dict]:
    """The CPU learner at batch 128 (the baseline) and ``device``'s at 128 and 512."""
    rows = [learner_speed("cpu", 128, updates, hidden=hidden)]
    for b in (128, 512):
        if device != "cpu" or b != 128:
            rows.append(learner_speed(device, b, updates if device != "cpu" else max(5, updates // 4), hidden=hidden))
    for r in rows:
        r["vs_cpu_128"] = r["updates_per_s"] / rows[0]["updates_per_s"]
    return rows


def short_training(device: str, scenario: str = "grid-2x2", steps: int = 200, batch_size: int = 512,
                   hidden=(512, 512, 512), num_envs: int = 8) -> dict:
    """A short training on ``device`` (the replay on it where it is a GPU)."""
    return run_loop(replace(LoopCase(scenario, num_envs, True), label=f"{device}, batch {batch_size}"), steps,
                    hidden=hidden, batch_size=batch_size, device=device)


def print_tables(console, device: str = "cpu", steps: int = 100) -> None:
    """The tables of ``narl bench --training`` (``console``: a rich Console)."""
    from rich.table import Table

    from .rainbow import resolve_device

    resolve_device(device)  # a clear error for cuda without a GPU, before any work
    if steps < 10:
        raise ValueError(f"--steps must be >= 10, got {steps}")
    t = Table(title=f"training loop, 3x512 C51, batch 256 unless the mode says, {steps} decision steps a run (B > 1 learning: steps / B); "
                    f"learning at today's replay ratio (today: 1 update per decision step); ratios against B = 1 "
                    f"(learning off) or today's trainer (learning on)")
    for col in ("scenario", "B", "mode", "ratio", "steps/s", "copy-steps/s", "transitions/s", "updates/s", "samples/s",
                "x B=1", "transitions x today"):
        t.add_column(col, justify="right")
    for r in loop_rows(default_cases(), steps=steps):
        t.add_row(r["scenario"], str(r["B"]), r["mode"], f"{r['replay_ratio']:.1f}", f"{r['steps_per_s']:.1f}", f"{r['copy_steps_per_s']:.1f}",
                  f"{r['transitions_per_s']:.0f}", f"{r['updates_per_s']:.1f}", f"{r['samples_per_s']:.0f}",
                  f"{r['vs_B1']:.2f}", f"{r['transitions_vs_today']:.2f}")
    console.print(t)
    g = Table(title=f"learner alone (random transitions), {device}")
    for col in ("device", "batch", "replay", "updates/s", "samples/s", "x cpu batch 128"):
        g.add_column(col, justify="right")
    for r in learner_rows(device):
        g.add_row(r["device"], str(r["batch"]), r["replay"], f"{r['updates_per_s']:.1f}", f"{r['samples_per_s']:.0f}",
                  f"{r['vs_cpu_128']:.1f}")
    console.print(g)
    r = short_training(device, steps=steps)
    console.print(f"short training on {device}: grid-2x2 x{r['B']}, batch 512: {r['steps_per_s']:.1f} steps/s, "
                  f"{r['transitions_per_s']:.0f} transitions/s, {r['updates_per_s']:.1f} updates/s, "
                  f"{r['samples_per_s']:.0f} samples/s")


__all__ = ["LoopCase", "default_cases", "learner_rows", "learner_speed", "loop_rows", "print_tables", "run_loop", "short_training"]
