"""Training loop and evaluation protocol mechanics on a one-intersection grid."""
from __future__ import annotations

import dataclasses
import json

import pytest

from narl_highway.agents.config import RainbowConfig
from narl_highway.agents.evaluate import EvalArgs, evaluate, read_rows, run_one
from narl_highway.agents.policy import PolicyController
from narl_highway.agents.train import TrainArgs, make_env, train

TINY = dict(hidden_sizes=(32, 32, 32), buffer_capacity=5000, learning_starts=64, batch_size=16,
            env_steps_per_iteration=40, target_update_period=50)


def _args(tmp_path, policy="narl", iterations=2, **kw):
    return TrainArgs(scenario="grid-1x1", policy=policy, iterations=iterations, run_dir=str(tmp_path / policy),
                     duration=200.0, checkpoint_every=1, env={"warmup": 50.0}, rainbow=RainbowConfig(**TINY), **kw)


def test_train_writes_checkpoint_and_resumes(tmp_path, one_torch_thread):
    r = train(_args(tmp_path), progress=False)
    assert r["updates"] > 0 and r["global_step"] == 80
    state = json.loads((tmp_path / "narl" / "state.json").read_text())
    assert state["iteration"] == 2
    r2 = train(_args(tmp_path, iterations=3, resume=True), progress=False)
    assert r2["global_step"] == 120  # continued from step 80
    assert json.loads((tmp_path / "narl" / "state.json").read_text())["iteration"] == 3
    assert list((tmp_path / "narl" / "tb").iterdir())
    # resuming under another reward weight or RV rate is refused, the run left as it was
    before = (tmp_path / "narl" / "checkpoint.pt").read_bytes()
    other = _args(tmp_path, iterations=4, resume=True)
    other.env = {"warmup": 50.0, "reward": {"alpha": 0.5}}
    with pytest.raises(ValueError, match="other settings.*env"):
        train(other, progress=False)
    with pytest.raises(ValueError, match="other settings.*rv_rate"):
        train(_args(tmp_path, iterations=4, resume=True, rv_rate=0.3), progress=False)
    assert (tmp_path / "narl" / "checkpoint.pt").read_bytes() == before
    # an option left unset equals the value it defaults to
    same = _args(tmp_path, iterations=4, resume=True)
    same.env = {"warmup": 50.0, "reward": {"alpha": None}}
    assert train(same, progress=False)["global_step"] == 160
    assert PolicyController(tmp_path / "narl" / "policy.pt").agent.obs_dim == make_env(_args(tmp_path)).obs_dim


def test_checkpoint_for_another_observation_layout_is_refused(tmp_path, one_torch_thread):
    train(_args(tmp_path, policy="local", iterations=1), progress=False)
    policy = PolicyController(tmp_path / "local" / "checkpoint.pt")
    env = make_env(_args(tmp_path, policy="narl"))
    with pytest.raises(ValueError, match="obs_dim|obs_type"):
        policy.check_env(env)


