"""examples/sb3_ppo.py: Stable-Baselines3 PPO on the single-agent view, a tiny run in CI."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")


def test_sb3_ppo_example_trains_and_prints_the_fair_accounting_table(capsys):
    path = Path(__file__).resolve().parents[1] / "examples" / "sb3_ppo.py"
    spec = importlib.util.spec_from_file_location("sb3_ppo", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = mod.main(["grid-1x1", "--timesteps", "64", "--n-steps", "32", "--duration", "120", "--warmup", "20",
                    "--hidden", "16"])
    assert out["timesteps"] >= 64
    assert out["trained"]["passages"] > 0 and out["always_go"]["passages"] > 0
    text = capsys.readouterr().out
    for label in ("mean waiting per passage", "passages in window", "arrived", "queued for insertion",
                  "total time spent", "conflicts (controlled)", "hard collisions"):
        assert label in text
