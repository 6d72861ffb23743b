"""The simulation half of ``narl bench --training``: the vector env with learning off.

:func:`bench_simulation` runs, for each batch size ``B``, one episode of the vector env
(:mod:`narl_highway.envs.vector`) with random Stop/Go actions from a seeded generator (or
all Go), timing the steps from the first observation to the time limit (construction and
the reset's engine build are outside; the last step's summaries and autoreset are in),
all batch sizes interleaved by simulated time (the one furthest behind steps next), and
reports decision steps/s summed over the copies (one vector step is one decision
step of every copy), RV transitions/s (closed transitions, what a learner stores) and
both as ratios against the first ``B`` measured in the same run. :func:`format_table`
prints them.

Rates are per second of the process's CPU time (``time.process_time``; the loop is
single-threaded), with the wall-clock ratio beside them: on a shared machine the wall
clock measures the other processes as much as this one (seen here: 13 s of CPU in
41 s of wall time). CPU time is steadier but not immune (a loaded host's shared caches
slow the same loop too): hence the interleaving, and ratios rather than rates.
"""
from __future__ import annotations

import time

import numpy as np

#: the batch sizes of the benchmark's targets, per scenario
DEFAULT_BATCH_SIZES = {"grid-2x2": (1, 16, 64), "colorado_springs": (1, 8, 16)}


def env_id_for(scenario: str) -> tuple[str, dict]:
    """The env id and config that run ``scenario``."""
    if scenario == "colorado_springs":
        return "narl-colorado-v0", {}
    return "narl-grid-v0", {"scenario": scenario}


def bench_simulation(scenario: str = "grid-2x2", batch_sizes=None, duration: float = 1500.0, warmup: float | None = None,
                     actions: str = "random", seed: int = 0, config: dict | None = None) -> list[dict]:
    """One row per batch size: ``B``, ``steps`` (vector steps), ``cpu_seconds``, ``seconds``
    (wall), ``decision_steps_per_s`` (summed over copies, per CPU second), ``transitions``,
    ``transitions_per_s``, ``decisions`` (rows answered), ``wall_decision_steps_per_s`` and
    the ratios against the first batch size (``decision_steps_ratio``,
    ``transitions_ratio``, ``wall_ratio``)."""
    import gymnasium as gym

    import narl_highway  # noqa: F401 - registers the ids

    if actions not in ("random", "go"):
        raise ValueError(f"actions must be 'random' or 'go', got {actions!r}")
    sizes = tuple(batch_sizes or DEFAULT_BATCH_SIZES.get(scenario, (1, 16, 64)))
    if not sizes or any(int(b) < 1 for b in sizes):
        raise ValueError(f"batch sizes must be integers >= 1, got {sizes!r}")
    env_id, base = env_id_for(scenario)
    cfg = dict(base, duration=float(duration), warmup=float(duration / 3 if warmup is None else warmup))
    cfg.update(config or {})
    # All batch sizes run at once, interleaved by simulated time (always the env that is
    # furthest behind steps next), so that every B meets the same phases of the episode
    # under the same load of a shared machine; each step is timed on its own.
    runs = []
    for B in sizes:
        venv = gym.make_vec(env_id, num_envs=int(B), vectorization_mode="vector_entry_point", config=cfg)
        obs, info = venv.reset(seed=seed)
        runs.append({"B": int(B), "venv": venv, "rng": np.random.default_rng(seed), "obs": obs, "time": info["time"],
                     "steps": 0, "transitions": 0, "decisions": 0, "cpu": 0.0, "wall": 0.0, "done": False})
    while not all(r["done"] for r in runs):
        r = min((r for r in runs if not r["done"]), key=lambda r: r["time"])
        obs = r["obs"]
        t0, c0 = time.perf_counter(), time.process_time()
        a = r["rng"].integers(0, 2, len(obs)) if actions == "random" else np.ones(len(obs), np.int64)
        obs, rew, term, trunc, info = r["venv"].step(a)
        r["cpu"] += time.process_time() - c0
        r["wall"] += time.perf_counter() - t0
        r["decisions"] += len(a)
        r["steps"] += 1
        r["transitions"] += info["transitions"].n
        r["obs"], r["time"], r["done"] = obs, (info["time"] if not trunc.all() else np.inf), bool(trunc.all())
    rows = []
    for r in runs:
        r["venv"].close()
        B, cpu, wall, steps = r["B"], r["cpu"], r["wall"], r["steps"]
        rows.append({"scenario": scenario, "B": B, "steps": steps, "cpu_seconds": cpu, "seconds": wall,
                     "decision_steps_per_s": B * steps / cpu, "transitions": r["transitions"],
                     "transitions_per_s": r["transitions"] / cpu, "decisions": r["decisions"],
                     "wall_decision_steps_per_s": B * steps / wall})
    for r in rows:
        r["decision_steps_ratio"] = r["decision_steps_per_s"] / rows[0]["decision_steps_per_s"]
        r["transitions_ratio"] = r["transitions_per_s"] / rows[0]["transitions_per_s"]
        r["wall_ratio"] = r["wall_decision_steps_per_s"] / rows[0]["wall_decision_steps_per_s"]
    return rows


def format_table(rows: list[dict]) -> str:
    """A plain-text table of :func:`bench_simulation`'s rows (ratios against the first B)."""
    head = (f"{'scenario':<18}{'B':>4}{'steps':>7}{'cpu s':>8}{'wall s':>8}{'decision steps/s':>18}"
            f"{'x B=' + str(rows[0]['B']):>8}{'RV transitions/s':>18}{'x':>7}{'x wall':>8}")
    lines = [head]
    for r in rows:
        lines.append(f"{r['scenario']:<18}{r['B']:>4}{r['steps']:>7}{r['cpu_seconds']:>8.2f}{r['seconds']:>8.2f}"
                     f"{r['decision_steps_per_s']:>18,.1f}{r['decision_steps_ratio']:>8.2f}"
                     f"{r['transitions_per_s']:>18,.1f}{r['transitions_ratio']:>7.2f}{r['wall_ratio']:>8.2f}")
    lines.append("rates per CPU second of this process (single-threaded loop); x: against the first B")
    return "\n".join(lines)


def main(argv=None) -> None:
    """``python -m narl_highway.envs.bench_vector [scenario ...]``: the table for each scenario."""
    import sys

    names = list(argv if argv is not None else sys.argv[1:]) or list(DEFAULT_BATCH_SIZES)
    for name in names:  # full training episodes (the env's default 1,500 s, warm-up 500 s)
        print(format_table(bench_simulation(name, duration=1500.0)), flush=True)


if __name__ == "__main__":
    main()