def test_cuda_without_gpu_is_a_clear_error(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a GPU is present")
    with pytest.raises((RuntimeError, ValueError), match="(?i)cuda"):
        train(_args(tmp_path, device="cuda"), progress=False)


def test_evaluate_resumes_and_reports_fair_accounting(tmp_path, one_torch_thread):
    train(_args(tmp_path, iterations=1), progress=False)
    args = EvalArgs(scenario="grid-1x1", methods=("hv_signalized", "always_go", "narl"),
                    checkpoints={"narl": str(tmp_path / "narl" / "checkpoint.pt")}, runs=2, duration=200.0,
                    measure_last=150.0, out_dir=str(tmp_path / "eval"))
    r = evaluate(args, progress=False)
    rows = read_rows(tmp_path / "eval" / "results.csv")
    assert len(rows) == 6
    for col in ("passages", "arrived", "insertion_queue", "total_time_spent_h", "conflicts_controlled", "max_rv_hold"):
        assert col in rows[0]
    assert "HV-Signalized" in r["table"] and "NARL" in r["table"]
    assert (tmp_path / "eval" / "per_intersection_light.png").exists()
    assert (tmp_path / "eval" / "rv_distribution_light.png").exists()
    before = (tmp_path / "eval" / "results.csv").read_text()
    evaluate(args, progress=False)  # everything done: nothing re-run
    assert (tmp_path / "eval" / "results.csv").read_text() == before
    # resuming with other settings, or another checkpoint for a method, is refused untouched
    with pytest.raises(ValueError, match="other settings.*duration"):
        evaluate(dataclasses.replace(args, duration=300.0), progress=False)
    # held-out seeds go into the same folder; the table is of the seeds asked for only
    held = evaluate(dataclasses.replace(args, first_seed=2, runs=1), progress=False)
    rows = read_rows(tmp_path / "eval" / "results.csv")
    assert sorted(int(r["seed"]) for r in rows) == [0, 0, 0, 1, 1, 1, 2, 2, 2]
    assert held["table"] != r["table"]
    with pytest.raises(ValueError, match="first_seed"):
        dataclasses.replace(args, first_seed=-1).validate()
    before = (tmp_path / "eval" / "results.csv").read_text()
    train(_args(tmp_path, iterations=2, seed=7, overwrite=True), progress=False)  # another run in its place
    with pytest.raises(ValueError, match="checkpoint narl"):
        evaluate(args, progress=False)
    assert (tmp_path / "eval" / "results.csv").read_text() == before
    with pytest.raises(ValueError, match="needs a checkpoint"):
        EvalArgs(methods=("local_rl",)).validate()


def test_evaluate_demand_scale_reaches_rules_and_policies(tmp_path, one_torch_thread):
    train(_args(tmp_path, iterations=1), progress=False)
    ckpt = {"narl": str(tmp_path / "narl" / "checkpoint.pt")}
    passages = {}
    for scale in (1.0, 2.0):
        args = EvalArgs(scenario="grid-1x1", methods=("always_go", "narl"), checkpoints=ckpt, runs=1, duration=200.0,
                        measure_last=150.0, demand_scale=scale, out_dir=str(tmp_path / "eval"))
        args.validate()
        for method in args.methods:
            passages[method, scale] = run_one(args, method, 0)["passages"]
    for method in ("always_go", "narl"):  # twice the demand on the same seed: more vehicles through
        assert passages[method, 2.0] > 1.3 * passages[method, 1.0], passages
    with pytest.raises(ValueError, match="demand_scale"):
        EvalArgs(methods=("always_go",), demand_scale=0.0).validate()


def test_a_checkpoint_records_its_training_seeds_and_evaluate_says_when_seeds_are_not_held_out(
        tmp_path, one_torch_thread):
    import torch

    from narl_highway.agents.evaluate import training_seed_notes

    r = train(_args(tmp_path, iterations=5, seed=5), progress=False)  # 200 decision steps: past one 150 s episode
    assert r["episodes"] >= 1
    ckpt = tmp_path / "narl" / "policy.pt"
    span = PolicyController(ckpt).metadata["training_seeds"]
    assert span == [5, 5 + r["episodes"]]  # finished episodes 5.., and the one running at the end

    def notes(first_seed, runs, path=ckpt):
        return training_seed_notes(EvalArgs(scenario="grid-1x1", methods=("always_go", "narl"),
                                            checkpoints={"narl": str(path)}, runs=runs, first_seed=first_seed,
                                            duration=200.0, measure_last=150.0))

    assert notes(0, 5) == [] and notes(span[1] + 1, 3) == []
    (note,) = notes(4, 2)
    assert f"episode seeds {span[0]}-{span[1]}" in note and "1 of this evaluation's seeds (5-5)" in note
    # a checkpoint from before the seeds were recorded: no claim that any seed is held out
    old = torch.load(ckpt, weights_only=False)
    del old["metadata"]["training_seeds"]
    torch.save(old, tmp_path / "old.pt")
    (note,) = notes(100, 2, tmp_path / "old.pt")
    assert "does not record its training seeds" in note and "seeded from 5 on" in note
    # the note is in the evaluation's report
    out = evaluate(EvalArgs(scenario="grid-1x1", methods=("narl",), checkpoints={"narl": str(ckpt)}, runs=1,
                            first_seed=5, duration=200.0, measure_last=150.0, out_dir=str(tmp_path / "eval")),
                   progress=False)
    assert "**Not held out.**" in (tmp_path / "eval" / "results_light.md").read_text() and out["notes"]


def test_parallel_evaluation_writes_what_the_serial_one_does_and_keeps_the_runs_that_ended(tmp_path):
    """``workers`` > 1 runs each (method, seed) in a spawned process: the CSV and the table
    are byte for byte the serial ones (rows in the serial order, whatever order the runs
    end in). A method whose runs fail does not lose the others: they are written, the
    error names the failed runs, and the same call made again retries only those."""
    from narl_highway.agents.evaluate import RunsFailedError

    one = dict(scenario="grid-1x1", methods=("hv_signalized", "always_go"), runs=2, duration=200.0, measure_last=150.0)
    serial = evaluate(EvalArgs(**one, out_dir=str(tmp_path / "serial")), progress=False)
    parallel = evaluate(EvalArgs(**one, out_dir=str(tmp_path / "parallel"), workers=2), progress=False)
    assert (tmp_path / "parallel" / "results.csv").read_text() == (tmp_path / "serial" / "results.csv").read_text()
    assert parallel["table"] == serial["table"]
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        EvalArgs(**one, workers=0).validate()

    broken = tmp_path / "broken"  # while this file exists the plug-in raises (a fault that goes away)
    broken.touch()
    boom = tmp_path / "boom.py"
    boom.write_text("import os\nfrom narl_highway.engine.controllers import AlwaysGo\n\n"
                    f"def boom(engine):\n    if os.path.exists({str(broken)!r}):\n"
                    "        raise RuntimeError('the plug-in broke')\n    return AlwaysGo()(engine)\n")
    args = EvalArgs(**{**one, "methods": ("always_go", "boom")}, plugins={"boom": f"{boom}:boom"},
                    out_dir=str(tmp_path / "failing"), workers=2)
    with pytest.raises(RunsFailedError, match=r"2 of 4 runs failed.*boom seed 0.*the plug-in broke"):
        evaluate(args, progress=False)
    made = lambda: sorted((r["method"], int(r["seed"])) for r in read_rows(tmp_path / "failing" / "results.csv"))
    assert made() == [("always_go", 0), ("always_go", 1)]
    broken.unlink()
    evaluate(args, progress=False)
    assert made() == [("always_go", 0), ("always_go", 1), ("boom", 0), ("boom", 1)]
