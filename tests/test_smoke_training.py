"""Smoke training: a short Rainbow run at a fixed seed learns a policy that holds up on
the headline waiting under fair accounting, evaluated with ``agents.evaluate.run_one``
on the same departures as the rule baselines.

Scenario: ``grid-1x1`` (one 4-way priority intersection), 60 % RVs, demand x1.5
(540 veh/h per approach; no insertion queue for any method here, so passages and
arrivals compare like with like), 600 s episodes, waiting over the last 500 s.

What is asserted, and what is not:

- the network at initialization (training seed 1) tells almost every RV to Stop: it
  lets through far fewer vehicles than always-Go; after 1,000 decision steps the
  learned greedy policy lets through as many as always-Go (>= 95 % of its passages and
  arrivals) and waits no longer than always-Go (within 10 %): the agent has learned to
  Go when its direction waits, the reward's main signal;
- it beats HV-Unsignalized (all vehicles human, priority rules: the paper's baseline)
  on waiting without letting fewer vehicles through;
- it does **not** beat always-Go on waiting, and this test does not claim so. With the
  NARL reward (R_local = +w on Go, -w on Stop; R_conflict <= 0) Stop pays only to avoid
  a conflict, and on this engine avoiding conflicts does not lower waiting: rules of the
  form "Stop when a foe is inside the junction" waited more than always-Go in nearly
  every setting tried on grid-1x1 and grid-2x2 (up to about twice as long), never more
  than 5 % less. What does lower it, RVs on the priority road stopping so that the
  starved minor road gets gaps (a hand rule: -30 % waiting and +9 % passages against
  always-Go at demand x2, 80 % RVs), the reward does not pay for: a priority-road RV's
  own direction has no waiting (w = 0), so it gets nothing either way. Longer training
  drifts *above* always-Go: where w = 0 a Stop costs nothing now and raises the +w of the
  later Go, so the policy starts stopping there (20,000 decision steps at demand x2, 80 %
  RVs: 20-58 % more waiting than always-Go on three evaluation seeds).
"""
from __future__ import annotations

import numpy as np

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.evaluate import EvalArgs, run_one
from narl_highway.agents.rainbow import RainbowAgent
from narl_highway.agents.train import TrainArgs, checkpoint_metadata, make_env, train

SCENARIO = "grid-1x1"
RV_RATE = 0.6
DEMAND_SCALE = 1.5
DURATION = 600.0  # s per episode (training and evaluation)
MEASURE_LAST = 500.0  # s: waiting over [100, 600]
TRAIN_SEED = 1  # its initial network says Stop to nearly every RV: learning has something to fix
EVAL_SEEDS = (100, 101, 102)  # held-out departures (training episodes use seeds 1, 2, ...)

RAINBOW = RainbowConfig(hidden_sizes=(64, 64), buffer_capacity=20_000, learning_starts=500, batch_size=64,
                        env_steps_per_iteration=100, target_update_period=200)


def _train_args(tmp_path, iterations: int) -> TrainArgs:
    return TrainArgs(scenario=SCENARIO, policy="local", rv_rate=RV_RATE, iterations=iterations, seed=TRAIN_SEED,
                     device="cpu", run_dir=str(tmp_path / "train"), duration=DURATION, checkpoint_every=10**6,
                     env={"demand_scale": DEMAND_SCALE, "warmup": DURATION - MEASURE_LAST}, rainbow=RAINBOW)


def _evaluate(eval_args: EvalArgs, method: str) -> dict:
    """Pooled over the evaluation seeds: mean waiting per passage, total passages and arrivals."""
    rows = [run_one(eval_args, method, seed) for seed in EVAL_SEEDS]
    n = np.array([r["passages"] for r in rows])
    w = np.array([r["mean_waiting"] for r in rows])
    return {"waiting": float((w * n).sum() / n.sum()), "passages": int(n.sum()),
            "arrived": int(sum(r["arrived"] for r in rows)), "per_seed_waiting": [round(float(x), 2) for x in w]}


def test_smoke_training_learns_to_match_always_go_and_beats_hv_unsignalized(tmp_path, one_torch_thread):
    args = _train_args(tmp_path, iterations=10)
    # the untrained network, exactly as train() initializes it
    env = make_env(args)
    untrained = RainbowAgent(env.obs_dim, 2, RAINBOW.replace(device="cpu", seed=TRAIN_SEED), seed=TRAIN_SEED)
    untrained.save(tmp_path / "untrained.pt", metadata=checkpoint_metadata(env, args), policy_only=True, half=True)
    env.close()

    result = train(args, progress=False)
    assert result["updates"] > 0

    def eval_args(checkpoint) -> EvalArgs:
        return EvalArgs(scenario=SCENARIO, methods=("hv_unsignalized", "always_go", "local_rl"),
                        checkpoints={"local_rl": str(checkpoint)}, duration=DURATION, measure_last=MEASURE_LAST,
                        rv_rate=RV_RATE, demand_scale=DEMAND_SCALE, device="cpu", out_dir=str(tmp_path / "eval"))

    ea = eval_args(result["policy"])
    ea.validate()
    hv = _evaluate(ea, "hv_unsignalized")
    go = _evaluate(ea, "always_go")
    learned = _evaluate(ea, "local_rl")
    before = _evaluate(eval_args(tmp_path / "untrained.pt"), "local_rl")
    report = f"HV-Unsignalized {hv}\nalways-Go {go}\nuntrained {before}\nlearned {learned}"

    # learning happened: the Stop-heavy initial policy starves the intersection, the learned one does not
    assert before["passages"] < 0.9 * go["passages"], report
    # fair accounting against always-Go: as many vehicles through and out, and no longer waits
    assert learned["passages"] >= 0.95 * go["passages"], report
    assert learned["arrived"] >= 0.95 * go["arrived"], report
    assert learned["waiting"] <= 1.10 * go["waiting"], report
    assert learned["waiting"] < before["waiting"], report
    # against the all-HV priority baseline: lower waiting with no fewer vehicles through
    assert learned["waiting"] < 0.8 * hv["waiting"], report
    assert learned["passages"] >= hv["passages"], report
    assert learned["arrived"] >= hv["arrived"], report
