"""The core without the extras: it imports and runs, and each extra's absence is a clear
error naming the extra (narl_highway/extras.py, pyproject's optional-dependencies)."""
from __future__ import annotations

import subprocess
import sys
import textwrap

from narl_highway.extras import EXTRAS

# every optional module is made unimportable (None in sys.modules) before narl_highway loads
PRELUDE = "import sys\nfor m in {mods!r}: sys.modules[m] = None\n".format(
    mods=sorted({m for mods in EXTRAS.values() for m in mods} | {"traci"}))


def run(code: str) -> str:
    proc = subprocess.run([sys.executable, "-c", PRELUDE + textwrap.dedent(code)], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


def test_the_core_runs_without_any_extra():
    out = run("""
        import numpy as np
        from narl_highway.envs import NO_ACTION, NarlEnv
        from narl_highway.simulation import make_engine
        import narl_highway.cli, narl_highway.agents.train, narl_highway.agents.evaluate  # noqa: F401
        eng = make_engine("colorado_springs", duration=20.0, junction_mode="signal", measure_start=0.0)
        eng.run()
        env = NarlEnv({"scenario": "colorado_springs", "duration": 10.0, "warmup": 0.0})
        obs, info = env.reset(seed=0)
        env.step(np.where(info["action_mask"], 1, NO_ACTION))
        print("ok", eng.metrics.summary()["inserted"] > 0)
    """)
    assert out.split() == ["ok", "True"]


def test_a_missing_extra_is_an_error_that_names_it():
    out = run("""
        from typer.testing import CliRunner
        from narl_highway.cli import app
        from narl_highway.extras import MissingExtraError
        try:
            from narl_highway.envs import NarlParallelEnv  # noqa: F401
        except MissingExtraError as exc:
            print("parallel:", exc)
        try:
            from narl_highway.envs.rllib import NarlRLlibEnv  # noqa: F401
        except MissingExtraError as exc:
            print("rllib:", exc)
        for args in (["render", "--duration", "2"], ["train", "--iterations", "1"], ["validate", "--quick"]):
            res = CliRunner().invoke(app, args)
            print(args[0], res.exit_code, " ".join(res.output.split()))
    """)
    lines = dict(line.split(" ", 1) for line in out.strip().splitlines())
    assert lines["parallel:"] == 'NarlParallelEnv needs pettingzoo, which is not installed: pip install "narl_highway[pettingzoo]"'
    assert lines["rllib:"] == 'NarlRLlibEnv needs ray, which is not installed: pip install "narl_highway[rllib]"'
    assert lines["render"].startswith("2 error: narl render needs") and 'narl_highway[render]' in lines["render"]
    assert lines["train"] == '2 error: narl train needs tensorboard, which is not installed: pip install "narl_highway[train]"'
    assert lines["validate"].startswith("2 error: SUMO is needed for validate") and "narl_highway[sumo]" in lines["validate"]


def test_rllib_without_its_own_dependencies_names_the_rllib_extra():
    """Ray core installed (the 'ray' extra) but not ray[rllib]: dm-tree is what is missing."""
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import sys
        sys.modules["tree"] = None
        from narl_highway.extras import MissingExtraError
        try:
            from narl_highway.envs.rllib import NarlRLlibEnv  # noqa: F401
        except MissingExtraError as exc:
            print(exc)
    """)], capture_output=True, text=True, timeout=600)
    assert proc.stdout.strip() == 'NarlRLlibEnv needs tree, which is not installed: pip install "narl_highway[rllib]"', proc.stderr[-2000:]
