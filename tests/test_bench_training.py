"""narl bench --training: its pieces run on CPU (the GPU table too, on the CPU)."""
from __future__ import annotations

import pytest

from narl_highway.agents.bench_training import LoopCase, learner_rows, loop_rows
from narl_highway.cli import app

TINY = dict(hidden=(32, 32), batch_size=16, duration=60.0, learning_starts=8)


def test_training_loop_rows_for_learning_off_on_and_actor_learner(one_torch_thread):
    cases = [LoopCase("grid-1x1", 1, True, legacy=True, label="today (1 update/step)"),
             LoopCase("grid-1x1", 1, False, label="learning off"), LoopCase("grid-1x1", 2, False, label="learning off"),
             LoopCase("grid-1x1", 2, True, label="on, 1 process"),
             LoopCase("grid-1x1", 2, True, actor_learner=True, label="on, actor/learner"),
             LoopCase("grid-1x1", 2, True, batch_size=32, threads=2, label="on, batch 32, 2 threads")]
    rows = loop_rows(cases, steps=30, replay_ratio=4.0, **TINY)
    today, off1, off2, on, async_, big = rows
    assert big["batch"] == 32 and on["batch"] == 16  # a case's own batch size, the run's otherwise
    assert big["samples_per_s"] == pytest.approx(big["updates"] * 32 / big["wall_s"])
    assert off1["updates"] == off2["updates"] == 0 and off1["vs_B1"] == 1.0
    assert today["updates"] > 0 and on["updates"] > 0 and async_["updates"] > 0
    assert off2["transitions"] > off1["transitions"]  # two copies yield more transitions per step
    assert all(r["transitions_per_s"] > 0 and r["transitions_vs_today"] > 0 for r in rows)


def test_learner_table_runs_on_cpu(one_torch_thread):
    rows = learner_rows("cpu", updates=4, hidden=(32, 32))
    assert [r["batch"] for r in rows] == [128, 512] and rows[0]["vs_cpu_128"] == 1.0
    assert all(r["updates_per_s"] > 0 for r in rows)


def test_bench_training_on_cuda_without_a_gpu_is_a_clear_error():
    import torch
    from typer.testing import CliRunner

    if torch.cuda.is_available():
        return
    r = CliRunner().invoke(app, ["bench", "--training", "--device", "cuda"])
    assert r.exit_code == 2 and "no CUDA GPU" in r.output
