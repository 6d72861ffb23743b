"""Every script in examples/ runs to the end on a small grid (the README shows them)."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

#: training examples, run by tests/test_rllib.py and tests/test_sb3.py (they take no controller)
TRAINING = {"rllib_train.py", "sb3_ppo.py"}
EXAMPLES = sorted(p for p in (Path(__file__).resolve().parents[1] / "examples").glob("*.py") if p.name not in TRAINING)


def test_there_are_examples():
    assert EXAMPLES, "examples/ holds no script"


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_on_a_small_grid(script):
    r = subprocess.run([sys.executable, str(script), "grid-2x2", "300"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    m = re.search(r"over (\d+) passages", r.stdout)
    assert m, r.stdout
    assert int(m.group(1)) > 0  # vehicles got through the controlled intersections


#: each example's controller, as ``--controller FILE:NAME`` takes it
CONTROLLERS = {"longest_wait_first.py": "longest_wait_first", "max_pressure.py": "MaxPressure",
               "platoon.py": "Platoon", "gap_reservation.py": "GapReservation"}


def test_every_example_names_its_controller():
    assert sorted(p.name for p in EXAMPLES) == sorted(CONTROLLERS)


@pytest.mark.parametrize("script", EXAMPLES, ids=lambda p: p.name)
def test_example_runs_through_the_cli_spec(script):
    from typer.testing import CliRunner

    from narl_highway.cli import app

    spec = f"{script}:{CONTROLLERS[script.name]}"
    r = CliRunner().invoke(app, ["simulate", "grid-2x2", "--controller", spec, "--duration", "300"])
    assert r.exit_code == 0, r.output
    m = re.search(r"passages in window\s*│\s*(\d+)", r.output)
    assert m and int(m.group(1)) > 0, r.output
